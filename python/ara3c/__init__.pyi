"""Type stubs of ara3c (the pure-Python package over the Rust extension)."""

import os
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Union

import numpy as np
import numpy.typing as npt

PathLike = Union[str, os.PathLike[str]]
__version__: str

class Error(Exception):
    """An ara3c error; the message is the CLI's one line."""

class Run:
    directory: Path
    def __init__(self, directory: PathLike) -> None: ...
    @property
    def summary(self) -> Dict[str, Any]: ...
    @property
    def config(self) -> Dict[str, Any]: ...
    @property
    def progress(self) -> List[Dict[str, Any]]: ...
    @property
    def evals(self) -> List[Dict[str, Any]]: ...
    @property
    def policy(self) -> Policy: ...
    @property
    def best_policy(self) -> Policy: ...

class Policy:
    path: Path
    metadata: Dict[str, str]
    @property
    def obs_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def action_bound(self) -> float: ...
    @property
    def weights(self) -> Dict[str, npt.NDArray[np.float32]]: ...
    @property
    def adversary(self) -> Optional[Policy]: ...
    def act(
        self, obs: npt.ArrayLike, stochastic: bool = ..., seed: Optional[int] = ...
    ) -> npt.NDArray[np.float64]: ...
    def value(self, obs: npt.ArrayLike) -> Union[float, npt.NDArray[np.float64]]: ...
    def to_torch(self) -> Any: ...

def train(
    config: Union[None, Dict[str, Any], PathLike] = ...,
    *,
    out: Optional[PathLike] = ...,
    preset: Optional[str] = ...,
    resume: Optional[PathLike] = ...,
    callback: Optional[Callable[[Dict[str, Any]], Optional[bool]]] = ...,
    quiet: bool = ...,
    env_name: Optional[str] = ...,
    env: Union[str, Callable[[], Any], None] = ...,
    **fields: Any,
) -> Run: ...
def resolve_config(
    config: Union[None, Dict[str, Any], PathLike] = ...,
    *,
    preset: Optional[str] = ...,
    **fields: Any,
) -> Dict[str, Any]: ...
def load_policy(path: PathLike, policy_choice: Optional[str] = ...) -> Policy: ...
def evaluate(
    policy: PathLike,
    *,
    episodes: int = ...,
    seed: int = ...,
    env: Optional[str] = ...,
    difficulty: Optional[float] = ...,
    adversary: str = ...,
    inverse_k: float = ...,
    stochastic: bool = ...,
    policy_choice: Optional[str] = ...,
    physics: Optional[Dict[str, Any]] = ...,
    perturb: Optional[Dict[str, Any]] = ...,
) -> Dict[str, Any]: ...
def attack(
    policy: PathLike,
    *,
    difficulty: float = ...,
    episodes: int = ...,
    seed: int = ...,
    eval_episodes: int = ...,
    eval_seed: int = ...,
    out: Optional[PathLike] = ...,
    policy_choice: Optional[str] = ...,
    workers: Optional[int] = ...,
    quiet: bool = ...,
) -> Dict[str, Any]: ...
def robustness(
    policies: Union[PathLike, List[PathLike]],
    *,
    out: PathLike = ...,
    episodes: Optional[int] = ...,
    seed: int = ...,
    attack_episodes: Optional[int] = ...,
    baseline: Optional[List[str]] = ...,
    quiet: bool = ...,
) -> Dict[str, Any]: ...
def env_names() -> List[str]: ...
