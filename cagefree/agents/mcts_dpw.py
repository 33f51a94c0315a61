"""MCTS with double progressive widening (Couëtoux et al. 2011), following MCTS.jl's ``DPWSolver``.

``dpw_search(mdp, state, settings, rng, rollout_policy, rollout_value)`` works on any generative model:
``mdp.actions`` (a finite list, see ``action_set``) and ``mdp.step(state, action, rng) -> (next_state,
reward)``. Parameter names are MCTS.jl's: ``depth``, ``n_iterations``, ``exploration_constant``, ``k_action``,
``alpha_action``, ``k_state``, ``alpha_state``, ``discount``. New state nodes are valued by a rollout of
``rollout_policy`` (default: uniformly random actions, MCTS.jl's default estimator), or by
``rollout_value(state, depth, rng)`` where a model computes the same return faster. The chosen action
maximises the root's Q.

``MCTSDPW`` plans on a ``cagefree.protocols.BeliefTransitionModel`` through ``BeliefMDP``: the scenario's own
``belief_transition`` with observation noise drawn from the agent's seeded generator; a new node and its
rollout (uniformly random actions, or with ``rollout="model"`` the model's ``nominal_policy`` clipped to its
``action_low``/``action_high``) are one compiled call.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BeliefAgent
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit
from cagefree.protocols import BeliefTransitionModel


@dataclass(frozen=True)
class DPWSettings(Validated):
    depth: int = param(10, ge=1, le=100)    # the search recurses once per level
    n_iterations: int = param(25, ge=1, le=100_000)
    exploration_constant: float = param(10.0, ge=0, le=1e6)
    k_action: float = param(10.0, gt=0, le=1e4)
    alpha_action: float = param(0.3, ge=0, le=1)
    k_state: float = param(3.0, gt=0, le=1e4)
    alpha_state: float = param(0.1, ge=0, le=1)
    discount: float = param(1.0, gt=0, le=1)
    grid_points: int = param(5, ge=2, le=1000)  # actions per axis when the action space is a continuous box
    rollout: str = param("random", choices=("random", "model"))  # "model": the model's nominal_policy


MAX_ACTIONS = 10_000              # size of the action set (grid_points ** action dims for a Box)
MAX_NODE_ENTRIES = 10**7          # n_iterations · actions: every new state node lists its untried actions


def action_count(space: gym.Space, grid_points: int) -> int:
    """The size of ``action_set(space, grid_points)`` without building it (0 for unsupported spaces)."""
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)
    if isinstance(space, gym.spaces.Box) and space.is_bounded():
        return grid_points ** int(space.low.size)
    return 0


class GenerativeModel(Protocol):
    actions: Sequence[Any]

    def step(self, state: Any, action: Any, rng: np.random.Generator) -> tuple[Any, float]: ...


RolloutPolicy = Callable[[Any, np.random.Generator], Any]  # (state, rng) -> action
RolloutValue = Callable[[Any, int, np.random.Generator], float]  # (state, depth, rng) -> discounted return
Expander = Callable[[Any, Any, int, np.random.Generator], tuple[Any, float, float]]
# (state, action, depth, rng) -> (next state, reward, rollout value of the next state over depth steps)


@dataclass
class _ActionNode:
    action_index: int
    n: int = 0
    q: float = 0.0
    transitions: list = field(default_factory=list)  # [(next state node, reward)]


@dataclass
class _StateNode:
    state: Any
    n: int = 0
    children: list = field(default_factory=list)
    untried: list = field(default_factory=list)


def random_rollout_policy(mdp: GenerativeModel) -> RolloutPolicy:
    return lambda state, rng: mdp.actions[rng.integers(len(mdp.actions))]


def policy_rollout(mdp: GenerativeModel, policy: RolloutPolicy, discount: float) -> RolloutValue:
    """The discounted return of ``depth`` steps of ``policy`` from a state."""

    def value(state, depth: int, rng) -> float:
        total, scale = 0.0, 1.0
        for _ in range(depth):
            state, r = mdp.step(state, policy(state, rng), rng)
            total += scale * r
            scale *= discount
        return total

    return value


def _simulate(mdp, expand: Expander, node: _StateNode, depth: int, s: DPWSettings, rng) -> float:
    if depth == 0:
        return 0.0
    if node.untried and len(node.children) <= s.k_action * node.n ** s.alpha_action:  # action widening
        node.children.append(_ActionNode(node.untried.pop(rng.integers(len(node.untried)))))
    log_n = math.log(node.n) if node.n > 0 else 0.0
    ucb = [math.inf if a.n == 0 else a.q + s.exploration_constant * math.sqrt(log_n / a.n) for a in node.children]
    child = node.children[int(np.argmax(ucb))]
    if len(child.transitions) <= s.k_state * child.n ** s.alpha_state:  # state widening
        next_state, r, value = expand(node.state, mdp.actions[child.action_index], depth - 1, rng)
        nxt = _StateNode(next_state, untried=list(range(len(mdp.actions))))
        child.transitions.append((nxt, r))
        q = r + s.discount * value
    else:
        nxt, r = child.transitions[rng.integers(len(child.transitions))]
        q = r + s.discount * _simulate(mdp, expand, nxt, depth - 1, s, rng)
    node.n += 1
    child.n += 1
    child.q += (q - child.q) / child.n
    return q


def dpw_search(mdp: GenerativeModel, state, settings: DPWSettings, rng: np.random.Generator,
               rollout_policy: RolloutPolicy | None = None, rollout_value: RolloutValue | None = None,
               expand: Expander | None = None):
    """Run ``n_iterations`` simulations from ``state``; returns (best action index, root statistics).
    ``expand`` may replace a new node's ``mdp.step`` plus rollout by one call that does both."""
    rollout = rollout_value or policy_rollout(mdp, rollout_policy or random_rollout_policy(mdp), settings.discount)

    def step_then_rollout(state, action, depth, rng):
        next_state, reward = mdp.step(state, action, rng)
        return next_state, reward, rollout(next_state, depth, rng)

    root = _StateNode(state, untried=list(range(len(mdp.actions))))
    for _ in range(settings.n_iterations):
        _simulate(mdp, expand or step_then_rollout, root, settings.depth, settings, rng)
    best = max(root.children, key=lambda a: a.q)
    stats = {"tree_size": _count(root), "root_visits": root.n, "best_q": best.q,
             "q": {a.action_index: a.q for a in root.children}, "n": {a.action_index: a.n for a in root.children}}
    return best.action_index, stats


