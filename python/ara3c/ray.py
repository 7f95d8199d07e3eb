"""ara3c's experiments on Ray: every training and every evaluation a Ray task.

>>> import ara3c.ray
>>> grid = ara3c.ray.Grid("grid", seeds=range(4),
...                       methods={"a3c": {"algo": "a3c"}, "ar-a3c": {"algo": "ar-a3c"}},
...                       settings={"short": {"episodes": 500}})          # doctest: +SKIP
>>> results = ara3c.ray.run(grid)                    # a local Ray, or RAY_ADDRESS's cluster
>>> ara3c.ray.run(ara3c.ray.Study("robustness", seeds=8), address="auto")  # doctest: +SKIP

Each task calls the Rust library in-process (``ara3c.train``, ``ara3c.evaluate``, the
robustness study's steps), so a task is exactly the work a local run does: a one-worker run
with a seed gives the same ``policy.safetensors`` byte for byte. Results land in the same
folders as a local run (``Grid.out/runs/<name>``, the study's ``runs/``, ``policies/``,
``REPORT.md``), which therefore must be a folder every node sees (a shared file system; on
one machine any folder). Finished runs are reused and interrupted ones resume from their
checkpoints, so a task that Ray reruns after losing its node, or a second ``run`` of the same
grid or study, redoes nothing that was finished.

``python -m ara3c.ray study --address ADDRESS ...`` is what ``ara3c reproduce --study
robustness --ray ADDRESS`` runs; ``python -m ara3c.ray overhead`` measures Ray's per-task
overhead here. See docs/scaling.md.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple, Union

from . import _ara3c

__all__ = ["Grid", "Study", "run", "run_local", "train_run", "evaluate_run"]


# ---------------------------------------------------------------------------------------------
# What to run


_NAME = re.compile(r"(?!\.\.?$)[A-Za-z0-9._-]+")


@dataclass
class Grid:
    """Seeds × methods × settings: one training run per combination, each evaluated.

    ``base`` holds config fields every run shares (as ``ara3c.train(**fields)`` takes them;
    with no ``algo`` the ``robust`` preset is the base, as on the command line); each method's
    and each setting's dict is laid over it (``physics`` and other tables are merged), then
    the seed. Run ``<method>-<setting>-seed<k>`` trains into ``out/runs/<name>``; its
    evaluation (``ara3c.evaluate(run, **evaluation)``) goes to ``out/evals/<name>.json`` and
    every result to ``out/results.json`` and ``out/results.csv``.
    """

    out: Union[str, "os.PathLike[str]"]
    seeds: Iterable[int] = (0,)
    methods: Dict[str, Dict[str, Any]] = field(default_factory=lambda: {"ar-a3c": {}})
    settings: Dict[str, Dict[str, Any]] = field(default_factory=lambda: {"default": {}})
    base: Dict[str, Any] = field(default_factory=dict)
    evaluation: Dict[str, Any] = field(default_factory=lambda: {"episodes": 100, "seed": 0})

    def __post_init__(self) -> None:
        # Names become folder names under out/runs: one plain component each.
        for kind, names in (("method", self.methods), ("setting", self.settings)):
            if not isinstance(names, dict):
                raise TypeError(f"Grid {kind}s must be a dict of name -> config fields, got {type(names).__name__}")
            for name in names:
                if not isinstance(name, str) or not _NAME.fullmatch(name):
                    raise _ara3c.Error(
                        f"Grid {kind} name {name!r} is not a plain name (letters, digits, '.', '_', '-'; "
                        "it names a folder under out/runs)")

    def runs(self) -> List[Tuple[str, Dict[str, Any]]]:
        """(name, config fields) of every run, in a fixed order."""
        out = []
        for (m, mc), (s, sc), seed in itertools.product(
            self.methods.items(), self.settings.items(), list(self.seeds)
        ):
            cfg = _merge(_merge(dict(self.base), mc), sc)
            cfg["seed"] = int(seed)
            out.append((f"{m}-{s}-seed{seed}", cfg))
        return out


@dataclass
class Study:
    """The robustness study (``ara3c reproduce --study robustness``): every training method
    at equal environment steps over ``seeds`` seeds, each run measured by the robustness card.
    ``quick``, ``episodes`` and ``config`` (a TOML file over the training defaults) are the
    command's options."""

    out: Union[str, "os.PathLike[str]"] = "robustness"
    seeds: int = 8
    quick: bool = False
    episodes: Optional[int] = None
    config: Optional[Union[str, "os.PathLike[str]"]] = None
    quiet: bool = True

    def _kwargs(self) -> Dict[str, Any]:
        return dict(
            out=os.path.abspath(os.fspath(self.out)),
            seeds=self.seeds,
            quick=self.quick,
            episodes=self.episodes,
            config=None if self.config is None else os.path.abspath(os.fspath(self.config)),
            quiet=self.quiet,
        )


