"""``BeliefWrapper``: turns a POMDP env into the belief MDP its filter defines.

The observation becomes the filter's flattened belief, the reward the scenario's belief-space reward, and
``info`` gains ``belief`` (the structured belief pytree, NumPy leaves) plus the filter's per-step metrics (for
example an entropy). A filter needs the action, so this is a ``gym.Wrapper``, not an
``ObservationWrapper``. The filter is any ``cagefree.protocols.BeliefFilter``.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import jax
import numpy as np
from gymnasium import spaces

from cagefree.actions import check_action
from cagefree.config import load_entry_point
from cagefree.jax_setup import ensure_jax_usable
from cagefree.protocols import BeliefFilter, missing_members


def load_filter(spec: Any, env: gym.Env) -> BeliefFilter:
    """A filter object, or one built from ``env.unwrapped.model`` by a factory: a callable or an entry point
    string ``"module:function"`` (what the ``…Belief-v0`` registrations name, so the spec stays picklable)."""
    if isinstance(spec, str):
        spec = load_entry_point(spec, "filter")
    if isinstance(spec, Callable) and missing_members(spec, BeliefFilter):
        spec = spec(env.unwrapped.model)
    missing = missing_members(spec, BeliefFilter)
    if missing:
        raise ValueError(f"{type(spec).__name__} is not a BeliefFilter (cagefree.protocols): it lacks {missing}")
    return spec


class BeliefWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``filter``: a ``BeliefFilter``, a factory ``factory(model) -> BeliefFilter`` or its entry point string;
    None takes the env's ``filter_factory`` (what its ``…Belief-v0`` registration names too)."""

    def __init__(self, env: gym.Env, filter: Any = None):
        gym.utils.RecordConstructorArgs.__init__(self, filter=filter)
        gym.Wrapper.__init__(self, env)
        if filter is None:
            filter = getattr(env.unwrapped, "filter_factory", None)
            if filter is None:
                raise ValueError(f"{type(env.unwrapped).__name__} declares no filter_factory; pass filter=")
        self.filter = load_filter(filter, env)
        self.observation_space = spaces.Box(self.filter.observation_low, self.filter.observation_high,
                                            dtype=np.float32)
        self.belief = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        ensure_jax_usable("BeliefWrapper")  # raise here, not in __init__: vector envs report errors in reset
        self.belief = None  # a reset that raises leaves the wrapper needing a reset
        obs, info = self.env.reset(seed=seed, options=options)
        belief, belief_obs, metrics = self.filter.initial(obs)
        self.belief = belief
        return belief_obs, self._info(info, metrics)

    def step(self, action):
        if self.belief is None:
            raise RuntimeError("call reset() before step()")
        u = check_action(action, self.action_space)  # the env clips the same way
        obs, _, terminated, truncated, info = self.env.step(u)
        belief, self.belief = self.belief, None  # a filter step that raises leaves belief and env out of step
        self.belief, belief_obs, reward, metrics = self.filter.step(belief, u, obs)
        return belief_obs, float(reward), terminated, truncated, self._info(info, metrics)

    def _info(self, info: dict, metrics: dict) -> dict:
        """The env's info plus the filter's metrics, its optional ``evaluate(belief, info)`` (estimation
        errors against the true state, for evaluation only) and the belief with NumPy leaves."""
        evaluate = getattr(self.filter, "evaluate", None)
        errors = evaluate(self.belief, info) if evaluate is not None else {}
        return {**info, **metrics, **errors, "belief": _numpy(self.belief)}

    def render(self):
        """The env's frame with the current belief drawn over it (``env.unwrapped.render_belief``)."""
        draw = getattr(self.env.unwrapped, "render_belief", None)
        return draw(self.belief) if draw is not None and self.belief is not None else self.env.render()


def make_belief_env(pomdp_id: str, filter: Any, **kwargs) -> BeliefWrapper:
    """What a ``…Belief-v0`` id builds: ``BeliefWrapper(gym.make(pomdp_id, **kwargs).unwrapped, filter)``
    (``kwargs``: the POMDP env's ``config`` and ``render_mode``)."""
    return BeliefWrapper(gym.make(pomdp_id, **kwargs).unwrapped, filter)


def _numpy(belief):
    """The belief pytree with NumPy leaves (what ``info`` carries)."""
    return jax.tree_util.tree_map(np.asarray, belief)

