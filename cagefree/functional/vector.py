"""``FunctionalVectorEnv``: a Gymnasium ``VectorEnv`` stepping N copies of a functional env in one compiled call.

What ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", config=...)`` returns for the
thesis ids. NumPy in and out; actions are checked at this boundary as the class envs check them (wrong shape,
non-finite, Discrete out of range -> ``ValueError``; Box actions are clipped). Episodes auto-reset in the same
step (``AutoresetMode.SAME_STEP``, as gymnax does): where an env's episode ended, ``obs`` is already the next
episode's first observation and ``info["final_obs"]`` / ``info["final_info"]`` hold the last one (masks
``info["_final_obs"]``, ``info["_final_info"]``). ``info`` carries the scenario's per-step metrics as arrays of
length N (pytrees, such as measured histories, with NumPy leaves), each with its ``_name`` mask (all True).
``max_resets``: resets computed per step round (``cagefree.functional.batch.step_batch``); ``"auto"`` resets
every env every step (gymnax's way) unless the env's reset is costly, then ⌈N / 16⌉ per round.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces as gym_spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from gymnax.environments import spaces as gymnax_spaces

from cagefree.actions import check_batch_action
from cagefree.functional.batch import check_max_resets, default_max_resets, step_batch
from cagefree.seeding import check_seed

MAX_ENVS = 2**20  # num_envs bound: states and observations of more copies would not fit in memory
GYMNAX_KEYS = ("terminated", "truncated", "final_observation")  # what gymnax adds to info; returned otherwise


def gymnasium_space(space: gymnax_spaces.Space) -> gym_spaces.Space:
    """The Gymnasium space of a gymnax Box or Discrete space."""
    if isinstance(space, gymnax_spaces.Discrete):
        return gym_spaces.Discrete(int(space.n))
    if isinstance(space, gymnax_spaces.Box):
        low = np.broadcast_to(np.asarray(space.low, np.float32), space.shape)
        high = np.broadcast_to(np.asarray(space.high, np.float32), space.shape)
        return gym_spaces.Box(low, high, dtype=np.float32)
    raise TypeError(f"unsupported gymnax space {space!r}")


def check_num_envs(num_envs: Any) -> int:
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or not 1 <= num_envs <= MAX_ENVS:
        raise ValueError(f"num_envs must be an integer in [1, {MAX_ENVS}], got {num_envs!r}")
    return int(num_envs)


def env_keys(seed: int | Sequence[int] | None, num_envs: int, rng: np.random.Generator) -> jax.Array:
    """(num_envs, 2) uint32 keys: split from one seed, one key per seed of a list, or drawn from ``rng``."""
    if isinstance(seed, Sequence) and not isinstance(seed, str):
        if len(seed) != num_envs:
            raise ValueError(f"a list of seeds must have one per env ({num_envs}), got {len(seed)}")
        return jnp.stack([jax.random.PRNGKey(check_seed(s) % 2**32) for s in seed])
    seed = check_seed(seed)
    if seed is None:
        seed = int(rng.integers(0, 2**32))
    return jax.random.split(jax.random.PRNGKey(seed % 2**32), num_envs)


class FunctionalVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of ``cagefree.functional.make(env_id, config)`` (see the module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": [], "jax": True}

    def __init__(self, env_id: str, num_envs: int = 1, config: Mapping[str, Any] | None = None,
                 render_mode: str | None = None, max_episode_steps: int | None = None,
                 max_resets: int | None | str = "auto"):
        from cagefree.functional import make

        if render_mode is not None:
            raise ValueError(f"the functional vector env does not render (render_mode={render_mode!r}); use "
                             "vectorization_mode='sync' for rendered episodes")
        if max_episode_steps is not None:
            raise ValueError("set the episode length with config={'max_steps': ...}, not max_episode_steps")
        self.num_envs = check_num_envs(num_envs)
        self.env, self.params = make(env_id, config)
        self.env_id = env_id
        self.render_mode = None
        self.single_action_space = gymnasium_space(self.env.action_space(self.params))
        self.single_observation_space = gymnasium_space(self.env.observation_space(self.params))
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.max_resets = default_max_resets(self.env, self.params, self.num_envs) if max_resets == "auto" \
            else check_max_resets(max_resets)
        self._reset_fn = jax.jit(jax.vmap(self.env.reset, (0, None)))
        self._step_fn = jax.jit(self._step_all)
        self._state = None
        self._key = None
        self._seed_rng = np.random.default_rng()

    def _step_all(self, key, state, action):
        """One compiled step of all envs: (key', obs, state, reward, terminated, truncated, info)."""
        key, sub = jax.random.split(key)
        keys = jax.random.split(sub, self.num_envs)
        out = step_batch(self.env, keys, state, action, self.params, self.max_resets)
        return (key, *out)

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        """Reset every env. ``seed``: one int (per-env keys split from it), a list of one int per env, or None
        (fresh entropy on the first reset)."""
        if options:
            raise ValueError(f"the functional envs accept no reset options, got {options!r}")
        if seed is not None:
            self._seed_rng = np.random.default_rng(check_seed(seed) if isinstance(seed, int) else None)
        keys = env_keys(seed, self.num_envs, self._seed_rng)
        self._key = jax.random.fold_in(keys[0], 1)  # the step stream, apart from the reset keys
        obs, self._state = self._reset_fn(keys, self.params)
        return np.array(obs, np.float32), {}

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = check_batch_action(actions, self.single_action_space, self.num_envs)
        self._key, obs, self._state, reward, terminated, truncated, info = self._step_fn(
            self._key, self._state, action)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        done = terminated | truncated
        ones = np.ones(self.num_envs, bool)
        metrics = {k: jax.tree.map(np.asarray, v) for k, v in info.items() if k not in GYMNAX_KEYS}
        out: dict[str, Any] = {}
        for name, value in metrics.items():
            out[name], out[f"_{name}"] = value, ones
        if done.any():
            out["final_obs"], out["_final_obs"] = np.asarray(info["final_observation"], np.float32), done
            out["final_info"] = {**{k: v for k, v in out.items() if not k.startswith("final")}}
            out["_final_info"] = done
        return (np.array(obs, np.float32), np.asarray(reward, np.float64), terminated, truncated, out)

    def close_extras(self, **kwargs):
        self._state = None

    def __repr__(self) -> str:
        return f"FunctionalVectorEnv({self.env_id!r}, num_envs={self.num_envs})"
