"""A batch of functional envs stepped with resets computed only for the envs whose episode ended.

gymnax's ``Environment.step`` evaluates a reset on every step and selects it where the episode ended; under
``vmap`` every env pays a reset every step. That is free where a reset is cheap and dominates where it is not
(the motion-communication belief's first-lap fit: ~10 × a step). ``step_batch`` steps all N envs, then resets
only the ended ones, ``max_resets`` at a time (a bounded ``while_loop``: at most ⌈N / max_resets⌉ rounds),
with the per-env reset keys gymnax would use, so its result equals ``vmap(env.step)`` exactly::

    obs, state, reward, terminated, truncated, info = step_batch(env, keys, state, action, params, max_resets=64)
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["check_max_resets", "default_max_resets", "step_batch"]

SPARSE_RESET_SHARE = 16
"""``default_max_resets`` for an env with a costly reset: one reset per this many envs per round (episodes of
the costly envs last ≥ 30 steps, so one round covers the ended envs of a typical step)."""


def default_max_resets(env: Any, params: Any, num_envs: int) -> int | None:
    """``None`` (reset every env, gymnax's way) unless ``env.costly_reset(params)``, then ⌈N / 16⌉."""
    costly = getattr(env, "costly_reset", None)
    if costly is None or not costly(params):
        return None
    return max(1, -(-num_envs // SPARSE_RESET_SHARE))


def check_max_resets(max_resets: Any) -> int | None:
    """``max_resets`` if None or an int >= 1, else a ValueError naming it."""
    if max_resets is not None and (isinstance(max_resets, bool) or not isinstance(max_resets, int)
                                   or max_resets < 1):
        raise ValueError(f"max_resets must be None or an int >= 1, got {max_resets!r}")
    return max_resets


def step_batch(env: Any, keys: jax.Array, state: Any, action: jax.Array, params: Any,
               max_resets: int | None = None) -> tuple[Any, Any, jax.Array, jax.Array, jax.Array, dict]:
    """``jax.vmap(env.step, (0, 0, 0, None))(keys, state, action, params)`` with the resets of only the ended
    envs, ``max_resets`` per round (``None``: that vmap itself). keys (N,) PRNG keys, state / action batched
    over N. Returns gymnax's ``(obs, state, reward, terminated, truncated, info)``, each batched over N, with
    ``info["terminated"]``, ``info["truncated"]`` and ``info["final_observation"]``."""
    if check_max_resets(max_resets) is None:
        return jax.vmap(env.step, (0, 0, 0, None))(keys, state, action, params)
    n = keys.shape[0]
    chunk = min(max_resets, n)
    pair = jax.vmap(jax.random.split)(keys)           # gymnax: key_step, key_reset = split(key)
    key_step, key_reset = pair[:, 0], pair[:, 1]
    obs_st, state_st, reward, terminated, info = jax.vmap(env.step_env, (0, 0, 0, None))(
        key_step, state, action, params)
    truncated = jax.vmap(env.is_truncated, (0, None))(state_st, params)
    done = jnp.logical_or(terminated, truncated)
    ended = jnp.concatenate([jnp.nonzero(done, size=n, fill_value=n)[0], jnp.full(chunk, n)])  # padded by n
    count = jnp.sum(done)

    def reset_round(carry):
        r, obs, st = carry
        rows = jax.lax.dynamic_slice(ended, (r * chunk,), (chunk,))
        obs_re, st_re = jax.vmap(env.reset_env, (0, None))(key_reset[jnp.minimum(rows, n - 1)], params)
        put = lambda batch, fresh: batch.at[rows].set(fresh, mode="drop")   # row n (padding) is dropped
        return r + 1, jax.tree.map(put, obs, obs_re), jax.tree.map(put, st, st_re)

    _, obs, state = jax.lax.while_loop(lambda c: c[0] * chunk < count, reset_round,
                                       (jnp.asarray(0, jnp.int32), obs_st, state_st))
    info = {**info, "terminated": terminated, "truncated": truncated, "final_observation": obs_st}
    return obs, state, reward, terminated, truncated, info
