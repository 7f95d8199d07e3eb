"""ara3c from Python: train, evaluate, attack and load adversary-robust (AR-A3C) policies.

Everything heavy runs in Rust (the same library as the ``ara3c`` command line), with the GIL
released; errors are :class:`ara3c.Error` with the command line's one-line messages.

>>> import ara3c
>>> run = ara3c.train(episodes=200, workers=1, seed=0, out="runs/quick")  # doctest: +SKIP
>>> run.summary["episodes_finished"]                                      # doctest: +SKIP
200
>>> pi = run.policy                                                       # doctest: +SKIP
>>> pi.act([[1.0, 0.0, 0.0]])                                             # doctest: +SKIP
array([[...]])

Environments in the Python standards: :mod:`ara3c.gym` (Gymnasium) and :mod:`ara3c.pettingzoo`
(PettingZoo's parallel API); both need their packages installed.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Union

import numpy as np

from . import _ara3c
from ._ara3c import Error, __version__

__all__ = [
    "Error",
    "Run",
    "Policy",
    "train",
    "load_policy",
    "evaluate",
    "attack",
    "robustness",
    "env_names",
    "__version__",
]

PathLike = Union[str, "os.PathLike[str]"]


def _num(text: str) -> Any:
    """A CSV cell as a number where it is one (empty cells are None)."""
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


class Run:
    """A training run on disk (``ara3c train``'s run directory).

    Attributes read the directory's files when asked, so a ``Run`` of a run still training (or
    of a finished one, opened later with ``ara3c.Run(path)``) shows its current state.
    """

    def __init__(self, directory: PathLike):
        self.directory = Path(directory)
        if not (self.directory / "config.toml").exists():
            raise Error(f"{self.directory} is not a run directory (no config.toml)")

    def __repr__(self) -> str:
        return f"ara3c.Run({str(self.directory)!r})"

    @property
    def summary(self) -> Dict[str, Any]:
        """``summary.json``: episodes, steps, steps/s, final moving average, interrupted, ..."""
        path = self.directory / "summary.json"
        if not path.exists():
            raise Error(f"{self.directory} has no summary.json yet (it has not finished)")
        return json.loads(path.read_text())

    @property
    def config(self) -> Dict[str, Any]:
        """The resolved configuration of the run (``config.toml``), every default filled in."""
        return _ara3c.read_run_config(str(self.directory))

    @property
    def progress(self) -> List[Dict[str, Any]]:
        """``progress.csv`` as a list of dicts, one per finished episode (numbers as numbers)."""
        with open(self.directory / "progress.csv", newline="") as f:
            return [{k: _num(v) for k, v in row.items()} for row in csv.DictReader(f)]

    @property
    def evals(self) -> List[Dict[str, Any]]:
        """``evals.csv`` (evaluations during training, with ``eval_every``); empty without."""
        path = self.directory / "evals.csv"
        if not path.exists():
            return []
        with open(path, newline="") as f:
            return [{k: _num(v) for k, v in row.items()} for row in csv.DictReader(f)]

    @property
    def policy(self) -> "Policy":
        """The trained protagonist (``policy.safetensors``)."""
        return load_policy(self.directory)

    @property
    def best_policy(self) -> "Policy":
        """The policy of the best evaluation during training (``best.safetensors``)."""
        return load_policy(self.directory, policy_choice="best")


class Policy:
    """A trained protagonist, loaded from a policy file (docs/policy-format.md).

    ``act`` runs ara3c's own forward pass, so its actions are ``ara3c eval``'s.
    """

    def __init__(self, path: str, metadata: Dict[str, str], protagonist, adversary, tensors):
        self.path = Path(path)
        #: The file's ``__metadata__`` (strings), e.g. ``env``, ``algo``, ``activation``.
        self.metadata: Dict[str, str] = metadata
        self._agent = protagonist
        self._adversary = adversary
        self._tensors: Dict[str, np.ndarray] = tensors
        self._prefix = "protagonist"

    def __repr__(self) -> str:
        return (
            f"ara3c.Policy({str(self.path)!r}, env={self.metadata.get('env')!r}, "
            f"obs_dim={self.obs_dim}, action_dim={self.action_dim})"
        )

    @property
    def obs_dim(self) -> int:
        """Observation values the network reads (k × the environment's with obs_history k)."""
        return self._agent.obs_dim

    @property
    def action_dim(self) -> int:
        return self._agent.action_dim

    @property
    def action_bound(self) -> float:
        """The policy acts within ±action_bound (the actuator limit of a symmetric action box;
        1 for an asymmetric box, which :meth:`act` maps onto ``metadata["action_low"]`` ..
        ``metadata["action_high"]``)."""
        return self._agent.bound

    @property
    def weights(self) -> Dict[str, np.ndarray]:
        """Every tensor of the file as a float32 array, under the documented names, e.g.
        ``protagonist.actor.hidden0.weight`` of shape ``[200, obs_dim]`` (copies: changing
        them does not change the policy)."""
        return {k: v.copy() for k, v in self._tensors.items()}

    @property
    def adversary(self) -> Optional["Policy"]:
        """The co-trained adversary (actions in [-1, 1], scaled by D × max torque by the
        environment), or None for an A3C run."""
        if self._adversary is None:
            return None
        adv = Policy.__new__(Policy)
        adv.path, adv.metadata, adv._tensors = self.path, self.metadata, self._tensors
        adv._agent, adv._adversary, adv._prefix = self._adversary, None, "adversary"
        return adv

    def act(self, obs, stochastic: bool = False, seed: Optional[int] = None) -> np.ndarray:
        """Actions for one observation (shape ``(obs_dim,)`` → ``(action_dim,)``) or a batch
        (``(n, obs_dim)`` → ``(n, action_dim)``): the mean μ(s), or with ``stochastic`` a
        sample of π(·|s) clipped to the bound (``seed`` makes it repeatable)."""
        x = np.asarray(obs, dtype=np.float64)
        single = x.ndim == 1
        if x.ndim not in (1, 2):
            raise ValueError(f"obs must be 1-D or 2-D (a batch), got shape {x.shape}")
        out = self._agent.act(np.ascontiguousarray(np.atleast_2d(x)), stochastic, seed)
        return out[0] if single else out

    def value(self, obs) -> Union[float, np.ndarray]:
        """V(s) of the critic, in the run's scaled reward units: a float for one observation,
        an array for a batch."""
        x = np.asarray(obs, dtype=np.float64)
        single = x.ndim == 1
        out = self._agent.value(np.ascontiguousarray(np.atleast_2d(x)))
        return float(out[0]) if single else out

    def to_torch(self):
        """The actor as a ``torch.nn.Module`` mapping a batch of observations (float32) to μ,
        built from :attr:`weights` as docs/policy-format.md describes (needs PyTorch; the
        module computes what :meth:`act` computes, in float32)."""
        from ._torch import actor_module

        return actor_module(self._tensors, self.metadata, self._prefix, self._agent.bound)


def _fields(config, fields: Dict[str, Any]):
    """(overrides, config file) from ``config`` (None, a dict or a TOML file) and fields."""
    overrides: Dict[str, Any] = {}
    path = None
    if config is None:
        pass
    elif isinstance(config, dict):
        overrides.update(config)
    elif isinstance(config, (str, os.PathLike)):
        path = os.fspath(config)
    else:
        raise TypeError("config must be None, a dict of fields or the path of a TOML file")
    for key, value in fields.items():
        if isinstance(value, dict) and isinstance(overrides.get(key), dict):
            overrides[key] = {**overrides[key], **value}
        else:
            overrides[key] = value
    return overrides, path


def train(
    config: Union[None, Dict[str, Any], PathLike] = None,
    *,
    out: Optional[PathLike] = None,
    preset: Optional[str] = None,
    resume: Optional[PathLike] = None,
    callback: Optional[Callable[[Dict[str, Any]], Optional[bool]]] = None,
    quiet: bool = False,
    env_name: Optional[str] = None,
    **fields: Any,
) -> Run:
    """Trains AR-A3C (or A3C) in Rust into a run directory, as ``ara3c train`` does.

    ``config`` is None, a dict of config fields or the path of a TOML config file; ``fields``
    (e.g. ``episodes=500, workers=1, seed=3, actor_lr=3e-4, physics={"m": 1.2}``) override
    it. With no config, preset or ``algo="a3c"`` the ``robust`` preset is the base, as on the
    command line. ``resume=DIR`` continues a run from its checkpoint (only ``episodes`` may
    change).

    ``callback(episode)`` is called with a dict per finished episode (``episode``,
    ``global_step``, ``protagonist_return``, ``adversary_return``, ``moving_average``,
    ``difficulty``, ...); returning ``False`` stops training cleanly (the run is saved and its
    summary says ``interrupted``); an exception it raises stops training and is re-raised after
    the checkpoint is written.

    Ctrl-C (KeyboardInterrupt) stops at the next safe point with the checkpoint written, then
    raises KeyboardInterrupt; continue with ``ara3c.train(resume=DIR)``.

    ``env`` is a registered environment's name or a callable returning a Gymnasium
    environment (``env=lambda: gymnasium.make("Pendulum-v1")``): the Rust learners then train
    on it, each worker stepping its own instance and taking the GIL only for ``reset`` and
    ``step``. It needs 1-D ``Box`` spaces with a finite action box (an asymmetric one is
    played in [-1, 1] and mapped onto it; :class:`Error` says what is wrong otherwise), and its episodes must end (``gymnasium.make``'s time
    limit); training is protagonist-only (``algo`` defaults to ``"a3c"``) and the run records the environment as ``py:<its id>`` (or
    ``env_name``). An exception the environment raises stops training and is raised here, with
    its own type and message. To resume such a run, pass the same ``env`` again.
    """
    external = None
    make_env = fields.get("env")
    if make_env is not None and not isinstance(make_env, (str, os.PathLike)):
        from . import _external

        description, maker = _external.prepare(make_env)
        name = _external.external_name(description, env_name)
        fields["env"] = name
        if resume is None and preset is None and config is None:
            fields.setdefault("algo", "a3c")
        external = (name, description, maker)
    elif env_name is not None:
        raise TypeError("env_name names an environment given as a callable (env=make_env)")
    overrides, path = _fields(config, fields)
    if resume is not None and external is not None:
        # The run's config names the environment; only the callable is given again.
        overrides.pop("env", None)
    directory, _summary = _ara3c.train(
        overrides,
        preset=preset,
        config=path,
        resume=None if resume is None else os.fspath(resume),
        out=None if out is None else os.fspath(out),
        quiet=quiet,
        callback=callback,
        external=external,
    )
    return Run(directory)


def resolve_config(
    config: Union[None, Dict[str, Any], PathLike] = None,
    *,
    preset: Optional[str] = None,
    **fields: Any,
) -> Dict[str, Any]:
    """The configuration :func:`train` would train with, every default filled in
    (``ara3c train --print-config``)."""
    overrides, path = _fields(config, fields)
    return _ara3c.resolve_config(overrides, preset=preset, config=path)


def load_policy(path: PathLike, policy_choice: Optional[str] = None) -> Policy:
    """Loads a policy: a run directory (its ``policy.safetensors``, or ``best.safetensors``
    with ``policy_choice="best"``) or a policy file."""
    return Policy(*_ara3c.load_policy(os.fspath(path), policy_choice))


def evaluate(
    policy: PathLike,
    *,
    episodes: int = 100,
    seed: int = 0,
    env: Optional[str] = None,
    difficulty: Optional[float] = None,
    adversary: str = "none",
    inverse_k: float = 1.0,
    stochastic: bool = False,
    policy_choice: Optional[str] = None,
    physics: Optional[Dict[str, Any]] = None,
    perturb: Optional[Dict[str, Any]] = None,
) -> Dict[str, Any]:
    """``ara3c eval --json``: returns of a protagonist under any physics, perturbation and
    adversary (``none``, ``random``, ``inverse``, ``own`` or another run's path). The dict has
    ``stats`` (mean, ci95_low, ci95_high, std, min, q05, median, max, n) and ``returns``."""
    return _ara3c.evaluate(
        os.fspath(policy),
        episodes=episodes,
        seed=seed,
        env=env,
        difficulty=difficulty,
        adversary=os.fspath(adversary),
        inverse_k=inverse_k,
        stochastic=stochastic,
        policy_choice=policy_choice,
        physics=physics,
        perturb=perturb,
    )


def attack(
    policy: PathLike,
    *,
    difficulty: float = 0.2,
    episodes: int = 3000,
    seed: int = 0,
    eval_episodes: int = 100,
    eval_seed: int = 0,
    out: Optional[PathLike] = None,
    policy_choice: Optional[str] = None,
    workers: Optional[int] = None,
    quiet: bool = True,
) -> Dict[str, Any]:
    """``ara3c attack --json``: trains a best-response adversary against the frozen protagonist
    and returns the protagonist's returns without an adversary (``clean``), against its own
    (``own_adversary``) and against the attacker (``best_response``)."""
    return _ara3c.attack(
        os.fspath(policy),
        difficulty=difficulty,
        episodes=episodes,
        seed=seed,
        eval_episodes=eval_episodes,
        eval_seed=eval_seed,
        out=None if out is None else os.fspath(out),
        policy_choice=policy_choice,
        workers=workers,
        quiet=quiet,
    )


def robustness(
    policies: Union[PathLike, List[PathLike]],
    *,
    out: PathLike = "card",
    episodes: Optional[int] = None,
    seed: int = 0,
    attack_episodes: Optional[int] = None,
    baseline: Optional[List[str]] = None,
    quiet: bool = True,
) -> Dict[str, Any]:
    """``ara3c robustness --json``: the robustness card of one or several runs (``LABEL=RUN``
    groups runs under a method label). Also writes card.json, card.md, card.png to ``out``."""
    if isinstance(policies, (str, os.PathLike)):
        policies = [policies]
    return _ara3c.robustness(
        [os.fspath(p) for p in policies],
        out=os.fspath(out),
        episodes=episodes,
        seed=seed,
        attack_episodes=attack_episodes,
        baseline=list(baseline or []),
        quiet=quiet,
    )


def env_names() -> List[str]:
    """The registered environments (``ara3c env list``)."""
    return _ara3c.env_names()
