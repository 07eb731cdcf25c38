"""Type stubs of the native module (crates/python/src/lib.rs). Use the package's public API
(`isorl.make`, `isorl.make_vec`, `isorl.sigreg`, …); these are its building blocks."""

from typing import Optional

import numpy as np
import numpy.typing as npt

def env_ids() -> list[str]:
    """The environment ids of this build."""

class Env:
    """One Rust environment."""

    def __init__(self, env_id: str) -> None: ...
    @property
    def id(self) -> str: ...
    def observation_space(self) -> dict:
        """`{"kind": "discrete", "n"}` or `{"kind": "box", "shape", "low", "high"}`."""
    def action_space(self) -> dict: ...
    def reset(self, seed: Optional[int] = None) -> npt.NDArray[np.float32]: ...
    def step_discrete(
        self, action: int
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, float]]: ...
    def step_continuous(
        self, action: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, float]]: ...
    def render(self) -> Optional[npt.NDArray[np.uint8]]:
        """`(height, width, 3)` where the environment draws itself (Atari, MuJoCo)."""

class VecEnv:
    """Rust environments stepped together, same-step autoreset."""

    def __init__(self, env_id: str, num_envs: int) -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def autoreset_mode(self) -> str:
        """`"same_step"`."""
    def single_observation_space(self) -> dict: ...
    def single_action_space(self) -> dict: ...
    def reset(self, seed: int) -> npt.NDArray[np.float32]: ...
    def step_discrete(self, actions: npt.NDArray[np.uint32]) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        npt.NDArray[np.float32],
    ]:
        """(observations, rewards, terminated, truncated, has_final, final observations of the
        environments with has_final, in index order)."""
    def step_continuous(self, actions: npt.NDArray[np.float32]) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        npt.NDArray[np.float32],
    ]: ...
    def drain_episodes(self) -> list[tuple[int, float, int]]: ...

def sigreg_grad(
    z: npt.NDArray[np.float64],
    slices: int,
    points: int,
    t_max: float,
    target: str,
    parts: str,
    flavour: str,
    seed: int,
) -> tuple[float, npt.NDArray[np.float64]]: ...
def diagnose_json(
    z: npt.NDArray[np.float64],
    slices: int,
    points: int,
    t_max: float,
    target: str,
    parts: str,
    flavour: str,
    seed: int,
) -> str: ...
def _panic_for_tests() -> None: ...
def cli(args: list[str]) -> tuple[str, Optional[str], str]:
    """Runs `isorl <args>` here: (kind, run folder of a `train`, text); kind is ok, help,
    usage, not_found, diverged or error."""
def evaluate_json(args: list[str]) -> tuple[str, Optional[str], str]:
    """`isorl eval <args>`'s JSON as text: (kind, json, message)."""
def toml_to_json(text: str) -> str: ...
