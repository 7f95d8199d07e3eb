"""ara3c's Rust learners on a Gymnasium environment stepped in Python, against the native one.

    python examples/train_on_gymnasium.py [--episodes 10000] [--workers 2] [--out runs/gym-exp]

Trains plain A3C (protagonist only; the default hyperparameters) on Gymnasium's own
``Pendulum-v1`` through ``ara3c.train(env=lambda: gymnasium.make("Pendulum-v1"))``, then the
same config on ara3c's native ``pendulum-v1`` (the same dynamics in Rust), and prints each run's
training steps/s and the trained policy's deterministic return over 100 episodes of Gymnasium's
``Pendulum-v1`` (its own resets, seeds 0..99), played from Python with ``Policy.act``.
docs/remote-envs.md quotes its output.
"""

import argparse
import time

import gymnasium
import numpy as np

import ara3c


def gym_return(policy, episodes=100):
    env = gymnasium.make("Pendulum-v1")
    returns = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy.act(obs).astype(np.float32))
            total += reward
            done = terminated or truncated
        returns.append(total)
    r = np.array(returns)
    return r.mean(), 1.96 * r.std(ddof=1) / np.sqrt(len(r))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=10000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/gym-exp")
    a = p.parse_args()
    cfg = dict(algo="a3c", episodes=a.episodes, workers=a.workers, seed=a.seed, quiet=True)
    for name, env in [("gymnasium Pendulum-v1 (Python)", lambda: gymnasium.make("Pendulum-v1")),
                      ("ara3c pendulum-v1 (Rust)", "pendulum-v1")]:
        out = f"{a.out}/{'python' if callable(env) else 'native'}"
        t = time.monotonic()
        run = ara3c.train(env=env, out=out, **cfg)
        wall = time.monotonic() - t
        s = run.summary
        mean, ci = gym_return(run.policy)
        print(f"{name}: {s['episodes_finished']} episodes, {s['global_steps']} steps in {wall:.1f} s "
              f"= {s['steps_per_second']:.0f} steps/s; last-100 training return "
              f"{s['last_100_mean_return']:.1f}; deterministic return on gymnasium Pendulum-v1 "
              f"(100 episodes) {mean:.1f} ± {ci:.1f}")


if __name__ == "__main__":
    main()
