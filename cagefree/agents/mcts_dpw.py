"""MCTS with double progressive widening (Couëtoux et al. 2011), following MCTS.jl's ``DPWSolver``.

``dpw_search(mdp, state, settings, rng)`` works on any generative model with ``actions`` (a finite list:
a discrete set, or a grid over a continuous box) and ``step(state, action, rng) -> (next_state, reward)``.
Parameter names are MCTS.jl's: ``depth``, ``n_iterations``, ``exploration_constant``, ``k_action``,
``alpha_action``, ``k_state``, ``alpha_state``, ``discount``. New state nodes are valued by a rollout with
uniformly random actions (MCTS.jl's default estimator). The chosen action maximises the root's Q.

``BeliefMDP`` turns a belief-space model (the protocol of ``cagefree.agents.sacbp``) into such a generative
model: hold u for dto, then one UKF update with a sampled observation; reward −(½uᵀCu u·dto + h(b') − h(b)).
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BaseAgent
from cagefree.jax_setup import configure_jax, shared_jit


@dataclass(frozen=True)
class DPWSettings:
    depth: int = 10
    n_iterations: int = 25
    exploration_constant: float = 10.0
    k_action: float = 10.0
    alpha_action: float = 0.3
    k_state: float = 3.0
    alpha_state: float = 0.1
    discount: float = 1.0
    grid_points: int = 5  # actions per axis when the action space is a continuous box


class GenerativeModel(Protocol):
    actions: Sequence[Any]

    def step(self, state: Any, action: Any, rng: np.random.Generator) -> tuple[Any, float]: ...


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


def _rollout(mdp: GenerativeModel, state, depth: int, discount: float, rng) -> float:
    total, scale = 0.0, 1.0
    for _ in range(depth):
        state, r = mdp.step(state, mdp.actions[rng.integers(len(mdp.actions))], rng)
        total += scale * r
        scale *= discount
    return total


def _simulate(mdp, node: _StateNode, depth: int, s: DPWSettings, rng) -> float:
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
        q = r + s.discount * _rollout(mdp, next_state, depth - 1, s.discount, rng)
    else:
        nxt, r = child.transitions[rng.integers(len(child.transitions))]
        q = r + s.discount * _simulate(mdp, nxt, depth - 1, s, rng)
    node.n += 1
    child.n += 1
    child.q += (q - child.q) / child.n
    return q


def dpw_search(mdp: GenerativeModel, state, settings: DPWSettings, rng: np.random.Generator):
    """Run ``n_iterations`` simulations from ``state``; returns (best action index, root statistics)."""
    root = _StateNode(state, untried=list(range(len(mdp.actions))))
    for _ in range(settings.n_iterations):
        _simulate(mdp, root, settings.depth, settings, rng)
    best = max(root.children, key=lambda a: a.q)
    stats = {"tree_size": _count(root), "root_visits": root.n, "best_q": best.q,
             "q": {a.action_index: a.q for a in root.children}, "n": {a.action_index: a.n for a in root.children}}
    return best.action_index, stats


def _count(node: _StateNode) -> int:
    return 1 + sum(_count(t[0]) for a in node.children for t in a.transitions)


class BeliefMDP:
    """Generative belief MDP of a belief-space model; states are (p (2,), belief) pairs."""

    def __init__(self, model, actions: Sequence[np.ndarray]):
        self.model = model
        self.actions = list(actions)
        self._step = shared_jit(belief_step, model)

    def step(self, state, action, rng):
        p, belief = state
        z = rng.standard_normal((self.model.num_targets, 2)).astype(np.float32)
        p_next, b_next, r = self._step(p, belief, action, z)
        return (p_next, b_next), float(r)


def belief_step(model, p, belief, u, z):
    """Generative step of the belief MDP: hold u for dto, one UKF update with the observation sampled from
    z (K, 2) ~ N(0, I); returns (p', b', reward)."""
    dto = model.params.dto
    p_next = p + u * dto
    pred = model.belief_predict(belief)
    b_next = model.belief_update(pred, p_next, model.sample_observation(pred, p_next, z))
    cost = 0.5 * jnp.sum(model.control_cost_diag * u**2) * dto
    return p_next, b_next, -(cost + model.terminal_cost(b_next) - model.terminal_cost(belief))


def grid_actions(low: np.ndarray, high: np.ndarray, points: int) -> list[np.ndarray]:
    axes = [np.linspace(lo, hi, points) for lo, hi in zip(low, high)]
    return [np.array(a, np.float32) for a in np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(low))]


class MCTSDPW(BaseAgent):
    """MCTS-DPW in the Gaussian belief space (tracking: 5×5 action grid over [−2, 2]², depth 10, 25 iterations)."""

    Settings = DPWSettings

    def __init__(self, model, action_space, observation_space, settings: DPWSettings | None = None):
        super().__init__(action_space, observation_space)
        configure_jax()
        self.model = model
        self.settings = settings or DPWSettings()
        self.mdp = BeliefMDP(model, grid_actions(action_space.low, action_space.high, self.settings.grid_points))
        self._rng = np.random.default_rng()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._rng = np.random.default_rng(seed)

    def act(self, observation, info=None) -> np.ndarray:
        p, belief, _ = self.model.split_belief_observation(observation)
        start = time.perf_counter()
        index, stats = dpw_search(self.mdp, (jnp.asarray(p), belief), self.settings, self._rng)
        self.last_info = {"compute_time": time.perf_counter() - start, "tree_size": stats["tree_size"],
                          "best_q": stats["best_q"]}
        return self.mdp.actions[index].copy()
