"""The Agent protocol and the plumbing the planners share.

``BaseAgent``: settings from ``from_env``, the model-protocol check, observation checks, SB3's ``predict``,
the env-compatibility check of the evaluation loop and pickling (compiled functions are rebuilt by
``_build`` after unpickling). ``MPCAgent``: receding-horizon trajectory planners. ``BeliefAgent``: planners on
a belief env (splitting the belief observation, timing, seeding, clipping).
"""
from __future__ import annotations

import time
from typing import Any, ClassVar, Protocol, runtime_checkable

import gymnasium as gym
import jax
import numpy as np

from cagefree.actions import clip_action
from cagefree.config import merge_config
from cagefree.jax_setup import configure_jax
from cagefree.protocols import BeliefModel, TrajectoryModel, belief_observation_error, check_model


@runtime_checkable
class Agent(Protocol):
    """What the evaluation loop needs: ``reset``, ``act`` and diagnostics in ``last_info``."""

    last_info: dict[str, Any]

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray: ...


def check_trained_spaces(agent: Any, env: gym.Env) -> None:
    """ValueError unless the env's spaces have a trained policy's space types and shapes (bounds may differ: a
    shorter episode changes the time bound of an observation, not what a trained policy reads)."""
    for what, mine, theirs in (("action", agent.action_space, env.action_space),
                               ("observation", agent.observation_space, env.observation_space)):
        if type(mine) is not type(theirs) or mine.shape != theirs.shape \
                or getattr(mine, "n", None) != getattr(theirs, "n", None):
            raise ValueError(f"{type(agent).__name__} was trained with {what} space {mine}; this env has {theirs}")


