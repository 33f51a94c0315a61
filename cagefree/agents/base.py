"""The Agent protocol and the model-predictive-control plumbing shared by the planners."""
from __future__ import annotations

import time
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from cagefree.config import merge_config
from cagefree.jax_setup import configure_jax


@runtime_checkable
class Agent(Protocol):
    """What the evaluation loop needs: ``reset``, ``act`` and diagnostics in ``last_info``."""

    last_info: dict[str, Any]

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray: ...


class BaseAgent:
    """Base class: SB3-style ``predict`` on top of ``act`` so ``evaluate_policy`` scores any agent.

    Subclasses implement ``act`` (one unbatched observation) and may override ``reset``. Planners take
    ``(model, action_space, observation_space[, settings])``; ``from_env`` builds them from an env.
    """

    Settings: type | None = None  # a frozen dataclass of the planner's settings, if it has any

    def __init__(self, action_space: gym.spaces.Box, observation_space: gym.spaces.Space):
        self.action_space = action_space
        self.observation_space = observation_space
        self.last_info: dict[str, Any] = {}

    @classmethod
    def from_env(cls, env: gym.Env, **overrides: Any):
        """Build from ``env.unwrapped.model`` and the env's spaces; ``overrides`` replace ``Settings`` fields
        (unknown keys raise ValueError)."""
        args = (env.unwrapped.model, env.action_space, env.observation_space)
        if cls.Settings is None:
            if overrides:
                raise ValueError(f"{cls.__name__} takes no settings, got {sorted(overrides)}")
            return cls(*args)
        return cls(*args, merge_config(cls.Settings(), overrides, what=f"{cls.__name__} setting"))

    def reset(self, seed: int | None = None) -> None:
        self.last_info = {}

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray:
        raise NotImplementedError

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3's signature: a batch of observations (n_envs, ...) or one -> (actions, state).

        An ``episode_start`` flag resets the agent's warm start (single-env batches only: one agent
        holds one plan).
        """
        obs = np.asarray(observation)
        batched = obs.shape != self.observation_space.shape
        if not batched:
            return self.act(obs), state
        if episode_start is not None and obs.shape[0] == 1 and bool(np.asarray(episode_start).reshape(-1)[0]):
            self.reset()
        return np.stack([self.act(o) for o in obs]), state


class MPCAgent(BaseAgent):
    """Receding-horizon planner over a ``model`` (see ``PedestrianCrossingModel``).

    Keeps the plan ``U`` (horizon, m) between calls, shifted by one step as the next warm start, times
    each call into ``last_info["compute_time"]`` and clips the first control into the action box.
    """

    def __init__(self, model, action_space, observation_space, horizon: int):
        super().__init__(action_space, observation_space)
        configure_jax()
        self.model = model
        self.horizon = int(horizon)
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self._plan = np.zeros((self.horizon, model.action_dim), np.float32)
        self._rng = np.random.default_rng()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._plan = np.zeros((self.horizon, self.model.action_dim), np.float32)
        self._rng = np.random.default_rng(seed)

    def warm_start(self) -> np.ndarray:
        """The previous plan shifted by one step (last control repeated), (horizon, m)."""
        return np.concatenate([self._plan[1:], self._plan[-1:]], axis=0)

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        if obs.shape != self.observation_space.shape:
            raise ValueError(f"observation must have shape {self.observation_space.shape}, got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation must be finite")
        x, t = self.model.split_observation(obs)
        start = time.perf_counter()
        plan, diagnostics = self.plan(x, t, self.warm_start())
        plan = np.asarray(plan, np.float32)
        if not np.all(np.isfinite(plan)):  # never execute garbage: fall back to the shifted plan
            diagnostics["failed"] = True
            plan = self.warm_start()
        self._plan = plan
        self.last_info = {"compute_time": time.perf_counter() - start, **diagnostics}
        return np.clip(plan[0], self.action_space.low, self.action_space.high).astype(self.action_space.dtype)

    def plan(self, x: np.ndarray, t: float, warm_start: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Return the new control plan (horizon, m) and diagnostics for ``last_info``."""
        raise NotImplementedError


class RandomAgent(BaseAgent):
    """Uniform random actions from a seeded generator (a reference, not a planner)."""

    def __init__(self, action_space, observation_space):
        super().__init__(action_space, observation_space)
        self._rng = np.random.default_rng()

    @classmethod
    def from_env(cls, env: gym.Env, **overrides: Any) -> RandomAgent:
        if overrides:
            raise ValueError(f"RandomAgent takes no settings, got {sorted(overrides)}")
        return cls(env.action_space, env.observation_space)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._rng = np.random.default_rng(seed)

    def act(self, observation, info=None) -> np.ndarray:
        low, high = self.action_space.low, self.action_space.high
        return self._rng.uniform(low, high).astype(self.action_space.dtype)