def _count(node: _StateNode) -> int:
    return 1 + sum(_count(t[0]) for a in node.children for t in a.transitions)


def action_set(space: gym.Space, grid_points: int) -> list:
    """The finite action set of a space: every action of a ``Discrete``, or a grid of ``grid_points`` per
    axis over a bounded ``Box``."""
    if isinstance(space, gym.spaces.Discrete):
        return [np.int64(space.start + i) for i in range(space.n)]
    if isinstance(space, gym.spaces.Box) and space.is_bounded():
        axes = [np.linspace(lo, hi, grid_points) for lo, hi in zip(space.low.ravel(), space.high.ravel())]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, space.low.size)
        return [a.reshape(space.shape).astype(space.dtype) for a in grid]
    raise ValueError(f"MCTS-DPW needs a Discrete or a bounded Box action space, got {space}")


def rollout_return(model, discount: float, robot, belief, z, depth, actions=None):
    """Discounted return of ``depth`` (<= len(z)) steps in the belief MDP with observation noise z
    (max_depth, ...): the given ``actions`` (max_depth, ...) (a random rollout's draws) or, where None,
    ``model.nominal_policy`` clipped to the model's bounds. A while loop runs exactly ``depth`` steps."""

    def step(k, carry):
        r, b, total, scale = carry
        u = actions[k] if actions is not None else jnp.clip(model.nominal_policy(r, b), model.action_low,
                                                              model.action_high)
        r, b, reward = model.belief_transition(r, b, u, z[k])
        return r, b, total + scale * reward, scale * discount

    init = (robot, belief, jnp.zeros((), jnp.float32), jnp.ones((), jnp.float32))
    return jax.lax.fori_loop(0, depth, step, init)[2]


