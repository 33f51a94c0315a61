"""The Agent protocol and the templates every agent is built on.

``BaseAgent`` owns what every agent repeats: one constructor order ``(model, action_space,
observation_space, settings)``, settings from ``from_env``, the model-protocol check, JAX set-up, the seeded
generator and the one JAX-key recipe (``next_seed`` / ``next_key``), and ``act`` itself: the observation
check, timing (``last_info["compute_time"]``), the non-finite fallback (``failed`` / ``failure``) and the
clip into the action space around a subclass's ``_act``. It also gives SB3's ``predict``, the evaluation
loop's env-compatibility check and pickling (compiled functions are rebuilt by ``_build`` after unpickling).

Templates on top: ``MPCAgent`` (receding-horizon plans over a ``TrajectoryModel``), ``BeliefAgent`` (planners
on a belief env) and ``SampledCostAgent`` (schedules scored on sampled worlds of a ``SampledCostModel``).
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
from cagefree.protocols import (BeliefModel, SampledCostModel, TrajectoryModel, belief_observation_error,
                                check_model)


def steps(seconds: float, dt: float) -> int:
    """Whole cells of ``dt`` in ``seconds`` (rounded: 0.3 s / 0.1 s is 3 cells, not 2)."""
    return int(round(seconds / dt))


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
    """Base class of every agent.

    Subclasses implement ``_act(observation, info) -> (action, diagnostics)`` on a checked observation and may
    override ``reset`` (call ``super().reset(seed)``) and ``fallback_action``. ``act`` times ``_act`` into
    ``last_info["compute_time"]`` (s), reports ``failed`` (and ``failure``, the reason, where ``_act`` put one
    in its diagnostics or the action was non-finite: then ``fallback_action()`` is acted) and returns the action
    as a member of the action space. Planners are built ``(model, action_space, observation_space[,
    settings])``; ``from_env`` builds them from an env and checks its model against ``Model`` (a protocol of
    ``cagefree.protocols``; None for model-free agents). Compiled functions are made in ``_build`` (call it at
    the end of ``__init__``; it is called again after unpickling) and named in ``_compiled_attributes`` so that
    pickling leaves them out.
    """

    Settings: ClassVar[type | None] = None  # a frozen dataclass of the agent's settings, if it has any
    Model: ClassVar[type | None] = None     # the protocol env.unwrapped.model must satisfy
    _compiled_attributes: ClassVar[tuple[str, ...]] = ()

    def __init__(self, model: Any, action_space: gym.Space, observation_space: gym.Space, settings: Any = None):
        if self.Model is not None:
            check_model(model, self.Model, type(self).__name__)
            configure_jax()  # a model-based planner compiles: use the persistent compilation cache
        if settings is not None and self.Settings is None:
            raise ValueError(f"{type(self).__name__} takes no settings, got {settings!r}")
        self.settings = settings if settings is not None or self.Settings is None else self.Settings()
        self.action_space = action_space
        self.observation_space = observation_space
        self.model = model
        self.last_info: dict[str, Any] = {}
        self._rng = np.random.default_rng()  # the agent's own draws; reseeded by reset(seed)

    @classmethod
    def from_env(cls, env: gym.Env, **overrides: Any):
        """Build from ``env.unwrapped.model`` and the env's spaces; ``overrides`` replace ``Settings`` fields
        (unknown keys or bad values raise ValueError, and so does a model that lacks what ``Model`` needs)."""
        model = None if cls.Model is None else getattr(env.unwrapped, "model", None)  # model-free: never read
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
        if self.model is None:  # a model-free agent: nothing else to compare (and no model to build)
            return
        model = getattr(env.unwrapped, "model", None)
        if model != self.model:
            raise ValueError(f"{type(self).__name__} was built on another env config: its model is "
                             f"{self.model!r}, the env's is {model!r}; build the agent from this env")

    def reset(self, seed: int | None = None) -> None:
        self.last_info = {}
        self._rng = np.random.default_rng(seed)

    # -- randomness --------------------------------------------------------------------------------
    def next_seed(self) -> np.uint32:
        """A 32-bit seed from the agent's generator: the one recipe for every JAX draw (pass it into a compiled
        function, which makes ``jax.random.PRNGKey(seed)``, or use ``next_key``)."""
        return np.uint32(self._rng.integers(2**32))

    def next_key(self) -> jax.Array:
        """``jax.random.PRNGKey(next_seed())``."""
        return jax.random.PRNGKey(self.next_seed())

    # -- acting ------------------------------------------------------------------------------------
    def act(self, observation: np.ndarray, info: dict | None = None):
        """The action for one unbatched observation (``info``: the env's last info, for models that read it).

        ValueError on an observation of the wrong shape or with non-finite entries; a non-finite action from
        ``_act`` is never returned (``fallback_action()`` is, with ``last_info["failed"]``)."""
        observation = self.check_observation(observation)
        start = time.perf_counter()
        action, diagnostics = self._act(observation, info)
        failure = diagnostics.pop("failure", None)
        if not np.all(np.isfinite(np.asarray(action, np.float64))):
            fallback = self.fallback_action()
            failure = (f"{failure}; " if failure else "") + \
                f"non-finite action {np.asarray(action).tolist()}: acted {np.asarray(fallback).tolist()}"
            action = fallback
        self.last_info = {**diagnostics, **({"failure": failure} if failure else {}), "failed": failure is not None,
                          "compute_time": time.perf_counter() - start}
        return clip_action(action, self.action_space)

    def _act(self, observation: np.ndarray, info: dict | None) -> tuple[Any, dict[str, Any]]:
        """The action for a checked observation and diagnostics for ``last_info`` (with ``failure``, a reason,
        where the agent fell back to a safe action itself)."""
        raise NotImplementedError

    def fallback_action(self):
        """What is acted instead of a non-finite action: zero in the box (clipped), the first Discrete action."""
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            return np.int64(space.start)
        return np.clip(np.zeros(space.shape), space.low, space.high)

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

    Keeps the plan ``U`` (horizon, m) between calls, shifted by one step as the next warm start, and acts its
    first control. A non-finite plan, or a ``failure`` reason in ``plan``'s diagnostics (e.g. a non-finite
    cost-to-go), falls back to the shifted previous plan (``last_info["failed"]``; ``failure`` gives the reason).
    ``horizon_steps``: the plan's length in env steps (the subclass's setting).
    """

    Model = TrajectoryModel

    def __init__(self, model, action_space, observation_space, settings=None):
        super().__init__(model, action_space, observation_space, settings)
        self.horizon = int(self.settings.horizon_steps)
        self._plan = np.zeros((self.horizon, model.action_dim), np.float32)
        self._build()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._plan = np.zeros((self.horizon, self.model.action_dim), np.float32)

    def warm_start(self) -> np.ndarray:
        """The previous plan shifted by one step (last control repeated), (horizon, m)."""
        return np.concatenate([self._plan[1:], self._plan[-1:]], axis=0)

    def _act(self, observation: np.ndarray, info: dict | None) -> tuple[np.ndarray, dict[str, Any]]:
        x, t = self.model.split_observation(observation)
        plan, diagnostics = self.plan(x, t, self.warm_start())
        plan = np.asarray(plan, np.float32)
        failure = diagnostics.pop("failure", None) or (None if np.all(np.isfinite(plan)) else "non-finite plan")
        if failure:  # never execute garbage: fall back to the shifted plan
            diagnostics["failure"] = f"{failure}: kept the shifted previous plan"
            plan = self.warm_start()
        self._plan = plan
        return plan[0], diagnostics

    def plan(self, x: np.ndarray, t: float, warm_start: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Return the new control plan (horizon, m) and diagnostics for ``last_info`` (with ``failure``, a
        reason string, where the plan must not be executed)."""
        raise NotImplementedError


class BeliefAgent(BaseAgent):
    """A planner on a belief env (``BeliefModel``): splits the belief observation for ``decide``. A non-finite
    decision is replaced by the zero action and reported as ``failed`` (``failure`` gives the reason). The
    observation space must be the model's belief observation (ValueError otherwise: e.g. the raw POMDP env
    instead of its belief env)."""

    Model = BeliefModel

    def __init__(self, model, action_space, observation_space, settings=None):
        super().__init__(model, action_space, observation_space, settings)
        error = belief_observation_error(model, observation_space)
        if error:
            raise ValueError(f"{type(self).__name__} plans on a belief env, but {error}")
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

    def _act(self, observation: np.ndarray, info: dict | None) -> tuple[Any, dict[str, Any]]:
        return self.decide(*self.model.split_belief_observation(observation))

    def decide(self, robot, belief, t: float) -> tuple[np.ndarray, dict[str, Any]]:
        """The action for this belief and diagnostics for ``last_info``."""
        raise NotImplementedError


class SampledCostAgent(BaseAgent):
    """A planner on a ``SampledCostModel``: every replan draws ``settings.num_samples`` worlds
    (``model.sample_world``, keyed by ``next_key``) and makes a control schedule on the model's control grid
    (cells of ``model.dtc`` s); between replans the schedule is executed, one env step of cells at a time,
    averaged and projected onto the admissible controls (``model.project_control``). Past the schedule's end
    the control is zero.

    Subclasses give ``replan(x, t, context, samples, warm_start) -> (schedule (cells, m), diagnostics)``
    (``failure`` in the diagnostics, or a non-finite schedule, keeps the previous schedule running: ``failed``),
    ``schedule_cells`` (the warm start's length) and ``replan_cells`` (cells executed between replans). The
    world samples of a replanning act are kept in ``world_samples`` (None after an act that did not replan)
    for an env that asks for them (``protocols.PlannerSampleSink``). Non-finite planner inputs (``plan_inputs``) raise ValueError naming the
    field."""

    Model = SampledCostModel

    def __init__(self, model, action_space, observation_space, settings, schedule_cells: int, replan_cells: int):
        super().__init__(model, action_space, observation_space, settings)
        self._per_step = steps(model.dt, model.dtc)
        self.schedule_cells, self.replan_cells = int(schedule_cells), int(replan_cells)
        if self._per_step < 1 or self.replan_cells < self._per_step or self.replan_cells % self._per_step \
                or self.replan_cells > self.schedule_cells:
            raise ValueError(f"{type(self).__name__} needs dtc ({model.dtc} s) <= the env step ({model.dt} s) and "
                             f"replan_interval a positive multiple of the env step and at most the schedule's "
                             f"{self.schedule_cells * model.dtc:g} s, got {self.replan_cells * model.dtc:g} s")
        self._build()
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._schedule = np.zeros((0, self.model.action_dim), np.float32)
        self._cursor = 0
        self._planned = False
        self.world_samples = None

    def warm_start(self) -> np.ndarray:
        """What is left of the schedule, zero-padded to ``schedule_cells`` cells, (cells, m)."""
        rest = self._schedule[self._cursor:self._cursor + self.schedule_cells]
        return np.concatenate([rest, np.zeros((self.schedule_cells - len(rest), rest.shape[1]), np.float32)])

    def _act(self, observation: np.ndarray, info: dict | None) -> tuple[np.ndarray, dict[str, Any]]:
        name = type(self).__name__
        x, t, context = self.model.plan_inputs(observation, info)
        check_finite_inputs({"x": x, "t": t, "context": context}, f"{name}: plan_inputs ", info)
        replanned = not self._planned or self._cursor >= self.replan_cells
        diagnostics: dict[str, Any] = {}
        self.world_samples = None
        if replanned:
            samples = self.model.sample_world(self.next_key(), context, self.settings.num_samples)
            self.world_samples = samples
            schedule, diagnostics = self.replan(x, t, context, samples, self.warm_start())
            schedule = np.asarray(schedule, np.float32)
            failure = diagnostics.pop("failure", None) or (None if np.all(np.isfinite(schedule))
                                                           else "non-finite schedule")
            if failure:  # keep executing the previous schedule (zero control once it runs out)
                diagnostics["failure"] = f"{failure}: kept the previous schedule"
            else:
                self._schedule, self._cursor = schedule, 0
            self._planned = True
        cells = self._schedule[self._cursor:self._cursor + self._per_step]
        if len(cells) < self._per_step:
            cells = np.zeros((self._per_step, self.model.action_dim), np.float32)
        self._cursor += self._per_step
        return np.asarray(self.model.project_control(cells.mean(axis=0)), np.float32), \
            {**diagnostics, "replanned": replanned}

    def replan(self, x, t, context, samples, warm_start: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """A new schedule (cells, m) from now and diagnostics for ``last_info``."""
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
        super().__init__(None, action_space, observation_space)

    def _act(self, observation, info) -> tuple[Any, dict[str, Any]]:
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            return np.int64(space.start + self._rng.integers(space.n)), {}
        return self._rng.uniform(space.low, space.high).astype(space.dtype), {}

