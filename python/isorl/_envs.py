"""The Rust environments as Gymnasium's `Env` and `VectorEnv`.

Steps run in Rust with the GIL released; every call returns fresh NumPy arrays (float32
observations of the environment's shape). The vector env resets finished environments in the
step that ended them (Gymnasium's `AutoresetMode.SAME_STEP`): the observation returned for such
an environment is the next episode's first, and `info["final_obs"]` / `info["_final_obs"]` hold
the finished episode's last one, as Gymnasium's `SyncVectorEnv` reports them in that mode.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Union

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from . import _isorl

__all__ = ["IsorlEnv", "IsorlVectorEnv", "env_ids", "gymnasium_id", "make", "make_vec"]

_MAX_SEED = 2**64 - 1


def env_ids() -> list:
    """The environment ids of this build (MinAtar games and classic control; MuJoCo tasks
    in a `mujoco` build)."""
    return list(_isorl.env_ids())


def _space(d: dict) -> spaces.Space:
    if d["kind"] == "discrete":
        return spaces.Discrete(int(d["n"]))
    shape = tuple(d["shape"])
    low = np.asarray(d["low"], dtype=np.float32).reshape(shape)
    high = np.asarray(d["high"], dtype=np.float32).reshape(shape)
    return spaces.Box(low=low, high=high, shape=shape, dtype=np.float32)


def _seed(seed: Any) -> Optional[int]:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int or None, not {type(seed).__name__}")
    seed = int(seed)
    if not 0 <= seed <= _MAX_SEED:
        raise ValueError(f"seed {seed}: must be in 0 … 2**64 - 1")
    return seed


class IsorlEnv(gymnasium.Env):
    """One isorl environment (`isorl.make`, `gymnasium.make("isorl/<id>")`).

    Episodes end as the Rust environment ends them (its own time limits included); after
    `terminated` or `truncated`, call `reset`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, env_id: str, render_mode: Optional[str] = None):
        self._env = _isorl.Env(env_id)
        self.env_id = env_id
        self.observation_space = _space(self._env.observation_space())
        self.action_space = _space(self._env.action_space())
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: isorl environments render 'rgb_array'")
        if render_mode == "rgb_array" and self._env.render() is None:
            raise ValueError(
                f"{env_id} draws no picture of itself yet (Atari and MuJoCo do); "
                "use render_mode=None"
            )
        self.render_mode = render_mode

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = _seed(seed)
        super().reset(seed=seed)
        return self._env.reset(seed), {}

    def step(self, action):
        if isinstance(self.action_space, spaces.Discrete):
            a = np.asarray(action)
            if a.shape not in ((), (1,)) or not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"action {action!r}: one integer in 0 … {self.action_space.n - 1}")
            a = int(a.reshape(()))
            if a < 0:
                raise ValueError(f"action {a}: one integer in 0 … {self.action_space.n - 1}")
            obs, reward, terminated, truncated, info = self._env.step_discrete(a)
        else:
            a = np.ascontiguousarray(action, dtype=np.float32).reshape(-1)
            obs, reward, terminated, truncated, info = self._env.step_continuous(a)
        return obs, float(reward), bool(terminated), bool(truncated), dict(info)

    def render(self):
        """The environment's picture, `(height, width, 3)` uint8 (`render_mode="rgb_array"`)."""
        if self.render_mode is None:
            return None
        return self._env.render()


class IsorlVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` isorl environments stepped together in Rust (`isorl.make_vec`,
    `gymnasium.make_vec("isorl/<id>", num_envs)`). Environment `i` is seeded `seed + i`, as
    Gymnasium's `SyncVectorEnv` seeds its environments from one int."""

    def __init__(self, env_id: str, num_envs: int = 1, render_mode: Optional[str] = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs must be an int, not {type(num_envs).__name__}")
        if num_envs < 1:
            raise ValueError(f"num_envs {num_envs}: at least 1")
        if render_mode is not None:
            raise ValueError("isorl vector environments do not render; use render_mode=None")
        self._env = _isorl.VecEnv(env_id, int(num_envs))
        self.env_id = env_id
        self.num_envs = int(num_envs)
        self.render_mode = None
        self.metadata = {
            "autoreset_mode": {"same_step": AutoresetMode.SAME_STEP}[self._env.autoreset_mode],
            "render_modes": [],
        }
        self.single_observation_space = _space(self._env.single_observation_space())
        self.single_action_space = _space(self._env.single_action_space())
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(
        self,
        *,
        seed: Union[int, Sequence[int], None] = None,
        options: Optional[dict] = None,
    ):
        if seed is not None and not isinstance(seed, (int, np.integer)):
            seeds = [_seed(s) for s in seed]
            if len(seeds) != self.num_envs or any(s != seeds[0] + i for i, s in enumerate(seeds)):
                raise ValueError(
                    "seed: one int, or a list of num_envs consecutive ints (environment i gets "
                    "seed + i)"
                )
            seed = seeds[0]
        seed = _seed(seed)
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seed)
        else:
            seed = int(self.np_random.integers(0, 2**63))
        return self._env.reset(seed), {}

    def step(self, actions):
        if isinstance(self.single_action_space, spaces.Discrete):
            a = np.asarray(actions)
            n = self.single_action_space.n
            if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
                raise ValueError(
                    f"actions of shape {a.shape} and dtype {a.dtype}: one integer in 0 … {n - 1} "
                    f"per environment, shape ({self.num_envs},)"
                )
            if a.size and (a.min() < 0 or a.max() >= n):
                raise ValueError(f"actions {a.tolist()}: each must be in 0 … {n - 1}")
            out = self._env.step_discrete(np.ascontiguousarray(a, dtype=np.uint32))
        else:
            dim = self.single_action_space.shape[0]
            a = np.ascontiguousarray(actions, dtype=np.float32)
            if a.shape != (self.num_envs, dim):
                raise ValueError(
                    f"actions of shape {a.shape}: one vector of {dim} per environment, shape "
                    f"({self.num_envs}, {dim})"
                )
            out = self._env.step_continuous(a)
        obs, rewards, terminated, truncated, has_final, final_obs = out
        infos: dict = {}
        if has_final.any():
            # What Gymnasium's `_add_info` builds from each ended environment's
            # {"final_obs": obs, "final_info": {}}, built at once.
            objects = np.full(self.num_envs, None, dtype=object)
            for j, i in enumerate(np.flatnonzero(has_final)):
                objects[i] = final_obs[j]
            infos = {
                "final_obs": objects,
                "_final_obs": has_final,
                "final_info": {},
                "_final_info": has_final.copy(),
            }
        return obs, rewards.astype(np.float64), terminated, truncated, infos

    def episodes(self) -> list:
        """The episodes finished since the last call: `(env_index, return, length)` each, the
        return raw (undiscounted, unclipped)."""
        return self._env.drain_episodes()


def make(env_id: str, *, seed: Optional[int] = None, **kwargs) -> gymnasium.Env:
    """One isorl environment as a `gymnasium.Env`; `seed` resets it once with that seed (the
    next `reset()` without a seed continues from there)."""
    env = IsorlEnv(env_id, **kwargs)
    if seed is not None:
        env.reset(seed=seed)
    return env


def make_vec(env_id: str, num_envs: int, *, seed: Optional[int] = None, **kwargs):
    """`num_envs` isorl environments as a `gymnasium.vector.VectorEnv`; `seed` resets them
    once (environment `i` with `seed + i`)."""
    envs = IsorlVectorEnv(env_id, num_envs, **kwargs)
    if seed is not None:
        envs.reset(seed=seed)
    return envs


def gymnasium_id(env_id: str) -> str:
    """The Gymnasium id an isorl id is registered under: `isorl/<id>`, a `/` inside the id (the
    original-rules MinAtar games, `MinAtar/Breakout`) written `-` (`isorl/MinAtar-Breakout`),
    since Gymnasium's ids have one namespace."""
    return "isorl/" + env_id.replace("/", "-")


def _register() -> None:
    """Registers every id of this build with Gymnasium ([`gymnasium_id`])."""
    for env_id in env_ids():
        full = gymnasium_id(env_id)
        if full in gymnasium.registry:
            continue
        gymnasium.register(
            id=full,
            entry_point="isorl._envs:IsorlEnv",
            vector_entry_point="isorl._envs:IsorlVectorEnv",
            kwargs={"env_id": env_id},
        )
