"""Checks of the `ara3c` Python package (driven by tests/python_package.rs).

Usage: python package_test.py ARA3C_BINARY WORK_DIR

No pytest: each check is a function; a failing assert ends the script with a traceback and a
non-zero status. The references are third-party checkers (Gymnasium's env_checker, PettingZoo's
parallel_api_test), Gymnasium's own Pendulum-v1, the `ara3c` command line (the Python results
must be the CLI's, key for key) and a numpy forward pass written from docs/policy-format.md.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

import ara3c
import ara3c.gym
import ara3c.pettingzoo

BIN = sys.argv[1]
WORK = Path(sys.argv[2])
# One small run that the checks share: 1 worker, so it repeats bit for bit.
SMALL = dict(episodes=40, workers=1, seed=3, quiet=True)


def cli(*args):
    out = subprocess.run([BIN, *args], capture_output=True, text=True)
    return out


def cli_json(*args):
    out = cli(*args)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def check_train_run_and_callback():
    seen = []
    run = ara3c.train(out=WORK / "run", callback=seen.append, **SMALL)
    s = run.summary
    assert s["episodes_finished"] == 40 and not s["interrupted"], s
    assert s["seed"] == 3 and s["workers"] == 1 and s["algo"] == "ar-a3c", s
    progress = run.progress
    assert [p["episode"] for p in progress] == list(range(40))
    # The callback saw every episode, with the values progress.csv recorded.
    assert [e["episode"] for e in seen] == list(range(40))
    for e, p in zip(seen, progress):
        assert abs(e["protagonist_return"] - p["protagonist_return"]) < 1e-3 * max(1, abs(p["protagonist_return"]))
        assert abs(e["difficulty"] - p["difficulty"]) < 1e-6
    # The robust preset is the default, as on the command line.
    assert run.config["curriculum"] == "adaptive", run.config
    assert ara3c.resolve_config(episodes=40)["curriculum"] == "adaptive"
    assert ara3c.resolve_config(algo="a3c")["algo"] == "a3c"
    # Training again with the same seed and one worker gives the same episodes.
    again = ara3c.train(out=WORK / "run-again", **SMALL)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]
    assert strip(again.progress) == strip(progress)
    assert again.policy.weights.keys() == run.policy.weights.keys()
    for k, w in run.policy.weights.items():
        assert np.array_equal(w, again.policy.weights[k]), k


def numpy_actor(weights, prefix, bound, activation, x):
    """The forward pass of docs/policy-format.md, in numpy (float32)."""
    act = {
        "relu6": lambda z: np.minimum(np.maximum(z, 0), 6),
        "relu": lambda z: np.maximum(z, 0),
        "tanh": np.tanh,
    }[activation]
    h = x.astype(np.float32)
    k = 0
    while f"{prefix}.actor.hidden{k}.weight" in weights:
        h = act(h @ weights[f"{prefix}.actor.hidden{k}.weight"].T + weights[f"{prefix}.actor.hidden{k}.bias"])
        k += 1
    return bound * np.tanh(h @ weights[f"{prefix}.actor.mu.weight"].T + weights[f"{prefix}.actor.mu.bias"])


def check_ppo():
    """``ara3c.train(algo="ppo")``: PPO's defaults and steps budget, its policy acting through
    its observation normaliser as the CLI's eval plays it."""
    run = ara3c.train(out=WORK / "ppo", algo="ppo", env="InvertedPendulum-v5", steps=4096,
                      seed=1, quiet=True)
    s = run.summary
    assert s["algo"] == "ppo" and s["global_steps"] == 4096 and not s["interrupted"], s
    assert run.config["gamma"] == 0.99 and run.config["actor_hidden"] == [64, 64], run.config
    pi = run.policy
    assert "protagonist.obs_norm.mean" in pi.weights and "protagonist.log_std" in pi.weights
    obs = np.random.default_rng(1).normal(0.0, 0.3, (50, 4))
    a = pi.act(obs)
    assert a.shape == (50, 1) and np.all(np.abs(a) <= 3.0)
    # The same numbers as the documented forward pass (normaliser, linear mean, clip).
    w = pi.weights
    x = (obs - w["protagonist.obs_norm.mean"]) / np.sqrt(w["protagonist.obs_norm.var"] + 1e-8)
    x = np.clip(x, -10, 10).astype(np.float32)
    for k in (0, 1):
        x = np.tanh(x @ w[f"protagonist.actor.hidden{k}.weight"].T + w[f"protagonist.actor.hidden{k}.bias"])
    mu = np.clip(x @ w["protagonist.actor.mu.weight"].T + w["protagonist.actor.mu.bias"], -3, 3)
    assert np.max(np.abs(a - mu)) < 1e-4, np.max(np.abs(a - mu))
    py = ara3c.evaluate(WORK / "ppo", episodes=3, seed=2)
    ref = cli_json("eval", "--policy", str(WORK / "ppo"), "--episodes", "3", "--seed", "2", "--json")
    assert py == ref, (py, ref)