def step_and_rollout(model, discount: float, robot, belief, u, z, depth, actions=None):
    """``belief_transition`` with z[0], then ``rollout_return`` over ``depth`` steps with z[1:]: (robot',
    belief', reward, rollout value) in one compiled call."""
    robot, belief, reward = model.belief_transition(robot, belief, u, z[0])
    return robot, belief, reward, rollout_return(model, discount, robot, belief, z[1:], depth, actions)


class BeliefMDP:
    """The generative belief MDP of a ``BeliefTransitionModel``; states are (robot, belief) pairs."""

    def __init__(self, model, actions: Sequence[Any], settings: DPWSettings):
        self.model = model
        # JAX's own dtypes (int32/float32 unless x64 is on): an int64 argument costs ~0.25 ms per call to convert
        self._action_array = np.stack([np.asarray(a) for a in actions])
        self._action_array = self._action_array.astype(jax.dtypes.canonicalize_dtype(self._action_array.dtype))
        self.actions = list(self._action_array)
        self.max_depth = settings.depth
        self._step = shared_jit(type(model).belief_transition, model)
        self._expand = shared_jit(step_and_rollout, model, settings.discount)

    def step(self, state, action, rng):
        robot, belief = state
        z = rng.standard_normal(self.model.observation_noise_shape).astype(np.float32)
        robot, belief, reward = self._step(robot, belief, action, z)
        return (robot, belief), float(reward)

    def expand(self, state, action, depth: int, rng, nominal: bool = False):
        """``step``, then the return of ``depth`` steps from the next state, uniformly random actions (or the
        model's nominal policy with ``nominal``), in one compiled call (``expand`` of dpw_search)."""
        z = rng.standard_normal((1 + self.max_depth, *self.model.observation_noise_shape)).astype(np.float32)
        actions = None if nominal else self._action_array[rng.integers(len(self.actions), size=self.max_depth)]
        robot, belief, reward, value = self._expand(*state, action, z, max(depth, 0), actions)
        reward, value = jax.device_get((reward, value))
        return (robot, belief), float(reward), float(value)


class MCTSDPW(BeliefAgent):
    """MCTS-DPW in the belief space of a belief env; Box actions become a ``grid_points``-per-axis grid."""

    Settings = DPWSettings
    Model = BeliefTransitionModel
    _compiled_attributes = ("mdp",)

    def __init__(self, model, action_space, observation_space, settings: DPWSettings | None = None):
        self.settings = settings or DPWSettings()
        if self.settings.rollout == "model" and not hasattr(model, "nominal_policy"):
            raise ValueError(f"MCTS-DPW rollout='model' needs a model with nominal_policy(robot, belief) -> "
                             f"action; {type(model).__name__} has none")
        s, count = self.settings, action_count(action_space, self.settings.grid_points)
        if count > MAX_ACTIONS:
            raise ValueError(f"MCTS-DPW needs at most {MAX_ACTIONS} actions, got {count}"
                             + (f" (grid_points {s.grid_points} ** {action_space.low.size} action dims)"
                                if isinstance(action_space, gym.spaces.Box) else ""))
        if count * s.n_iterations > MAX_NODE_ENTRIES:
            raise ValueError(f"MCTS-DPW needs n_iterations · actions <= {MAX_NODE_ENTRIES:.0e} (each new node lists "
                             f"its untried actions), got {s.n_iterations} · {count}")
        super().__init__(model, action_space, observation_space)

    def _build(self) -> None:
        self.mdp = BeliefMDP(self.model, action_set(self.action_space, self.settings.grid_points), self.settings)

    def decide(self, robot, belief, t) -> tuple[Any, dict[str, Any]]:
        nominal = self.settings.rollout == "model"
        expand = lambda state, action, depth, rng: self.mdp.expand(state, action, depth, rng, nominal)
        index, stats = dpw_search(self.mdp, jax.device_put((robot, belief)), self.settings, self._rng, expand=expand)
        return self.mdp.actions[index], {"tree_size": stats["tree_size"], "best_q": stats["best_q"]}
