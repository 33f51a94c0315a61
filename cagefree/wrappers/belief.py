"""``BeliefWrapper``: turns a POMDP env into the belief MDP its filter defines.

The observation becomes the filter's flattened belief, the reward the scenario's belief-space reward, and
``info`` gains ``belief`` (the structured belief pytree, NumPy leaves) plus the filter's per-step metrics (for example
``worst_entropy``). A filter needs the action, so this is a ``gym.Wrapper``, not an ``ObservationWrapper``.

A filter object provides (see ``cagefree.wrappers.tracking_filter.TrackingFilter``):
``observation_space``, ``initial(observation) -> (belief, belief_observation, metrics)`` and
``step(belief, action, observation) -> (belief, belief_observation, reward, metrics)``, where
``belief_observation`` is the flat float32 vector in ``observation_space``.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import jax
import numpy as np

from cagefree.envs._base import check_action
from cagefree.jax_setup import ensure_jax_usable


class BeliefWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``filter=None`` takes the env's own (``env.unwrapped.make_filter()``)."""

    def __init__(self, env: gym.Env, filter: Any | None = None):
        gym.utils.RecordConstructorArgs.__init__(self, filter=filter)
        gym.Wrapper.__init__(self, env)
        self.filter = filter if filter is not None else env.unwrapped.make_filter()
        self.observation_space = self.filter.observation_space
        self.belief = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        ensure_jax_usable("BeliefWrapper")  # raise here, not in __init__: vector envs report errors in reset
        obs, info = self.env.reset(seed=seed, options=options)
        self.belief, belief_obs, metrics = self.filter.initial(obs)
        self.env.unwrapped.belief = self.belief
        return belief_obs, {**info, **metrics, "belief": _numpy(self.belief)}

    def step(self, action):
        if self.belief is None:
            raise RuntimeError("call reset() before step()")
        u = check_action(action, self.action_space)  # the env clips the same way
        obs, _, terminated, truncated, info = self.env.step(u)
        self.belief, belief_obs, reward, metrics = self.filter.step(self.belief, u, obs)
        self.env.unwrapped.belief = self.belief
        return belief_obs, float(reward), terminated, truncated, {**info, **metrics, "belief": _numpy(self.belief)}


def _numpy(belief):
    """The belief pytree with NumPy leaves (what ``info`` carries)."""
    return jax.tree_util.tree_map(np.asarray, belief)


__all__ = ["BeliefWrapper"]