def _merge(a: Dict[str, Any], b: Dict[str, Any]) -> Dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


# ---------------------------------------------------------------------------------------------
# The tasks: plain functions, run in-process by a Ray worker (or by run_local)


def train_run(directory: str, config: Dict[str, Any]) -> Dict[str, Any]:
    """Trains ``config`` into ``directory``: resumes it when it holds a run (a finished one
    returns at once; one with other settings is refused), else trains it afresh. Returns the
    summary. Idempotent, so Ray may rerun it after a lost node."""
    import ara3c

    d = Path(directory)
    fields = dict(config)
    if (d / "config.toml").exists():
        # Only `episodes` may differ on resume: the config's other fields are checked against
        # the run's own.
        run = ara3c.train(fields, resume=d, quiet=True)
    else:
        run = ara3c.train(fields, out=d, quiet=True)
    return run.summary


def _fingerprint(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def evaluate_run(directory: str, evaluation: Dict[str, Any], out_file: str) -> Dict[str, Any]:
    """``ara3c.evaluate(directory, **evaluation)``, cached in ``out_file`` under the policy
    file's SHA-256 and the evaluation's settings."""
    import ara3c

    key = {"policy_sha256": _fingerprint(Path(directory) / "policy.safetensors"), **evaluation}
    f = Path(out_file)
    if f.exists():
        try:
            saved = json.loads(f.read_text())
            if saved.get("key") == key:
                return saved["result"]
        except (ValueError, KeyError):
            pass
    result = ara3c.evaluate(directory, **evaluation)
    f.parent.mkdir(parents=True, exist_ok=True)
    tmp = f.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps({"key": key, "result": result}, indent=1))
    os.replace(tmp, f)
    return result


def _study_step(step: str, kwargs: Dict[str, Any], method: Optional[str] = None, seed: int = 0,
                *_after: Any) -> str:
    # `_after`: results of the tasks this one waits for (Ray passes them resolved).
    return _ara3c.study_step(step, method=method, seed=seed, **kwargs)


def _noop(*_args: Any) -> None:
    return None


def _env_names() -> List[str]:
    # A call into the Rust extension: a task's cost when it does (almost) no work.
    return _ara3c.env_names()


# ---------------------------------------------------------------------------------------------
# Drivers


