"""MCTS with double progressive widening (Couëtoux et al. 2011), following MCTS.jl's ``DPWSolver``.

Two implementations of one algorithm:

``dpw_search(mdp, state, settings, rng, rollout_policy, rollout_value)``, the sequential reference, works on
any Python generative model: ``mdp.actions`` (a finite list, see ``action_set``) and ``mdp.step(state, action,
rng) -> (next_state, reward)``. Parameter names are MCTS.jl's: ``depth``, ``n_iterations``,
``exploration_constant``, ``k_action``, ``alpha_action``, ``k_state``, ``alpha_state``, ``discount``. New state
nodes are valued by a rollout of ``rollout_policy`` (default: uniformly random actions, MCTS.jl's default
estimator), or by ``rollout_value(state, depth, rng)`` where a model computes the same return faster. The
chosen action maximises the root's Q. MCTS.jl's ``check_repeat_action`` holds by construction (new actions are
drawn from a node's untried ones); ``check_repeat_state`` never fires on continuous beliefs, so it is not done.

``compiled_search`` (what ``MCTSDPW`` runs) plans on a ``cagefree.protocols.BeliefTransitionModel``: the
scenario's ``belief_transition`` with observation noise z ~ N(0, I), the whole search one jitted call. Design:
the tree is fixed-size arrays in one ``lax.fori_loop`` over passes (mctx's layout, ``mctx/_src/tree.py``), and
each pass is leaf-parallel: ``batch_size`` (B) selections one after another, each counting its visit along its
path at once (a virtual visit, plus an optional ``virtual_loss``) so the next one sees it, then the B
expansions and their rollouts as one ``vmap`` of ``step_and_rollout``, then the B backups (scatter-adds).
Why both: the arrays remove the per-node host round trip (each expansion was its own compiled call, 100–300 µs
of dispatch and per-op overhead for a belief transition that costs ~25–60 µs of compute inside a loop), and
B > 1 lets the model's work run batched, B-fold fewer sequential model steps for the same budget, where one
transition is still per-op bound (motion communication: 64 µs alone, ~39 µs each ×10, ~25 µs each ×400 in
one vmap, CPU time on this machine). Leaf parallelism alone (host tree, batched model calls) would keep a
host round trip per pass; the arrays alone (B = 1) keep every transition sequential. B = 1 is
``dpw_search``'s algorithm exactly (same widening tests, UCB, tie-breaks and backups; its own random draws),
which ``tests/test_mcts_dpw.py`` checks; B > 1 changes what the later selections of a pass see (the pending
visits, not their returns), not the budget.

Capacities. DPW's state widening makes the node count data-dependent, but each simulation creates at most one
state node (the one it expands, valued by its rollout) and adds at most one action per level, so N =
n_iterations + 1 state nodes and an (N, A) table of action nodes bound any tree; the widening limits ⌊k·n^α⌋
are tabulated in float64 for n = 0..n_iterations so the compiled tests are MCTS.jl's exactly. Budget: one
expansion (1 + the levels left below it belief transitions: the step, then the rollout) per simulation, at
most ``n_iterations`` · ``depth`` transitions per decision, as before; a simulation that runs out of depth
through existing nodes expands nothing (value 0). In a pass, selections follow only transitions whose states
are computed; where an action node has none yet (its first is in flight) the selection widens it instead.

Rollouts: uniformly random actions, or with ``rollout="model"`` the model's ``nominal_policy`` clipped to its
``action_low``/``action_high``, over the levels left below the new node (``rollout_return``), batched with
the expansions. The agent never reads the true state: only (robot, belief) of its belief observation.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BeliefAgent
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit
from cagefree.protocols import BeliefTransitionModel

Array = Any


@dataclass(frozen=True)
class DPWSettings(Validated):
    """MCTS-DPW's settings; names and meanings are MCTS.jl's ``DPWSolver``'s where it has them.

    - ``depth`` (levels, default 10): the search tree's depth; a new state node is valued by a rollout over the
      levels left below it. Thesis: 3 or 10 by scenario (configs/<scenario>.yaml).
    - ``n_iterations`` (simulations per action, default 25): each expands at most one new state node, so a
      decision costs at most ``n_iterations`` · ``depth`` belief transitions. Thesis: 400, 25, 240.
    - ``exploration_constant`` (c, reward units, default 10): UCB1's Q + c·sqrt(log n(s) / n(s, a)).
    - ``k_action``, ``alpha_action`` (default 10, 0.3): a state node visited n times gets a new action (drawn
      uniformly from its untried ones) while its actions number <= k·n^α.
    - ``k_state``, ``alpha_state`` (default 3, 0.1): an action node visited n times gets a new next state (a
      generative call) while its transitions number <= k·n^α; otherwise one of them is followed, uniformly.
    - ``discount`` (γ per step, default 1).
    - ``grid_points`` (per axis, default 5): a bounded Box action space becomes this grid.
    - ``rollout`` (default "random"): the new node's value estimator, uniformly random actions or ("model") the
      model's ``nominal_policy`` clipped to its ``action_low``/``action_high``.
    - ``batch_size`` (B, simulations per pass, default 1): B selections run one after another, each seeing the
      previous ones' visits (virtual loss), then their B expansions and rollouts run as one vmapped call, then
      the B backups. B = 1 is the sequential algorithm; B > 1 trades a little search quality for B-fold fewer
      passes of the model (the budget, ``n_iterations`` simulations, is the same). A batch_size above
      ``n_iterations`` runs as ``n_iterations`` (one pass).
    - ``virtual_loss`` (reward units, default 0): during a pass an in-flight visit counts in n(s, a) (which
      lowers the exploration bonus) with return Q − ``virtual_loss``; irrelevant at B = 1.
    """

    depth: int = param(10, ge=1, le=100,
        doc="search-tree depth; new nodes are valued by a rollout over the levels left",
        unit="levels")
    n_iterations: int = param(25, ge=1, le=100_000,
        doc="simulations per decision (each adds at most one state node)")
    exploration_constant: float = param(10.0, ge=0, le=1e6,
        doc="c of UCB1: Q + c·sqrt(log n(s) / n(s, a))", unit="reward units")
    k_action: float = param(10.0, gt=0, le=1e4,
        doc="action widening: a node visited n times has at most k·n^α actions")
    alpha_action: float = param(0.3, ge=0, le=1,
        doc="α of action widening")
    k_state: float = param(3.0, gt=0, le=1e4,
        doc="state widening: an action node visited n times has at most k·n^α next states")
    alpha_state: float = param(0.1, ge=0, le=1,
        doc="α of state widening")
    discount: float = param(1.0, gt=0, le=1,
        doc="γ per step", thesis="1")
    grid_points: int = param(5, ge=2, le=1000,
        doc="a bounded Box action space becomes this grid per axis",
        unit="per axis")
    rollout: str = param("random", choices=("random", "model"),
        doc="value of a new node: 'random' actions or the model's nominal_policy ('model')")
    batch_size: int = param(1, ge=1, le=10_000,
        doc="simulations per compiled pass (B, virtual visits between them); 1 is the sequential search")
    virtual_loss: float = param(0.0, ge=0, le=1e6,
        doc="return subtracted from an in-flight visit during a pass", unit="reward units")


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


# -- the compiled search: the tree as fixed-size arrays in one jitted lax.while_loop --------------------------

class Tree(NamedTuple):
    """The search tree as fixed-size arrays (mctx's ``Tree`` layout, with DPW's state nodes). N = n_iterations + 1
    state nodes (each simulation creates at most one: the node it expands), A actions; action node (s, a) exists
    once ``order[s, a]`` < A (its insertion rank at s). Counts include the simulations in flight in this pass
    (virtual visits); ``done``/``total`` only the backed-up ones, so Q = total / done."""
    robot: Any            # (N, *r) the known part of each node's state
    belief: Any           # pytree, leading axis N
    ready: Array          # (N,) bool: the node's state is computed (False while its expansion is in flight)
    parent: Array         # (N,) int32 s·A + a of the action node it is a transition of; -1 for the root / unused
    reward: Array         # (N,) float32 reward of that transition
    depth: Array          # (N,) int32 levels left below the node
    visits: Array         # (N,) int32 n(s), in-flight simulations included
    children: Array       # (N,) int32 actions added by action widening
    order: Array          # (N, A) int32 insertion rank of (s, a); A if not added
    count: Array          # (N, A) int32 n(s, a), in-flight included
    done: Array           # (N, A) int32 n(s, a), backed up only
    total: Array          # (N, A) float32 sum of the backed-up returns of (s, a)
    transitions: Array    # (N, A) int32 state nodes of (s, a) (in flight included)
    size: Array           # () int32 state nodes allocated
    generative_calls: Array  # () int32 belief transitions whose results entered the tree (expansions + rollouts)


class _Leaf(NamedTuple):
    """One simulation's path (levels 0..length-1 of at most ``depth``) and what it expands."""
    s: Array              # (depth,) int32 state node per level
    a: Array              # (depth,) int32 action per level
    r: Array              # (depth,) float32 reward per level (the expansion's filled in after it ran)
    length: Array         # () int32 levels on the path
    expand: Array         # () bool: the path ends in a new state node (else it ran out of depth: value 0)
    node: Array           # () int32 the new node's index (N where none)