def check_policy():
    pi = ara3c.load_policy(WORK / "run")
    assert pi.obs_dim == 3 and pi.action_dim == 1 and pi.action_bound == 2.0
    w = pi.weights
    assert w["protagonist.actor.hidden0.weight"].shape == (200, 3), w["protagonist.actor.hidden0.weight"].shape
    assert w["protagonist.critic.value.weight"].shape == (1, 100)
    assert w["adversary.actor.mu.weight"].dtype == np.float32
    rng = np.random.default_rng(0)
    obs = np.column_stack([np.cos(t := rng.uniform(-np.pi, np.pi, 1000)), np.sin(t), rng.uniform(-8, 8, 1000)])
    batch = pi.act(obs)
    assert batch.shape == (1000, 1)
    assert np.array_equal(pi.act(obs[7]), batch[7])
    ref = numpy_actor(w, "protagonist", 2.0, pi.metadata["activation"], obs)
    assert np.max(np.abs(batch - ref)) < 1e-5, np.max(np.abs(batch - ref))
    adv = pi.adversary
    assert adv is not None and adv.action_bound == 1.0
    ref = numpy_actor(w, "adversary", 1.0, pi.metadata["activation"], obs)
    assert np.max(np.abs(adv.act(obs) - ref)) < 1e-5
    # Stochastic actions: seeded ones repeat, stay in the bound and differ from the mean.
    s1, s2 = pi.act(obs, stochastic=True, seed=5), pi.act(obs, stochastic=True, seed=5)
    assert np.array_equal(s1, s2) and np.all(np.abs(s1) <= 2.0) and not np.array_equal(s1, batch)
    assert np.isfinite(pi.value(obs[0]))
    try:
        pi.act(np.zeros((2, 4)))
        raise AssertionError("a wrong observation size was accepted")
    except ValueError as e:
        assert "reads 3 observation values, got 4" in str(e), e
    for bad in (np.nan, np.inf):
        try:
            pi.act(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, bad]]))
            raise AssertionError(f"an observation of {bad} gave an action")
        except ValueError as e:
            assert "observation 1, value 2" in str(e) and "finite" in str(e), e
    try:
        import torch  # noqa: F401
    except ImportError:
        pass
    else:
        t = pi.to_torch()(torch.from_numpy(obs.astype(np.float32))).detach().numpy()
        assert np.max(np.abs(t - batch)) < 1e-5


def check_evaluate_matches_cli():
    args = dict(episodes=5, seed=2, adversary="own", physics={"m": 1.3}, perturb={"obs_noise": 0.05})
    py = ara3c.evaluate(WORK / "run", **args)
    ref = cli_json("eval", "--policy", str(WORK / "run"), "--episodes", "5", "--seed", "2",
                   "--adversary", "own", "--m", "1.3", "--obs-noise", "0.05", "--json")
    assert py == ref, (py, ref)
    assert py["physics"]["m"] == 1.3 and len(py["returns"]) == 5


