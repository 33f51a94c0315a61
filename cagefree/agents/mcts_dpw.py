"""MCTS with double progressive widening (Couëtoux et al. 2011), following MCTS.jl's ``DPWSolver``.

``dpw_search(mdp, state, settings, rng, rollout_policy)`` works on any generative model: ``mdp.actions`` (a
finite list, see ``action_set``) and ``mdp.step(state, action, rng) -> (next_state, reward)``. Parameter
names are MCTS.jl's: ``depth``, ``n_iterations``, ``exploration_constant``, ``k_action``, ``alpha_action``,
``k_state``, ``alpha_state``, ``discount``. New state nodes are valued by a rollout of ``rollout_policy``
(default: uniformly random actions, MCTS.jl's default estimator). The chosen action maximises the root's Q.

``MCTSDPW`` plans on a ``cagefree.protocols.BeliefModel`` through ``BeliefMDP``: the scenario's own
``belief_transition`` with observation noise drawn from the agent's seeded generator.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BeliefAgent
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit


@dataclass(frozen=True)
class DPWSettings(Validated):
    depth: int = param(10, ge=1)
    n_iterations: int = param(25, ge=1)
    exploration_constant: float = param(10.0, ge=0)
    k_action: float = param(10.0, gt=0)
    alpha_action: float = param(0.3, ge=0, le=1)
    k_state: float = param(3.0, gt=0)
    alpha_state: float = param(0.1, ge=0, le=1)
    discount: float = param(1.0, gt=0, le=1)
    grid_points: int = param(5, ge=2)       # actions per axis when the action space is a continuous box
    rollout: str = param("random", choices=("random", "model"))  # "model": the model's nominal_policy


class GenerativeModel(Protocol):
    actions: Sequence[Any]

    def step(self, state: Any, action: Any, rng: np.random.Generator) -> tuple[Any, float]: ...


RolloutPolicy = Callable[[Any, np.random.Generator], Any]  # (state, rng) -> action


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


def _rollout(mdp: GenerativeModel, policy: RolloutPolicy, state, depth: int, discount: float, rng) -> float:
    total, scale = 0.0, 1.0
    for _ in range(depth):
        state, r = mdp.step(state, policy(state, rng), rng)
        total += scale * r
        scale *= discount
    return total


def _simulate(mdp, policy, node: _StateNode, depth: int, s: DPWSettings, rng) -> float:
    if depth == 0:
        return 0.0
    if node.untried and len(node.children) <= s.k_action * node.n ** s.alpha_action:  # action widening
        node.children.append(_ActionNode(node.untried.pop(rng.integers(len(node.untried)))))
    log_n = math.log(node.n) if node.n > 0 else 0.0
    ucb = [math.inf if a.n == 0 else a.q + s.exploration_constant * math.sqrt(log_n / a.n) for a in node.children]
    child = node.children[int(np.argmax(ucb))]
    if len(child.transitions) <= s.k_state * child.n ** s.alpha_state:  # state widening
        next_state, r = mdp.step(node.state, mdp.actions[child.action_index], rng)
        nxt = _StateNode(next_state, untried=list(range(len(mdp.actions))))
        child.transitions.append((nxt, r))
        q = r + s.discount * _rollout(mdp, policy, next_state, depth - 1, s.discount, rng)
    else:
        nxt, r = child.transitions[rng.integers(len(child.transitions))]
        q = r + s.discount * _simulate(mdp, policy, nxt, depth - 1, s, rng)
    node.n += 1
    child.n += 1
    child.q += (q - child.q) / child.n
    return q


def dpw_search(mdp: GenerativeModel, state, settings: DPWSettings, rng: np.random.Generator,
               rollout_policy: RolloutPolicy | None = None):
    """Run ``n_iterations`` simulations from ``state``; returns (best action index, root statistics)."""
    policy = rollout_policy or random_rollout_policy(mdp)
    root = _StateNode(state, untried=list(range(len(mdp.actions))))
    for _ in range(settings.n_iterations):
        _simulate(mdp, policy, root, settings.depth, settings, rng)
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


class BeliefMDP:
    """The generative belief MDP of a ``BeliefModel``; states are (robot, belief) pairs."""

    def __init__(self, model, actions: Sequence[Any]):
        self.model = model
        self.actions = list(actions)
        self._step = shared_jit(type(model).belief_transition, model)

    def step(self, state, action, rng):
        robot, belief = state
        z = rng.standard_normal(self.model.observation_noise_shape).astype(np.float32)
        robot, belief, reward = self._step(robot, belief, jnp.asarray(action), z)
        return (robot, belief), float(reward)


class MCTSDPW(BeliefAgent):
    """MCTS-DPW in the belief space of a belief env; Box actions become a ``grid_points``-per-axis grid."""

    Settings = DPWSettings
    _compiled_attributes = ("mdp", "_rollout_policy")

    def __init__(self, model, action_space, observation_space, settings: DPWSettings | None = None):
        self.settings = settings or DPWSettings()
        if self.settings.rollout == "model" and not hasattr(model, "nominal_policy"):
            raise ValueError(f"MCTS-DPW rollout='model' needs a model with nominal_policy(robot, belief) -> "
                             f"action; {type(model).__name__} has none")
        super().__init__(model, action_space, observation_space)

    def _build(self) -> None:
        self.mdp = BeliefMDP(self.model, action_set(self.action_space, self.settings.grid_points))
        self._rollout_policy = None
        if self.settings.rollout == "model":
            policy = shared_jit(type(self.model).nominal_policy, self.model)
            self._rollout_policy = lambda state, rng: np.asarray(policy(*state))

    def decide(self, robot, belief, t) -> tuple[Any, dict[str, Any]]:
        index, stats = dpw_search(self.mdp, (jnp.asarray(robot), belief), self.settings, self._rng,
                                  self._rollout_policy)
        return self.mdp.actions[index], {"tree_size": stats["tree_size"], "best_q": stats["best_q"]}