def widening_limits(k: float, alpha: float, n_max: int) -> np.ndarray:
    """floor(k · n^α) for n = 0..n_max in float64, so the compiled widening tests ``children <= k · n^α``
    are MCTS.jl's (and ``dpw_search``'s) exactly; int32, clipped to 2^30."""
    n = np.arange(n_max + 1, dtype=np.float64)
    return np.minimum(np.floor(k * n ** alpha), 2**30).astype(np.int32)


def _uniform_choice(u, mask, size):
    """The index of the ⌊u·size⌋-th of the ``size`` True entries of ``mask`` (u ~ U[0, 1): a uniform draw
    among them; 0 where there are none)."""
    j = jnp.minimum(jnp.floor(u * size).astype(jnp.int32), jnp.maximum(size - 1, 0))
    return jnp.argmax(jnp.cumsum(mask) > j)


def _descend(s: DPWSettings, num_actions: int, limits, tree: Tree, uniforms) -> tuple[Tree, _Leaf]:
    """One simulation's selection from the root: action widening, UCB (virtual loss on in-flight visits),
    state widening; counts the visit along the path at once (the virtual visit) and allocates the new node.
    ``uniforms`` (depth, 2): U[0, 1) draws per level for the new action and the transition followed."""
    A, N, D = num_actions, tree.ready.shape[0], s.depth
    action_limit, state_limit = limits
    leaf = _Leaf(jnp.zeros(D, jnp.int32), jnp.zeros(D, jnp.int32), jnp.zeros(D, jnp.float32),
                 jnp.zeros((), jnp.int32), jnp.zeros((), bool), jnp.full((), N, jnp.int32))

    def body(carry):
        tree, leaf, node, level, _ = carry
        n = tree.visits[node]
        order = tree.order[node]
        children = tree.children[node]
        widen = (children < A) & (children <= action_limit[n])            # action widening
        untried = order >= A
        new = _uniform_choice(uniforms[level, 0], untried, A - children)
        order = jnp.where(widen, order.at[new].set(children), order)
        added = order < A
        count, done = tree.count[node], tree.done[node]
        q = tree.total[node] / jnp.maximum(done, 1)
        q = q - s.virtual_loss * (count - done) / jnp.maximum(count, 1)
        log_n = jnp.where(n > 0, jnp.log(jnp.maximum(n, 1).astype(jnp.float32)), 0.0)
        ucb = jnp.where(count == 0, jnp.inf,
                        q + s.exploration_constant * jnp.sqrt(log_n / jnp.maximum(count, 1)))
        ucb = jnp.where(added, ucb, -jnp.inf)
        a = jnp.argmin(jnp.where(added & (ucb == ucb.max()), order, A))  # first added among the best
        sa = node * A + a
        siblings = (tree.parent == sa) & tree.ready
        grow = (tree.transitions[node, a] <= state_limit[count[a]]) | ~siblings.any()  # state widening
        child = _uniform_choice(uniforms[level, 1], siblings, siblings.sum())
        new_node = tree.size
        tree = tree._replace(
            order=tree.order.at[node].set(order), children=tree.children.at[node].add(widen.astype(jnp.int32)),
            visits=tree.visits.at[node].add(1), count=tree.count.at[node, a].add(1),
            transitions=tree.transitions.at[node, a].add(grow.astype(jnp.int32)),
            parent=tree.parent.at[jnp.where(grow, new_node, N)].set(sa, mode="drop"),
            size=tree.size + grow.astype(jnp.int32))
        leaf = leaf._replace(s=leaf.s.at[level].set(node), a=leaf.a.at[level].set(a),
                             r=leaf.r.at[level].set(jnp.where(grow, 0.0, tree.reward[child])),
                             length=level + 1, expand=grow, node=jnp.where(grow, new_node, N))
        stop = grow | (tree.depth[child] == 0)
        return tree, leaf, jnp.where(grow, node, child), level + 1, stop

    tree, leaf, *_ = jax.lax.while_loop(lambda c: ~c[4], body, (tree, leaf, jnp.zeros((), jnp.int32),
                                                                  jnp.zeros((), jnp.int32), jnp.zeros((), bool)))
    return tree, leaf