def check_errors_are_the_clis():
    missing = str(WORK / "no-such-run")
    ref = cli("eval", "--policy", missing)
    assert ref.returncode == 1 and ref.stderr.startswith("error: "), ref.stderr
    try:
        ara3c.evaluate(missing)
        raise AssertionError("evaluating a missing run succeeded")
    except ara3c.Error as e:
        assert "error: " + str(e) == ref.stderr.strip(), (str(e), ref.stderr)
    for bad, name in [(dict(actor_lr="fast"), "actor_lr"), (dict(no_such_field=1), "no_such_field"),
                      (dict(episodes=-3), "episodes")]:
        try:
            ara3c.train(out=WORK / "never", quiet=True, **bad)
            raise AssertionError(f"{bad} was accepted")
        except ara3c.Error as e:
            assert name in str(e) and "\n" not in str(e), e
    garbage = WORK / "garbage.safetensors"
    garbage.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all")
    try:
        ara3c.load_policy(garbage)
        raise AssertionError("a garbage policy file loaded")
    except ara3c.Error as e:
        assert "garbage.safetensors" in str(e), e
    try:
        ara3c.train(out=WORK / "run", quiet=True, **{k: v for k, v in SMALL.items() if k != "quiet"})
        raise AssertionError("training into an existing run succeeded")
    except ara3c.Error as e:
        assert "already holds a run" in str(e), e


def check_stop_and_resume():
    # A callback returning False stops cleanly: the run is saved and resumes to the end.
    run = ara3c.train(out=WORK / "stopped", callback=lambda e: e["episode"] < 9, **SMALL)
    assert run.summary["interrupted"] and run.summary["episodes_finished"] < 40
    assert (run.directory / "checkpoint.safetensors").exists()
    done = ara3c.train(resume=run.directory, quiet=True)
    assert done.summary["episodes_finished"] == 40 and not done.summary["interrupted"]
    # An exception in the callback stops training and is raised, after the checkpoint.
    def boom(e):
        if e["episode"] == 4:
            raise LookupError("from the callback")
    try:
        ara3c.train(out=WORK / "raised", callback=boom, **SMALL)
        raise AssertionError("the callback's exception was lost")
    except LookupError:
        pass
    assert (WORK / "raised" / "checkpoint.safetensors").exists()


def check_ctrl_c():
    # A real SIGINT while Rust trains with the GIL released: KeyboardInterrupt, checkpoint on disk.
    # Python installs its KeyboardInterrupt handler only when SIGINT was not ignored at start-up,
    # and a process started in the background by a non-interactive shell (`cmd &`, as CI runners
    # may do) inherits SIGINT ignored: install it, as an interactive Python has it.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    started = time.monotonic()
    threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
    try:
        ara3c.train(out=WORK / "ctrl-c", episodes=10_000_000, workers=2, seed=0, quiet=True)
        raise AssertionError("Ctrl-C did not stop training")
    except KeyboardInterrupt as e:
        assert "checkpoint saved" in str(e) and "resume=" in str(e), e
    assert time.monotonic() - started < 30
    summary = json.loads((WORK / "ctrl-c" / "summary.json").read_text())
    assert summary["interrupted"] and summary["episodes_finished"] > 0, summary
    assert (WORK / "ctrl-c" / "checkpoint.safetensors").exists()
    # The stop request was withdrawn: the next call runs.
    assert ara3c.evaluate(WORK / "run", episodes=2)["stats"]["n"] == 2


def check_attack_and_robustness_match_cli():
    py = ara3c.attack(WORK / "run", episodes=10, eval_episodes=3, out=WORK / "attack-py")
    ref = cli_json("attack", "--policy", str(WORK / "run"), "--episodes", "10", "--eval-episodes", "3",
                   "--out", str(WORK / "attack-cli"), "--json")
    for key in ("clean", "own_adversary", "best_response", "difficulty", "attacker_episodes"):
        assert py[key] == ref[key], (key, py[key], ref[key])
    card = ara3c.robustness([WORK / "run"], out=WORK / "card-py", episodes=2, attack_episodes=0)
    ref = cli_json("robustness", "--policy", str(WORK / "run"), "--out", str(WORK / "card-cli"),
                   "--episodes", "2", "--attack-episodes", "0", "--json")
    assert card["battery"] == ref["battery"] and card["policies"] == ref["policies"]
    assert (WORK / "card-py" / "card.json").exists()


