"""ara3c's environments as Gymnasium environments (the protagonist's view).

>>> import ara3c.gym
>>> env = ara3c.gym.make("pendulum-v1", m=1.2)          # physics as keyword arguments
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The dynamics, observations and rewards are the Rust environment's: for ``pendulum-v1`` with
default physics they are Gymnasium's own ``Pendulum-v1`` step for step from any state (the
test suite checks it). Initial states are drawn from the same distribution by ara3c's own
generator, so ``reset(seed=0)`` gives another start than Gymnasium's ``reset(seed=0)``.

With ``adversary=RUN`` the adversary co-trained in that run (or another run's) pushes on every
step (its mean action, bounded by D × max torque, D the run's difficulty unless
``difficulty`` is given), as ``ara3c eval --adversary RUN`` plays it: a frozen adversary for
training or testing any Gymnasium learner against it.

The environments are also registered as ``ara3c/<name>`` (e.g.
``gymnasium.make("ara3c/pendulum-v1")``).
"""

from __future__ import annotations

import os
from typing import Any, Dict, Optional, Tuple

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _ara3c

__all__ = ["Ara3cEnv", "make"]

_PENDULUMS = ("pendulum-v0", "pendulum-v1")


def _difficulty_of(adversary: Optional[str]) -> float:
    if adversary is None:
        return 0.0
    meta = _ara3c.load_policy(adversary, None)[1]
    return float(meta.get("difficulty", "0.2"))


def observation_space(name: str, physics: Dict[str, Any], perturb: Optional[Dict[str, Any]], obs_dim: int):
    """The observation space: Gymnasium's own bounds for the pendulums ([1, 1, max_speed]),
    unbounded for the others and under perturbations (noise can leave any bound)."""
    if name in _PENDULUMS and not perturb:
        max_speed = float(_ara3c.env_parameters(name, physics)["max_speed"])
        high = np.array([1.0, 1.0, max_speed], dtype=np.float32)
        return spaces.Box(low=-high, high=high, dtype=np.float32)
    return spaces.Box(low=-np.inf, high=np.inf, shape=(obs_dim,), dtype=np.float32)


class Ara3cEnv(gymnasium.Env):
    """A Gymnasium ``Env`` stepping an ara3c environment in Rust; the protagonist acts.

    ``info`` of each step holds the torques that reached the system (``applied_protagonist``,
    ``applied_adversary``, after clipping and noise).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        name: str = "pendulum-v1",
        *,
        adversary: Optional[os.PathLike] = None,
        difficulty: Optional[float] = None,
        perturb: Optional[Dict[str, Any]] = None,
        render_mode: Optional[str] = None,
        **physics: Any,
    ):
        if render_mode is not None:
            raise ValueError("ara3c environments do not render (render_mode must be None)")
        adversary = None if adversary is None else os.fspath(adversary)
        d = _difficulty_of(adversary) if difficulty is None else float(difficulty)
        self._env = _ara3c.RustEnv(
            name, physics=physics, perturb=perturb, difficulty=d, adversary=adversary
        )
        spec = self._env.spec
        self.name, self.difficulty, self.render_mode = name, d, None
        self.observation_space = observation_space(name, physics, perturb, spec["obs_dim"])
        self.action_space = spaces.Box(
            low=np.asarray(spec["action_low"], dtype=np.float32),
            high=np.asarray(spec["action_high"], dtype=np.float32),
            shape=(spec["action_dim"],),
            dtype=np.float32,
        )
        self._action_dim = spec["action_dim"]

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[np.ndarray, Dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None and seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed}")
        obs = self._env.reset(seed)
        if options and "state" in options:
            obs = self._env.set_state([float(x) for x in options["state"]])
        return obs.astype(np.float32), {}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.size != self._action_dim:
            raise ValueError(
                f"action must have {self._action_dim} value(s) (the action space's shape "
                f"({self._action_dim},)), got shape {a.shape}"
            )
        a = a.reshape(self._action_dim)
        obs, reward, terminated, truncated, ap, aa = self._env.step(np.ascontiguousarray(a))
        info = {"applied_protagonist": ap, "applied_adversary": aa}
        return obs.astype(np.float32), float(reward), bool(terminated), bool(truncated), info

    @property
    def state(self) -> np.ndarray:
        """The internal state (for the pendulum ``[theta, thetadot]``)."""
        return self._env.state()

    def set_state(self, state) -> np.ndarray:
        """Sets the internal state exactly and returns the observation, as after a reset."""
        return self._env.set_state([float(x) for x in state]).astype(np.float32)


def make(name: str = "pendulum-v1", **kwargs: Any) -> Ara3cEnv:
    """An ara3c environment as a ``gymnasium.Env``: ``make("pendulum-v1", m=1.2,
    adversary="runs/robust", perturb={"obs_noise": 0.05})``. Keyword arguments other than
    ``adversary``, ``difficulty`` and ``perturb`` are the environment's parameters
    (``ara3c env list``)."""
    return Ara3cEnv(name, **kwargs)


for _name in _ara3c.env_names():
    _id = f"ara3c/{_name}"
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=Ara3cEnv, kwargs={"name": _name})