def _returns(leaf: _Leaf, value, discount: float):
    """The discounted return from each level of the path: G_l = r_l + γ G_{l+1}, G after the last level the
    leaf's value (its rollout, or 0 where the path ran out of depth)."""
    def step(g, lrl):
        l, r = lrl
        g = jnp.where(l < leaf.length, r + discount * g, g)  # below the path: the leaf's value carried up
        return g, g

    D = leaf.r.shape[0]
    g0 = jnp.where(leaf.expand, value, 0.0)
    return jax.lax.scan(step, g0, (jnp.arange(D), leaf.r), reverse=True)[1]


def compiled_search(model, settings: DPWSettings, actions, limits, robot, belief, key):
    """MCTS-DPW from (robot, belief) as one compiled computation: ``ceil(n_iterations / batch_size)`` passes, each
    ``batch_size`` selections in sequence (virtual loss), the expansions and their rollouts of the pass as one
    vmapped ``step_and_rollout``, then the backups. Returns (best action index, root Q (A,), root n (A,), tree
    size, generative calls); with batch_size = 1 the simulations are ``dpw_search``'s, one after another."""
    s, A = settings, actions.shape[0]
    N, B, D = s.n_iterations + 1, min(s.batch_size, s.n_iterations), s.depth
    nominal = s.rollout == "model"
    stack = lambda x: jnp.zeros((N, *jnp.shape(x)), jnp.asarray(x).dtype).at[0].set(x)
    tree = Tree(robot=stack(robot), belief=jax.tree.map(stack, belief),
                ready=jnp.zeros(N, bool).at[0].set(True), parent=jnp.full(N, -1, jnp.int32),
                reward=jnp.zeros(N, jnp.float32), depth=jnp.zeros(N, jnp.int32).at[0].set(D),
                visits=jnp.zeros(N, jnp.int32), children=jnp.zeros(N, jnp.int32),
                order=jnp.full((N, A), A, jnp.int32), count=jnp.zeros((N, A), jnp.int32),
                done=jnp.zeros((N, A), jnp.int32), total=jnp.zeros((N, A), jnp.float32),
                transitions=jnp.zeros((N, A), jnp.int32), size=jnp.ones((), jnp.int32),
                generative_calls=jnp.zeros((), jnp.int32))

    def expand(tree, leaf, z, rollout_indices):
        parent, a = leaf.s[leaf.length - 1], leaf.a[leaf.length - 1]
        depth = jnp.where(leaf.expand, tree.depth[parent] - 1, 0)
        rollout_actions = None if nominal else actions[rollout_indices]
        r_b = jax.tree.map(lambda x: x[parent], (tree.robot, tree.belief))
        robot, belief, reward, value = step_and_rollout(model, s.discount, *r_b, actions[a], z, depth, rollout_actions)
        return robot, belief, reward.astype(jnp.float32), value.astype(jnp.float32), depth

    def one_pass(p, tree):
        # the pass's draws in three calls (a threefry per draw inside the loops costs compile and run time)
        k_select, k_noise, k_actions = jax.random.split(jax.random.fold_in(key, p), 3)
        uniforms = jax.random.uniform(k_select, (B, D, 2))
        z = jax.random.normal(k_noise, (B, 1 + D, *model.observation_noise_shape), jnp.float32)
        rollout_indices = jax.random.randint(k_actions, (B, D), 0, A)
        sims = jnp.minimum(B, s.n_iterations - p * B)  # the last pass may be partial
        empty = _Leaf(jnp.zeros((B, D), jnp.int32), jnp.zeros((B, D), jnp.int32), jnp.zeros((B, D), jnp.float32),
                      jnp.zeros(B, jnp.int32), jnp.zeros(B, bool), jnp.full(B, N, jnp.int32))

        def select(b, carry):
            tree, leaves = carry
            tree, leaf = _descend(s, A, limits, tree, uniforms[b])
            return tree, jax.tree.map(lambda all_, one: all_.at[b].set(one), leaves, leaf)

        tree, leaves = jax.lax.fori_loop(0, sims, select, (tree, empty))
        robot, belief, reward, value, depth = jax.vmap(expand, (None, 0, 0, 0))(tree, leaves, z, rollout_indices)
        at = leaves.node  # N (dropped) where a simulation expands nothing
        tree = tree._replace(
            robot=tree.robot.at[at].set(robot, mode="drop"),
            belief=jax.tree.map(lambda t, x: t.at[at].set(x, mode="drop"), tree.belief, belief),
            ready=tree.ready.at[at].set(True, mode="drop"), reward=tree.reward.at[at].set(reward, mode="drop"),
            depth=tree.depth.at[at].set(depth, mode="drop"),
            generative_calls=tree.generative_calls + jnp.sum(jnp.where(leaves.expand, 1 + depth, 0)))
        last = jnp.clip(leaves.length - 1, 0, D - 1)
        r = leaves.r.at[jnp.arange(B), last].set(jnp.where(leaves.expand, reward, leaves.r[jnp.arange(B), last]))
        g = jax.vmap(_returns, (0, 0, None))(leaves._replace(r=r), value, s.discount)    # (B, D)
        on_path = jnp.arange(D)[None, :] < leaves.length[:, None]
        flat = jnp.where(on_path, leaves.s * A + leaves.a, N * A).ravel()
        return tree._replace(done=tree.done.ravel().at[flat].add(1, mode="drop").reshape(N, A),
                             total=tree.total.ravel().at[flat].add(g.ravel(), mode="drop").reshape(N, A))

    tree = jax.lax.fori_loop(0, -(-s.n_iterations // B), one_pass, tree)
    added = tree.order[0] < A
    q = tree.total[0] / jnp.maximum(tree.done[0], 1)
    masked = jnp.where(added, q, -jnp.inf)
    best = jnp.argmin(jnp.where(added & (masked == masked.max()), tree.order[0], A))
    return best, jnp.where(added, q, jnp.nan), tree.done[0], tree.size, tree.generative_calls


class MCTSDPW(BeliefAgent):
    """MCTS-DPW in the belief space of a belief env; Box actions become a ``grid_points``-per-axis grid. Each
    decision is one call of the compiled search (``compiled_search``), seeded from the agent's generator."""

    Settings = DPWSettings
    Model = BeliefTransitionModel
    _compiled_attributes = ("_search",)

    def __init__(self, model, action_space, observation_space, settings: DPWSettings | None = None):
        self.settings = settings = settings or DPWSettings()
        if self.settings.rollout == "model" and not hasattr(model, "nominal_policy"):
            raise ValueError(f"MCTS-DPW rollout='model' needs a model with nominal_policy(robot, belief) -> "
                             f"action; {type(model).__name__} has none")
        s, count = self.settings, action_count(action_space, self.settings.grid_points)
        if count > MAX_ACTIONS:
            raise ValueError(f"MCTS-DPW needs at most {MAX_ACTIONS} actions, got {count}"
                             + (f" (grid_points {s.grid_points} ** {action_space.low.size} action dims)"
                                if isinstance(action_space, gym.spaces.Box) else ""))
        if count * s.n_iterations > MAX_NODE_ENTRIES:
            raise ValueError(f"MCTS-DPW needs n_iterations · actions <= {MAX_NODE_ENTRIES:.0e} (the tree holds "
                             f"n(s, a) for every state node and action), got {s.n_iterations} · {count}")
        super().__init__(model, action_space, observation_space, settings)

    def _build(self) -> None:
        self._actions = action_array(action_set(self.action_space, self.settings.grid_points))
        self._limits = search_limits(self.settings)
        self._search = shared_jit(_seeded_search, self.model, self.settings)

    def decide(self, robot, belief, t) -> tuple[Any, dict[str, Any]]:
        best, q, _, size, calls = jax.device_get(self._search(self._actions, self._limits, robot, belief,
                                                              self.next_seed()))
        return self._actions[int(best)], {"tree_size": int(size), "best_q": float(q[int(best)]),
                                          "generative_calls": int(calls)}


def action_array(actions: Sequence[Any]) -> np.ndarray:
    """The actions stacked (A, ...) in JAX's own dtypes (int32/float32 unless x64 is on: an int64 argument costs
    a conversion per call)."""
    array = np.stack([np.asarray(a) for a in actions])
    return array.astype(jax.dtypes.canonicalize_dtype(array.dtype))


def search_limits(settings: DPWSettings) -> tuple[np.ndarray, np.ndarray]:
    """The action and state widening limits of ``compiled_search``, for visit counts 0..n_iterations."""
    s = settings
    return (widening_limits(s.k_action, s.alpha_action, s.n_iterations),
            widening_limits(s.k_state, s.alpha_state, s.n_iterations))


def _seeded_search(model, settings: DPWSettings, actions, limits, robot, belief, seed):
    return compiled_search(model, settings, actions, limits, robot, belief, jax.random.PRNGKey(seed))


def belief_search(model, settings: DPWSettings, actions, robot, belief, seed: int) -> dict[str, Any]:
    """``compiled_search`` from (robot, belief) on a ``BeliefTransitionModel`` with the ``actions`` (A, ...),
    seeded by ``seed``; NumPy results: ``best`` (action index), root ``q`` (A,) (NaN for actions never added)
    and ``n`` (A,), ``tree_size`` (state nodes), ``generative_calls`` (belief transitions whose results entered
    the tree), ``root_visits``. The compiled function is shared by equal (model, settings)."""
    search = shared_jit(_seeded_search, model, settings)
    best, q, n, size, calls = jax.device_get(search(action_array(actions), search_limits(settings),
                                                    robot, belief, np.uint32(seed)))
    return {"best": int(best), "q": np.asarray(q), "n": np.asarray(n), "tree_size": int(size),
            "generative_calls": int(calls), "root_visits": int(np.sum(n))}