class BaseAgent:
    """Base class: SB3-style ``predict`` on top of ``act`` so ``evaluate_policy`` scores any agent, and a
    generator ``_rng`` for the agent's own draws, reseeded by ``reset(seed)``.

    Subclasses implement ``act`` (one unbatched observation) and may override ``reset``. Planners take
    ``(model, action_space, observation_space[, settings])``; ``from_env`` builds them from an env and checks
    its model against ``Model`` (a protocol of ``cagefree.protocols``; None for model-free agents).
    Compiled functions are made in ``_build`` (called by ``__init__`` and after unpickling) and named in
    ``_compiled_attributes`` so that pickling leaves them out.
    """

    Settings: ClassVar[type | None] = None  # a frozen dataclass of the planner's settings, if it has any
    Model: ClassVar[type | None] = None     # the protocol env.unwrapped.model must satisfy
    _compiled_attributes: ClassVar[tuple[str, ...]] = ()

    def __init__(self, action_space: gym.Space, observation_space: gym.Space, model: Any = None):
        if self.Model is not None:
            check_model(model, self.Model, type(self).__name__)
        self.action_space = action_space
        self.observation_space = observation_space
        self.model = model
        self.last_info: dict[str, Any] = {}
        self._rng = np.random.default_rng()  # the agent's own draws; reseeded by reset(seed)

    @classmethod
    def from_env(cls, env: gym.Env, **overrides: Any):
        """Build from ``env.unwrapped.model`` and the env's spaces; ``overrides`` replace ``Settings`` fields
        (unknown keys or bad values raise ValueError, and so does a model that lacks what ``Model`` needs)."""
        model = getattr(env.unwrapped, "model", None)
        if cls.Model is not None:
            check_model(model, cls.Model, cls.__name__)
        args = (model, env.action_space, env.observation_space)
        if cls.Settings is None:
            if overrides:
                raise ValueError(f"{cls.__name__} takes no settings, got {sorted(overrides)}")
            return cls(*args)
        return cls(*args, merge_config(cls.Settings(), overrides, what=f"{cls.__name__} setting"))

    # -- compiled state and pickling ---------------------------------------------------------------
    def _build(self) -> None:
        """Make the compiled functions (jitted closures cannot be pickled)."""

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in self._compiled_attributes}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._build()

    # -- checks ------------------------------------------------------------------------------------
    def check_observation(self, observation) -> np.ndarray:
        """The observation as float32 of the agent's observation space; ValueError on a wrong shape or
        non-finite entries (a planner never turns NaN into an action)."""
        obs = np.asarray(observation, dtype=np.float32)
        if obs.shape != self.observation_space.shape:
            raise ValueError(f"observation must have shape {self.observation_space.shape}, got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"observation must be finite, got {obs.tolist()}")
        return obs

    def check_compatible(self, env: gym.Env) -> None:
        """Raise ValueError if the agent was built for another env (other spaces or model parameters)."""
        if env.action_space != self.action_space or env.observation_space != self.observation_space:
            raise ValueError(f"{type(self).__name__} was built for action space {self.action_space} and "
                             f"observation space {self.observation_space}; this env has {env.action_space} "
                             f"and {env.observation_space}")
        model = getattr(env.unwrapped, "model", None)
        if self.model is not None and model != self.model:
            raise ValueError(f"{type(self).__name__} was built on another env config: its model is "
                             f"{self.model!r}, the env's is {model!r}; build the agent from this env")

    def reset(self, seed: int | None = None) -> None:
        self.last_info = {}
        self._rng = np.random.default_rng(seed)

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


def check_finite_inputs(tree: Any, what: str, info: Any = None) -> None:
    """Raise ValueError naming the first float leaf of ``tree`` (a pytree, e.g. a planner's context) with a
    non-finite entry, and the float fields of ``info`` (the env's info it was read from) that have one."""
    bad = _nonfinite_fields(tree)
    if bad:
        found = _nonfinite_fields(info) if info is not None else []
        source = f"; non-finite fields of info: {', '.join('info' + f for f in found)}" if found else ""
        raise ValueError(f"{what}{bad[0]} must be finite{source}")


def _nonfinite_fields(tree: Any) -> list[str]:
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [jax.tree_util.keystr(path) for path, leaf in leaves
            if isinstance(leaf, float | np.ndarray | np.generic | jax.Array)
            and np.asarray(leaf).dtype.kind in "fc" and not np.all(np.isfinite(leaf))]


class MPCAgent(BaseAgent):
    """Receding-horizon planner over a ``TrajectoryModel``.

    Keeps the plan ``U`` (horizon, m) between calls, shifted by one step as the next warm start, times
    each call into ``last_info["compute_time"]`` and clips the first control into the action box. A
    non-finite plan, or a ``failure`` reason in ``plan``'s diagnostics (e.g. a non-finite cost-to-go), falls
    back to the shifted previous plan; ``last_info["failed"]`` says so and ``failure`` gives the reason.
    """

    Model = TrajectoryModel

    def __init__(self, model, action_space, observation_space, horizon: int):
        super().__init__(action_space, observation_space, model)
        configure_jax()
        self.horizon = int(horizon)
        self._plan = np.zeros((self.horizon, model.action_dim), np.float32)
        self._build()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._plan = np.zeros((self.horizon, self.model.action_dim), np.float32)

    def warm_start(self) -> np.ndarray:
        """The previous plan shifted by one step (last control repeated), (horizon, m)."""
        return np.concatenate([self._plan[1:], self._plan[-1:]], axis=0)

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray:
        x, t = self.model.split_observation(self.check_observation(observation))
        start = time.perf_counter()
        plan, diagnostics = self.plan(x, t, self.warm_start())
        plan = np.asarray(plan, np.float32)
        failure = diagnostics.pop("failure", None) or (None if np.all(np.isfinite(plan)) else "non-finite plan")
        if failure:  # never execute garbage: fall back to the shifted plan
            diagnostics["failure"] = f"{failure}: kept the shifted previous plan"
            plan = self.warm_start()
        self._plan = plan
        self.last_info = {"compute_time": time.perf_counter() - start, **diagnostics, "failed": bool(failure)}
        return clip_action(plan[0], self.action_space)

    def plan(self, x: np.ndarray, t: float, warm_start: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Return the new control plan (horizon, m) and diagnostics for ``last_info`` (with ``failure``, a
        reason string, where the plan must not be executed)."""
        raise NotImplementedError


class BeliefAgent(BaseAgent):
    """A planner on a belief env (``BeliefModel``): checks and splits the belief observation, times ``decide`` into ``last_info["compute_time"]`` and clips its action.
    A non-finite decision is replaced by the zero action and reported as ``failed`` (with ``failure``, the
    reason). The observation space must be the model's belief observation (ValueError otherwise: e.g. the raw
    POMDP env instead of its belief env)."""

    Model = BeliefModel

    def __init__(self, model, action_space, observation_space):
        super().__init__(action_space, observation_space, model)
        error = belief_observation_error(model, observation_space)
        if error:
            raise ValueError(f"{type(self).__name__} plans on a belief env, but {error}")
        configure_jax()
        self._build()

    @classmethod
    def from_env(cls, env: gym.Env, **overrides: Any):
        """``BaseAgent.from_env``, first checking that ``env`` is a belief env (its observation the belief
        ``env.unwrapped.model`` splits); the ValueError names the belief env id to use where one is registered."""
        model = getattr(env.unwrapped, "model", None)
        if cls.Model is not None:
            check_model(model, cls.Model, cls.__name__)
        error = belief_observation_error(model, env.observation_space)
        if error:
            raise ValueError(f"{cls.__name__} plans on a belief env, but {error}; {_belief_env_hint(env)}")
        return super().from_env(env, **overrides)

    def act(self, observation, info=None) -> np.ndarray:
        robot, belief, t = self.model.split_belief_observation(self.check_observation(observation))
        start = time.perf_counter()
        action, diagnostics = self.decide(robot, belief, t)
        action = np.asarray(action, np.float64)
        failed = not np.all(np.isfinite(action))
        if failed:
            diagnostics = {**diagnostics, "failure": f"non-finite action {action.tolist()}: acted 0"}
            action = np.zeros(self.action_space.shape)
        self.last_info = {"compute_time": time.perf_counter() - start, **diagnostics, "failed": failed}
        return clip_action(action, self.action_space)

    def decide(self, robot, belief, t: float) -> tuple[np.ndarray, dict[str, Any]]:
        """The action for this belief and diagnostics for ``last_info``."""
        raise NotImplementedError


def _belief_env_hint(env: gym.Env) -> str:
    """What to build instead of ``env``: the registered belief id of its POMDP id (``cagefree.BELIEF_IDS``),
    else the wrapper."""
    from cagefree import BELIEF_IDS

    env_id = env.spec.id if env.spec is not None else None
    ids = [belief_id for belief_id, (raw_id, _) in BELIEF_IDS.items() if raw_id == env_id]
    if ids:
        return f"use gym.make({ids[0]!r}), the belief env of {env_id}"
    return "wrap the env in cagefree.wrappers.belief.BeliefWrapper with its filter"


class RandomAgent(BaseAgent):
    """Uniform random actions from a seeded generator (a reference, not a planner)."""

    def __init__(self, model, action_space, observation_space):
        super().__init__(action_space, observation_space)

    def act(self, observation, info=None) -> np.ndarray:
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            return np.int64(space.start + self._rng.integers(space.n))
        return self._rng.uniform(space.low, space.high).astype(space.dtype)
