"""``sb3_vec_env``: a Stable-Baselines3 ``VecEnv`` over ``FunctionalVectorEnv`` (N envs, one compiled step).

SB3's conventions: ``reset()`` returns the observations only (seeded by ``seed`` on the first reset, or by
``seed(s)`` before a later one); ``step`` returns float32 rewards, ``dones = terminated | truncated`` and one info
dict per env, which for an env whose episode ended holds ``terminal_observation`` and
``TimeLimit.truncated`` (the next episode's first observation is already in ``obs``). Wrap it in
``VecMonitor`` for episode returns.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from cagefree.functional.vector import FunctionalVectorEnv
from cagefree.seeding import check_seed


class SB3FunctionalVecEnv(VecEnv):
    """SB3 ``VecEnv`` stepping a ``FunctionalVectorEnv``."""

    def __init__(self, vector_env: FunctionalVectorEnv, seed: int | None = None):
        self.vector_env = vector_env
        self.render_mode = None
        super().__init__(vector_env.num_envs, vector_env.single_observation_space, vector_env.single_action_space)
        self._next_seed = check_seed(seed)
        self._actions = None

    def reset(self):
        obs, _ = self.vector_env.reset(seed=self._next_seed)
        self._next_seed = None
        self._reset_seeds()
        return obs

    def seed(self, seed: int | None = None):
        """The seed of the next ``reset`` (env i's stream is split from it); returns it per env."""
        self._next_seed = check_seed(seed)
        return [seed] * self.num_envs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.vector_env.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {"terminal_observation": info["final_obs"][i],
                        "TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.vector_env.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = self.render_mode if attr_name == "render_mode" else getattr(self.vector_env, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"the functional envs have no per-env attributes to set ({attr_name!r})")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise AttributeError(f"the functional envs have no per-env methods ({method_name!r})")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def sb3_vec_env(env_id: str, num_envs: int, seed: int | None = None,
                config: Mapping[str, Any] | None = None) -> SB3FunctionalVecEnv:
    """An SB3 ``VecEnv`` of ``num_envs`` functional copies of ``env_id`` (``config``: the scenario params)."""
    return SB3FunctionalVecEnv(FunctionalVectorEnv(env_id, num_envs, config), seed)