def check_gymnasium_env():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    check_env(ara3c.gym.make("pendulum-v1"), skip_render_check=True)
    check_env(gymnasium.make("ara3c/pendulum-v1").unwrapped, skip_render_check=True)
    # Step for step against Gymnasium's own Pendulum-v1, from ara3c's start state.
    ours, theirs = ara3c.gym.make("pendulum-v1"), gymnasium.make("Pendulum-v1")
    rng = np.random.default_rng(1)
    for episode in range(3):
        o, _ = ours.reset(seed=episode)
        theirs.reset(seed=episode)
        theirs.unwrapped.state = np.array(ours.state, dtype=np.float64)
        assert np.allclose(o, theirs.unwrapped._get_obs(), atol=1e-6)
        for t in range(200):
            a = rng.uniform(-2.5, 2.5, size=1).astype(np.float32)
            o1, r1, term1, trunc1, _ = ours.step(a)
            o2, r2, term2, trunc2, _ = theirs.step(a)
            assert o1.dtype == o2.dtype == np.float32
            assert np.allclose(o1, o2, atol=1e-6), (t, o1, o2)
            assert abs(r1 - r2) < 1e-6 * max(1.0, abs(r2)), (t, r1, r2)
            assert (term1, trunc1) == (term2, trunc2), t
        assert trunc1
    # A MuJoCo task through the same view, step for step against Gymnasium's own Hopper-v5
    # from ara3c's start state (qpos then qvel).
    hop_ours, hop_theirs = ara3c.gym.make("Hopper-v5"), gymnasium.make("Hopper-v5")
    check_env(hop_ours, skip_render_check=True)
    o, _ = hop_ours.reset(seed=0)
    hop_theirs.reset(seed=0)
    state = np.array(hop_ours.state, dtype=np.float64)
    hop_theirs.unwrapped.set_state(state[:6], state[6:])
    assert np.allclose(o, hop_theirs.unwrapped._get_obs(), rtol=1e-6, atol=1e-6)
    for t in range(1000):
        a = rng.uniform(-0.3, 0.3, size=3).astype(np.float32)
        o1, r1, term1, trunc1, _ = hop_ours.step(a)
        o2, r2, term2, trunc2, _ = hop_theirs.step(a.astype(np.float64))
        assert np.allclose(o1, o2, rtol=1e-5, atol=1e-5), (t, o1, o2)
        assert abs(r1 - r2) < 1e-5 * max(1.0, abs(r2)), (t, r1, r2)
        assert (term1, trunc1) == (term2, trunc2), t
        if term1 or trunc1:
            break
    assert t > 10, t
    # Physics reach the Rust environment; a frozen adversary pushes.
    heavy = ara3c.gym.make("pendulum-v1", max_speed=5.0)
    assert heavy.observation_space.high[2] == 5.0
    pushed = ara3c.gym.make("pendulum-v1", adversary=WORK / "run", difficulty=0.3)
    pushed.reset(seed=0)
    _, _, _, _, info = pushed.step(np.zeros(1, dtype=np.float32))
    assert 0 < abs(info["applied_adversary"][0]) <= 0.3 * 2.0 + 1e-9, info
    check_env(pushed, skip_render_check=True)
    try:
        ara3c.gym.make("pendulum-v1", m=-1.0)
        raise AssertionError("a negative mass was accepted")
    except ara3c.Error as e:
        assert "`m`" in str(e), e
    try:
        ours.reset(seed=0)
        ours.step(np.array([np.nan], dtype=np.float32))
        raise AssertionError("a NaN action was accepted")
    except ara3c.Error as e:
        assert "finite" in str(e), e
    # A wrong-size action: a clear ValueError, not numpy's reshape error.
    try:
        ours.reset(seed=0)
        ours.step(np.array([0.1, 0.2], dtype=np.float32))
        raise AssertionError("an action of the wrong size was accepted")
    except ValueError as e:
        assert "action must have 1 value" in str(e), e


