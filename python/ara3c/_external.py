"""Training on a user's own Gymnasium environment: ``ara3c.train(env=make_env)``.

The Rust workers step the environment themselves (each worker makes its own with
``make_env()``), taking the GIL only for ``reset`` and ``step``. This module checks what the
learners can train on and describes it to Rust; the stepping is in ``python/src/gym_env.rs``.

What is supported (the learners' own model): a 1-D ``Box`` observation space and a 1-D
finite ``Box`` action space. A box symmetric about zero with one bound for every value is
played in its own units; any other (``low != -high``, bounds that differ by value) is played in
[-1, 1] and mapped affinely onto the box, in training and by ``Policy.act`` alike. Episodes must
end, by ``truncated`` from the time limit ``gymnasium.make`` adds or by the environment itself
(a worker never cuts an episode). The environment has no adversary input, so training on it
is protagonist-only (``algo="a3c"``, the default here).
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np

from ._ara3c import Error


def _space_name(space: Any) -> str:
    return f"{type(space).__name__}{getattr(space, 'shape', '')}"


def _is_box(space: Any) -> bool:
    # Any gymnasium.spaces.Box (imported lazily: gymnasium is optional for the package).
    try:
        from gymnasium import spaces
    except ImportError:  # pragma: no cover - an env from gymnasium implies gymnasium
        return False
    return isinstance(space, spaces.Box)


def describe(env: Any) -> Dict[str, Any]:
    """What the Rust side needs to know about ``env``, or :class:`ara3c.Error` saying why it
    cannot be trained on."""
    obs_space = getattr(env, "observation_space", None)
    act_space = getattr(env, "action_space", None)
    if obs_space is None or act_space is None or not hasattr(env, "step"):
        raise Error(
            f"env: make_env() returned a {type(env).__name__}, not a Gymnasium environment "
            "(it needs observation_space, action_space, reset and step)"
        )
    if not _is_box(obs_space) or len(obs_space.shape) != 1:
        raise Error(
            f"env: ara3c trains on a 1-D Box observation space, not {_space_name(obs_space)} "
            "(flatten it with gymnasium.wrappers.FlattenObservation)"
        )
    if not _is_box(act_space) or len(act_space.shape) != 1:
        raise Error(
            f"env: ara3c trains continuous control, a 1-D Box action space, not "
            f"{_space_name(act_space)} (discrete actions are not supported)"
        )
    low = np.asarray(act_space.low, dtype=np.float64)
    high = np.asarray(act_space.high, dtype=np.float64)
    finite = np.all(np.isfinite(low)) and np.all(np.isfinite(high))
    if not finite or not np.all(low < high):
        raise Error(
            f"env: the action space must be a finite box with low < high in every value, not "
            f"low={low.tolist()} high={high.tolist()} (wrap the environment in "
            "gymnasium.wrappers.RescaleAction(env, -1.0, 1.0) or ClipAction)"
        )
    # Informational (the run's spec records it): the environment ends its own episodes, by
    # `truncated` from gymnasium.make's TimeLimit or its own; 0 = not known.
    spec = getattr(env, "spec", None)
    time_limit = getattr(spec, "max_episode_steps", None) if spec is not None else None
    name = getattr(spec, "id", None) or type(env.unwrapped).__name__
    return {
        "id": str(name),
        "obs_dim": int(obs_space.shape[0]),
        "action_dim": int(act_space.shape[0]),
        "action_low": low.tolist(),
        "action_high": high.tolist(),
        "time_limit": int(time_limit or 0),
        "action_float32": bool(np.dtype(act_space.dtype) == np.float32),
    }


def prepare(make_env: Callable[[], Any]) -> Tuple[Dict[str, Any], Callable[[], Any]]:
    """(description, maker): ``maker()`` calls ``make_env()`` and checks that every instance
    has the spaces of the first (each worker makes its own)."""
    if not callable(make_env):
        raise TypeError(
            "env must be a registered environment's name or a callable returning a "
            "Gymnasium environment (e.g. lambda: gymnasium.make('Pendulum-v1'))"
        )
    probe = make_env()
    try:
        first = describe(probe)
    finally:
        close = getattr(probe, "close", None)
        if close is not None:
            close()

    def maker() -> Any:
        env = make_env()
        if describe(env) != first:
            raise Error(
                "env: make_env() returned environments with different spaces or time limits"
            )
        return env

    return first, maker


def external_name(description: Dict[str, Any], name: Optional[str]) -> str:
    """The name the run records for the environment: ``py:<its Gymnasium id>`` unless given."""
    return name if name is not None else f"py:{description['id']}"
