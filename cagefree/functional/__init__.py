"""The thesis scenarios as JAX functional envs (gymnax 1.x ``Environment`` subclasses), built from the same
``cagefree.models`` and ``cagefree.filters`` functions as the Gymnasium envs::

    env, params = cagefree.functional.make("cagefree/PedestrianCrossing-v0", config={"kl": 7.78})
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)  # auto-resets

``config`` takes the keys of the Gymnasium env's params dataclass, validated the same way. Observations,
rewards, ``max_steps`` truncation and the ``info`` metrics mean what they mean in the Gymnasium env; ``info``
holds arrays every step (``is_success`` is meaningful on the step an episode ends). Random draws come from JAX
keys, so episodes differ from the class env's for the same integer seed; their distribution does not.

Adapters: ``gym.make_vec(id, num_envs, vectorization_mode="vector_entry_point")`` (``FunctionalVectorEnv``,
one compiled call per step for all envs) and ``sb3_vec_env`` (a Stable-Baselines3 ``VecEnv``).
"""
from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from cagefree import BELIEF_IDS, FUNCTIONAL_IDS
from cagefree.functional._base import (BeliefFunctionalEnv, BeliefState, FunctionalEnv, FunctionalParams,
                                       prepare_action)
from cagefree.functional.batch import step_batch

__all__ = ["FUNCTIONAL_IDS", "BeliefFunctionalEnv", "BeliefState", "FunctionalEnv", "FunctionalParams",
           "FunctionalVectorEnv", "ids", "make", "prepare_action", "sb3_vec_env", "step_batch"]


def ids() -> list[str]:
    """Every id ``make`` accepts: the raw ones and the belief ids over them."""
    return [*FUNCTIONAL_IDS, *(b for b, (raw, _) in BELIEF_IDS.items() if raw in FUNCTIONAL_IDS)]


def _load(entry: str) -> Any:
    module, _, name = entry.partition(":")
    return getattr(importlib.import_module(module), name)


def make(env_id: str, config: Mapping[str, Any] | None = None) -> tuple[FunctionalEnv, FunctionalParams]:
    """The functional env of a cagefree id and its params (``config`` validated into the scenario params).

    Raises:
        ValueError: an id without a functional env (the message lists those with one), or a bad config.
    """
    if not isinstance(env_id, str) or env_id not in ids():
        raise ValueError(f"no functional env for {env_id!r}; available: {ids()}")
    if env_id in BELIEF_IDS:
        pomdp_id, filter_factory = BELIEF_IDS[env_id]
        pomdp, params = make(pomdp_id, config)
        return BeliefFunctionalEnv(pomdp, _load(filter_factory), env_id), params
    env = _load(FUNCTIONAL_IDS[env_id])()
    return env, env.make_params(config)


def __getattr__(name: str):  # the adapters import gymnasium.vector / SB3 only when asked for
    if name == "FunctionalVectorEnv":
        from cagefree.functional.vector import FunctionalVectorEnv

        return FunctionalVectorEnv
    if name == "sb3_vec_env":
        from cagefree.functional.sb3 import sb3_vec_env

        return sb3_vec_env
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