def check_pettingzoo_env():
    from pettingzoo.test import parallel_api_test

    env = ara3c.pettingzoo.parallel_env("pendulum-v1", difficulty=0.2)
    parallel_api_test(env, num_cycles=300)
    env.reset(seed=0)
    _, rewards, _, _, infos = env.step({"protagonist": np.zeros(1), "adversary": np.array([5.0])})
    assert rewards["adversary"] == -rewards["protagonist"]
    assert abs(infos["adversary"]["applied"][0] - 0.4) < 1e-6, infos  # clipped to D × 2 N m (as float32)


def check_train_on_a_gymnasium_env():
    # The Rust learners on Gymnasium's own Pendulum-v1 (Python code stepping it): a run like any
    # other, and with one worker and a seed the same policy bit for bit.
    import gymnasium

    small = dict(episodes=6, workers=1, seed=3, quiet=True, eval_every=3, eval_episodes=2)
    make = lambda: gymnasium.make("Pendulum-v1")
    run = ara3c.train(env=make, out=WORK / "gym-a", **small)
    s = run.summary
    assert s["episodes_finished"] == 6 and s["global_steps"] == 6 * 200, s
    assert s["env"] == "py:Pendulum-v1" and s["algo"] == "a3c", s
    assert len(run.evals) == 2, run.evals
    assert run.policy.obs_dim == 3 and run.policy.action_bound == 2.0
    again = ara3c.train(env=make, out=WORK / "gym-b", **small)
    policy = lambda r: (r.directory / "policy.safetensors").read_bytes()
    assert policy(run) == policy(again)
    other = ara3c.train(env=make, out=WORK / "gym-c", **{**small, "seed": 4})
    assert policy(other) != policy(run)
    # The returns are Gymnasium's: each episode's return is what Gymnasium's env paid out, and
    # the evaluation ran on it too (Pendulum returns lie in [-16.3 * 200, 0]).
    for p in run.progress:
        assert -16.3 * 200 <= p["protagonist_return"] <= 0, p
    # Several workers, each with its own instance, also train.
    two = ara3c.train(env=make, out=WORK / "gym-2w", episodes=8, workers=2, seed=0, quiet=True)
    assert two.summary["episodes_finished"] == 8
    # No name is left registered after a call: the same name trains again.
    ara3c.train(env=make, out=WORK / "gym-d", episodes=1, workers=1, quiet=True)
    # Afterwards the run's config still reads, and what needs the environment says how to get it.
    assert run.config["env"] == "py:Pendulum-v1", run.config
    assert ara3c.Run(run.directory).config["episodes"] == 6
    for needs_env in (lambda: ara3c.evaluate(run.directory, episodes=1),
                      lambda: ara3c.train(resume=run.directory, episodes=7, quiet=True)):
        try:
            needs_env()
            raise AssertionError("a run on a Python env was played without it")
        except ara3c.Error as e:
            assert "env=make_env" in str(e) and "\n" not in str(e), e


class _Raising:
    """Gymnasium's Pendulum that raises on its 7th step."""

    def __init__(self):
        import gymnasium

        self.inner = gymnasium.make("Pendulum-v1")
        self.observation_space = self.inner.observation_space
        self.action_space = self.inner.action_space
        self.spec = self.inner.spec
        self.steps = 0

    def reset(self, seed=None, options=None):
        return self.inner.reset(seed=seed)

    def step(self, action):
        self.steps += 1
        if self.steps == 7:
            raise ValueError("the simulator diverged at step 7")
        return self.inner.step(action)

    def close(self):
        self.inner.close()


class _NanObservation(_Raising):
    """Gymnasium's Pendulum whose 5th observation is NaN (a diverged simulator that does not
    raise)."""

    def step(self, action):
        self.steps += 1
        obs, reward, terminated, truncated, info = self.inner.step(action)
        if self.steps == 5:
            obs = obs * np.nan
        return obs, reward, terminated, truncated, info


