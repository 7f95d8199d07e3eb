"""Checks of `ara3c.ray` on a local 2-CPU Ray cluster (driven by tests/python_package.rs).

Usage: python ray_test.py ARA3C_BINARY WORK_DIR

The reference is a local run: the same grid trained in this process (`ara3c.train`,
`ara3c.evaluate`) must give the same policy files byte for byte (one worker per run, seeded)
and the same evaluations; a second `run` reuses everything; a task whose worker process dies
mid-training is rerun by Ray and resumes from its checkpoint; the robustness study's tasks
write what the local study writes.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import ray

import ara3c
import ara3c.ray

BIN = sys.argv[1]
WORK = Path(sys.argv[2])
BASE = dict(workers=1, episodes=16, checkpoint_every=5)
GRID = ara3c.ray.Grid(
    WORK / "grid",
    seeds=[0, 1],
    methods={"a3c": {"algo": "a3c"}, "ar-a3c": {"algo": "ar-a3c"}},
    settings={"heavy": {"physics": {"m": 1.3}}},
    base=BASE,
    evaluation={"episodes": 3, "seed": 5},
)


def policy_bytes(run_dir):
    return (Path(run_dir) / "policy.safetensors").read_bytes()


def check_grid_matches_local_and_is_reused():
    t = time.monotonic()
    result = ara3c.ray.run(GRID, quiet=True)
    first = time.monotonic() - t
    names = [r["name"] for r in result["runs"]]
    assert names == ["a3c-heavy-seed0", "a3c-heavy-seed1", "ar-a3c-heavy-seed0", "ar-a3c-heavy-seed1"], names
    # The same folders as a local run, with the results gathered.
    rows = (WORK / "grid" / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 4, rows
    for r in result["runs"]:
        assert Path(r["run"]) == (WORK / "grid" / "runs" / r["name"]).resolve()
        assert r["summary"]["episodes_finished"] == 16
    # Bit for bit the local run's policy, and the local evaluation.
    for method, algo, seed in [("a3c", "a3c", 1), ("ar-a3c", "ar-a3c", 0)]:
        local = ara3c.train(algo=algo, seed=seed, physics={"m": 1.3}, out=WORK / f"local-{method}-{seed}", quiet=True, **BASE)
        remote = WORK / "grid" / "runs" / f"{method}-heavy-seed{seed}"
        assert policy_bytes(local.directory) == policy_bytes(remote), (method, seed)
        ours = next(r for r in result["runs"] if r["name"] == f"{method}-heavy-seed{seed}")
        assert ours["evaluation"]["returns"] == ara3c.evaluate(local.directory, episodes=3, seed=5)["returns"]
    # A second run reuses every run and evaluation: nothing is rewritten.
    mtimes = {p: p.stat().st_mtime_ns for p in (WORK / "grid").rglob("*.safetensors")}
    t = time.monotonic()
    again = ara3c.ray.run(GRID, quiet=True)
    second = time.monotonic() - t
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert [r["evaluation"] for r in again["runs"]] == [r["evaluation"] for r in result["runs"]]
    print(f"grid of 4 runs on Ray: {first:.1f} s; again (all reused): {second:.1f} s")
    # Names are folder names: a path in one is refused before anything runs, as is a non-grid.
    for bad in ("a/b", "..", "../escape"):
        try:
            ara3c.ray.Grid(WORK / "bad", methods={bad: {}})
            raise AssertionError(f"method name {bad!r} was accepted")
        except ara3c.Error as e:
            assert "not a plain name" in str(e), e
    try:
        ara3c.ray.run(5)
        raise AssertionError("ara3c.ray.run(5) ran")
    except TypeError as e:
        assert "Grid or a Study" in str(e), e
    assert not (WORK / "bad").exists()


def check_lost_worker_reruns_and_resumes():
    # A task whose worker process dies mid-training (as on a lost node): Ray reruns it, and the
    # rerun resumes the run from its last checkpoint; every episode is in progress.csv once.
    cfg = dict(algo="a3c", seed=2, **BASE)
    run_dir = str(WORK / "lost" / "run")
    marker = WORK / "lost" / "died"
    marker.parent.mkdir(parents=True, exist_ok=True)

    @ray.remote(num_cpus=1, max_retries=2)
    def dies_once(run_dir, cfg, marker):
        import ara3c
        import ara3c.ray

        if not os.path.exists(marker):
            open(marker, "w").close()

            def die(e):
                if e["episode"] == 12:
                    os._exit(1)  # no clean-up, no final checkpoint: a lost node

            ara3c.train(cfg, out=run_dir, quiet=True, callback=die)
        return ara3c.ray.train_run(run_dir, cfg)

    summary = ray.get(dies_once.remote(run_dir, cfg, str(marker)))
    assert marker.exists(), "the first attempt did not run"
    assert summary["episodes_finished"] == 16 and not summary["interrupted"], summary
    progress = (Path(run_dir) / "progress.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in progress] == list(range(16)), progress


def check_study_tasks():
    # The robustness study as Ray tasks, then the same study locally into another folder: one
    # worker per run, so every run's policy is the same file, and the report lists every method.
    cfg = WORK / "study.toml"
    cfg.write_text("workers = 1\n")
    kw = dict(seeds=1, quick=True, episodes=4, config=cfg)
    t = time.monotonic()
    report = ara3c.ray.run(ara3c.ray.Study(WORK / "study-ray", **kw), quiet=True, cpus_per_task=1)
    on_ray = time.monotonic() - t
    t = time.monotonic()
    local = ara3c.ray.run_local(ara3c.ray.Study(WORK / "study-local", **kw))
    here = time.monotonic() - t
    assert report.name == "REPORT.md" and local.name == "REPORT.md"
    card = json.loads((WORK / "study-ray" / "card.json").read_text())
    methods = [m for m, _ in ara3c._ara3c.study_jobs(str(WORK / "study-ray"), seeds=1)]
    assert [m["method"] for m in card["methods"]] == methods, card["methods"]
    for m in methods:
        a = WORK / "study-ray" / "runs" / f"{m}-seed0"
        b = WORK / "study-local" / "runs" / f"{m}-seed0"
        assert policy_bytes(a) == policy_bytes(b), m
    print(f"study of {len(methods)} runs: {on_ray:.1f} s on Ray, {here:.1f} s locally")
    # `ara3c reproduce --ray ADDRESS` drives the same study through `python -m ara3c.ray`, on
    # this cluster: every run and card is reused, the report rewritten.
    mtimes = {p: p.stat().st_mtime_ns for p in (WORK / "study-ray").rglob("*.safetensors")}
    address = ray.get_runtime_context().gcs_address
    out = subprocess.run(
        [BIN, "reproduce", "--study", "robustness", "--ray", address, "--seeds", "1", "--quick",
         "--episodes", "4", "--config", str(cfg), "--out", str(WORK / "study-ray"), "--quiet"],
        capture_output=True, text=True, env={**os.environ, "ARA3C_PYTHON": sys.executable})
    assert out.returncode == 0, out.stderr
    assert "REPORT.md" in out.stdout, out.stdout
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    bad = subprocess.run([BIN, "reproduce", "--ray", address], capture_output=True, text=True)
    assert bad.returncode != 0 and "--study robustness" in bad.stderr, bad.stderr
    # A Python without the package: one line that says what to set, no traceback.
    bare = subprocess.run(
        [BIN, "reproduce", "--study", "robustness", "--ray", address, "--out", str(WORK / "never")],
        capture_output=True, text=True, env={**os.environ, "ARA3C_PYTHON": "/nonexistent/python3"})
    assert bare.returncode == 1 and "ARA3C_PYTHON" in bare.stderr, bare.stderr
    assert len(bare.stderr.strip().splitlines()) == 1 and not (WORK / "never").exists(), bare.stderr


CHECKS = [check_grid_matches_local_and_is_reused, check_lost_worker_reruns_and_resumes, check_study_tasks]

if __name__ == "__main__":
    t = time.monotonic()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    print(f"ray.init(num_cpus=2): {time.monotonic() - t:.1f} s", flush=True)
    only = os.environ.get("ARA3C_PY_CHECK")
    for check in CHECKS:
        if only and only not in check.__name__:
            continue
        t = time.monotonic()
        check()
        print(f"ok {check.__name__} ({time.monotonic() - t:.1f} s)", flush=True)
    ray.shutdown()