def _grid_results(grid: Grid, rows: List[Dict[str, Any]]) -> Dict[str, Any]:
    out = Path(grid.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    cols = ["name", "seed", "episodes_finished", "global_steps", "wall_seconds",
            "steps_per_second", "eval_mean", "eval_ci95_low", "eval_ci95_high", "eval_n"]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            s, e = r["summary"], r["evaluation"]["stats"]
            w.writerow([r["name"], s["seed"], s["episodes_finished"], s["global_steps"],
                        s["wall_seconds"], s["steps_per_second"], e["mean"], e["ci95_low"],
                        e["ci95_high"], e["n"]])
    return {"out": str(out), "runs": rows}


def _grid_paths(grid: Grid, name: str) -> Tuple[str, str]:
    out = Path(os.path.abspath(os.fspath(grid.out)))
    return str(out / "runs" / name), str(out / "evals" / f"{name}.json")


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        print(text, file=sys.stderr, flush=True)


def run_local(study_or_grid: Union[Grid, Study], *, quiet: bool = False) -> Any:
    """What :func:`run` does, in this process, one task after another (no Ray): the
    reference a Ray run is compared against."""
    if isinstance(study_or_grid, Study):
        kw = study_or_grid._kwargs()
        return Path(_ara3c.study_step("report", **kw))
    grid = study_or_grid
    rows = []
    for i, (name, cfg) in enumerate(grid.runs()):
        run_dir, eval_file = _grid_paths(grid, name)
        _say(quiet, f"[{i + 1}/{len(grid.runs())}] {name}")
        summary = train_run(run_dir, cfg)
        rows.append({"name": name, "run": run_dir, "summary": summary,
                     "evaluation": evaluate_run(run_dir, grid.evaluation, eval_file)})
    return _grid_results(grid, rows)


def _ray(address: Optional[str], init_kwargs: Dict[str, Any]):
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the machine
        raise _ara3c.Error(f"ara3c.ray needs Ray: pip install ray ({e})") from None
    if not ray.is_initialized():
        if address == "local":
            address = None
            os.environ.pop("RAY_ADDRESS", None)
        ray.init(address=address, **init_kwargs)
    return ray


def run(
    study_or_grid: Union[Grid, Study],
    address: Optional[str] = None,
    *,
    cpus_per_task: Optional[float] = None,
    max_retries: int = 3,
    quiet: bool = False,
    **init_kwargs: Any,
) -> Any:
    """Runs a :class:`Grid` or the robustness :class:`Study` as Ray tasks.

    ``address`` is Ray's (``None``: the cluster in ``RAY_ADDRESS``, else a new local one;
    ``"auto"``; ``"ray://head:10001"``; ``"local"``: a new cluster on this machine); an
    already initialised Ray is used as it is, and ``init_kwargs`` go to ``ray.init``
    (``num_cpus=2``, ...). Each task asks for ``cpus_per_task`` CPUs (default: a grid run's
    ``workers``, 2 unless set; 2 for the study, its runs' default), so that a task's worker
    threads get cores of their own. A task
    whose worker or node dies is rerun up to ``max_retries`` times; it resumes the run from
    its checkpoint.

    Returns what :func:`run_local` returns: for a grid ``{"out", "runs"}`` with each run's
    summary and evaluation (also in ``out/results.json`` and ``.csv``); for the study the path
    of its ``REPORT.md``.
    """
    if not isinstance(study_or_grid, (Grid, Study)):
        raise TypeError(f"ara3c.ray.run takes a Grid or a Study, got {type(study_or_grid).__name__}")
    ray = _ray(address, init_kwargs)
    started = time.monotonic()
    if isinstance(study_or_grid, Study):
        kw = study_or_grid._kwargs()
        cpus = cpus_per_task if cpus_per_task is not None else 2
        opts = dict(num_cpus=cpus, max_retries=max_retries)
        step = ray.remote(**opts)(_study_step)
        jobs = _ara3c.study_jobs(kw["out"], seeds=kw["seeds"], quick=kw["quick"],
                                 episodes=kw["episodes"], config=kw["config"])
        prepared = step.remote("prepare", kw)
        cards = {}
        for m, seed in jobs:
            trained = step.remote("train", kw, m, seed, prepared)
            cards[step.remote("card", kw, m, seed, trained)] = (m, seed)
        pending = list(cards)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                ray.get(ref)
                m, seed = cards[ref]
                _say(quiet, f"[{len(cards) - len(pending)}/{len(cards)}] {m} seed {seed}: "
                            f"trained and carded ({time.monotonic() - started:.0f} s)")
        report = ray.get(step.remote("report", kw, None, 0, *cards.keys()))
        _say(quiet, f"wrote {report} in {time.monotonic() - started:.1f} s")
        return Path(report)
    grid = study_or_grid
    runs = grid.runs()
    refs = {}
    # One remote function per kind and CPU count (each ray.remote exports a function).
    remote: Dict[Any, Any] = {}

    def task(f, cpus):
        if (f, cpus) not in remote:
            remote[(f, cpus)] = ray.remote(num_cpus=cpus, max_retries=max_retries)(f)
        return remote[(f, cpus)]

    for name, cfg in runs:
        run_dir, eval_file = _grid_paths(grid, name)
        cpus = cpus_per_task if cpus_per_task is not None else cfg.get("workers", 2)
        summary = task(train_run, cpus).remote(run_dir, cfg)
        evaluation = task(_evaluate_after, cpus).remote(
            run_dir, grid.evaluation, eval_file, summary)
        refs[name] = (run_dir, summary, evaluation)
    rows = []
    for i, (name, (run_dir, summary, evaluation)) in enumerate(refs.items()):
        rows.append({"name": name, "run": run_dir, "summary": ray.get(summary),
                     "evaluation": ray.get(evaluation)})
        _say(quiet, f"[{i + 1}/{len(refs)}] {name} ({time.monotonic() - started:.0f} s)")
    return _grid_results(grid, rows)


def _evaluate_after(directory: str, evaluation: Dict[str, Any], out_file: str,
                    _trained: Any) -> Dict[str, Any]:
    return evaluate_run(directory, evaluation, out_file)


# ---------------------------------------------------------------------------------------------
# Command line: python -m ara3c.ray study|overhead


def _overhead(address: Optional[str], tasks: int, init_kwargs: Dict[str, Any]) -> None:
    """Round trip of `tasks` empty tasks and of `tasks` tasks calling the Rust library."""
    ray = _ray(address, init_kwargs)
    noop = ray.remote(num_cpus=1)(_noop)
    call = ray.remote(num_cpus=1)(_env_names)
    ray.get([noop.remote() for _ in range(8)])  # start the workers
    ray.get([call.remote() for _ in range(8)])
    for what, f in (("empty task", noop), ("task calling ara3c", call)):
        t = time.perf_counter()
        ray.get([f.remote() for _ in range(tasks)])
        batch = (time.perf_counter() - t) / tasks
        t = time.perf_counter()
        for _ in range(min(tasks, 100)):
            ray.get(f.remote())
        serial = (time.perf_counter() - t) / min(tasks, 100)
        print(f"{what}: {batch * 1e3:.2f} ms per task in a batch of {tasks}, "
              f"{serial * 1e3:.2f} ms one at a time (submit, run, get)")


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ara3c.ray", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    st = sub.add_parser("study", help="the robustness study, every training and card a Ray task")
    st.add_argument("--address", default=None,
                    help="Ray address (auto, ray://head:10001, local); default: RAY_ADDRESS or a new local cluster")
    st.add_argument("--out", default="robustness")
    st.add_argument("--seeds", type=int, default=8)
    st.add_argument("--quick", action="store_true")
    st.add_argument("--episodes", type=int, default=None)
    st.add_argument("--config", default=None)
    st.add_argument("--quiet", action="store_true")
    st.add_argument("--num-cpus", type=int, default=None, help="CPUs of a new local cluster")
    st.add_argument("--local", action="store_true", help="no Ray: run every step here, in order")
    ov = sub.add_parser("overhead", help="Ray's per-task overhead on this cluster")
    ov.add_argument("--address", default=None)
    ov.add_argument("--tasks", type=int, default=200)
    ov.add_argument("--num-cpus", type=int, default=None)
    a = p.parse_args(argv)
    init = {} if a.num_cpus is None else {"num_cpus": a.num_cpus}
    try:
        if a.command == "overhead":
            _overhead(a.address, a.tasks, init)
            return 0
        study = Study(out=a.out, seeds=a.seeds, quick=a.quick, episodes=a.episodes,
                      config=a.config, quiet=a.quiet)
        started = time.monotonic()
        if a.local:
            report = run_local(study)
        else:
            report = run(study, a.address, quiet=a.quiet, **init)
        print(f"wrote {report} in {time.monotonic() - started:.1f} s")
        return 0
    except _ara3c.Error as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted: run the same command again to continue (finished runs are reused)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