def check_gymnasium_env_errors_and_ctrl_c():
    import gymnasium

    # The environment's own exception reaches the caller, type and message.
    try:
        ara3c.train(env=_Raising, out=WORK / "gym-raises", episodes=3, workers=1, quiet=True)
        raise AssertionError("the environment's exception was lost")
    except ValueError as e:
        assert "diverged at step 7" in str(e), e
    # A NaN observation is an environment error naming the step, not learned from.
    try:
        ara3c.train(env=_NanObservation, out=WORK / "gym-nan", episodes=3, workers=1, quiet=True)
        raise AssertionError("a NaN observation was learned from")
    except ara3c.Error as e:
        assert "non-finite observation at step 5" in str(e), e
    # Spaces the learners cannot train on, and AR-A3C (there is no adversary input): clear errors.
    for make, words in [
        (lambda: gymnasium.make("CartPole-v1"), "1-D Box action space"),
        (lambda: 42, "not a Gymnasium environment"),
    ]:
        try:
            ara3c.train(env=make, out=WORK / "gym-bad", episodes=1, quiet=True)
            raise AssertionError(f"accepted: {words}")
        except ara3c.Error as e:
            assert words in str(e), e
    # An asymmetric action box trains, and the policy's actions land in it.
    shifted = lambda: gymnasium.wrappers.RescaleAction(gymnasium.make("Pendulum-v1"), 0.0, 1.0)
    run = ara3c.train(env=shifted, out=WORK / "gym-box", episodes=2, workers=1, quiet=True)
    pi = run.policy
    assert pi.metadata["action_low"] == "0" and pi.metadata["action_high"] == "1", pi.metadata
    acts = pi.act(np.random.default_rng(0).normal(size=(64, 3)) * 3)
    assert acts.min() >= 0.0 and acts.max() <= 1.0 and acts.std() > 0, acts
    try:
        ara3c.train(env=lambda: gymnasium.make("Pendulum-v1"), algo="ar-a3c", out=WORK / "gym-bad", episodes=1, quiet=True)
        raise AssertionError("AR-A3C accepted on an environment without adversary input")
    except ara3c.Error as e:
        assert "use algo = a3c" in str(e), e
    # Ctrl-C while the workers step Python code: stops, checkpoint written, resumable.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
    make = lambda: gymnasium.make("Pendulum-v1")
    started = time.monotonic()
    try:
        ara3c.train(env=make, out=WORK / "gym-ctrl-c", episodes=1_000_000, workers=2, quiet=True)
        raise AssertionError("Ctrl-C did not stop training")
    except KeyboardInterrupt as e:
        assert "checkpoint saved" in str(e) and "env=make_env, resume=" in str(e), e
    assert time.monotonic() - started < 30
    summary = json.loads((WORK / "gym-ctrl-c" / "summary.json").read_text())
    assert summary["interrupted"] and summary["episodes_finished"] > 0, summary
    # Resumed with the same environment (only `episodes` may change): it finishes.
    done = summary["episodes_finished"] + 2
    resumed = ara3c.train(env=make, resume=WORK / "gym-ctrl-c", episodes=done, quiet=True)
    assert resumed.summary["episodes_finished"] == done, resumed.summary


CHECKS = [
    check_train_run_and_callback,
    check_ppo,
    check_policy,
    check_evaluate_matches_cli,
    check_errors_are_the_clis,
    check_stop_and_resume,
    check_ctrl_c,
    check_attack_and_robustness_match_cli,
    check_gymnasium_env,
    check_pettingzoo_env,
    check_train_on_a_gymnasium_env,
    check_gymnasium_env_errors_and_ctrl_c,
]

if __name__ == "__main__":
    only = os.environ.get("ARA3C_PY_CHECK")
    for check in CHECKS:
        if only and only not in check.__name__:
            continue
        t = time.monotonic()
        check()
        print(f"ok {check.__name__} ({time.monotonic() - t:.1f} s)", flush=True)
