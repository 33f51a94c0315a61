"""The compiled, batched MCTS-DPW (``compiled_search``) against the sequential reference (``dpw_search``): the
known-answer MDPs as JAX models, the same tree statistics at batch_size = 1, the budget, bad settings."""
from dataclasses import dataclass

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from cagefree.agents.mcts_dpw import (MCTSDPW, BeliefMDP, DPWSettings, action_set, belief_search, dpw_search,
                                      widening_limits)

NO_BELIEF = jnp.zeros(1)


@dataclass(frozen=True)
class Bandit2:
    """``tests/test_tracking.py``'s two-step MDP as a ``BeliefTransitionModel``: r = (state,) with 0 start,
    1 after safe, 2 after risky, 3 end. Action 0 ('safe') pays 0.5 for sure, 1 ('risky') pays 1 with
    probability 0.3 (z < Φ⁻¹(0.3)); the second step pays 2 after safe and 0 after risky. Optimal: safe (2.5)."""

    observation_noise_shape = (1,)

    def split_belief_observation(self, obs):
        return np.asarray(obs[:1], np.float32), NO_BELIEF, 0.0

    def belief_transition(self, r, belief, u, z):
        start, safe = r[0] == 0, u == 0
        reward = jnp.where(start, jnp.where(safe, 0.5, (z[0] < norm.ppf(0.3)).astype(jnp.float32)),
                           jnp.where(r[0] == 1, 2.0, 0.0))
        nxt = jnp.where(start, jnp.where(safe, 1.0, 2.0), 3.0)
        return jnp.full(1, nxt, jnp.float32), belief, reward


@dataclass(frozen=True)
class Chain:
    """``tests/test_core.py``'s chain: reward 1 for every 'right' (action 1) step; the nominal goes right."""

    observation_noise_shape = (1,)
    action_low = np.int32(0)
    action_high = np.int32(1)

    def split_belief_observation(self, obs):
        return np.asarray(obs[:1], np.float32), NO_BELIEF, 0.0

    def belief_transition(self, r, belief, u, z):
        return r, belief, (u == 1).astype(jnp.float32)

    def nominal_policy(self, r, belief):
        return jnp.int32(1)


@dataclass(frozen=True)
class Wiggle:
    """Deterministic (z unused); r = (x, step). The first action moves x by 0.37·u, later ones change nothing
    and rewards depend on (x, step) only, with no two alike. So the sequential tree's root statistics do not
    depend on its random draws: the actions of the non-root nodes are interchangeable, the root's are all
    added in the first visits (k_action >= actions) and every action node has one transition (k_state < 1,
    alpha_state = 0)."""

    observation_noise_shape = (1,)
    action_low = np.array([-1.0], np.float32)
    action_high = np.array([1.0], np.float32)

    def split_belief_observation(self, obs):
        return np.asarray(obs[:2], np.float32), NO_BELIEF, 0.0

    def belief_transition(self, r, belief, u, z):
        x = r[0] + jnp.where(r[1] == 0, 0.37 * u[0], 0.0)
        reward = jnp.sin(3.1 * x + 0.7 * r[1] + 0.7) - 0.2 * (x - 0.9) ** 2
        return jnp.stack([x, r[1] + 1]).astype(jnp.float32), belief, reward.astype(jnp.float32)

    def nominal_policy(self, r, belief):
        return jnp.clip(0.8 - r[:1], -1.0, 1.0)


ROOT = (np.zeros(1, np.float32), NO_BELIEF)
WIGGLE_ROOT = (np.zeros(2, np.float32), NO_BELIEF)
DISCRETE2 = action_set(gym.spaces.Discrete(2), 2)


@pytest.mark.parametrize("batch_size", [1, 8])
def test_the_compiled_search_finds_the_bandits_optimal_first_action(batch_size):
    settings = DPWSettings(depth=2, n_iterations=200, exploration_constant=1.0, k_state=1.0, alpha_state=0.5,
                           batch_size=batch_size)
    risky, reference_risky = [], []
    for seed in range(10):
        stats = belief_search(Bandit2(), settings, DISCRETE2, *ROOT, seed)
        assert stats["best"] == 0 and stats["root_visits"] == 200
        assert stats["q"][0] == pytest.approx(2.5, abs=1e-5)
        reference, reference_stats = dpw_search(_PythonBandit2(), "start", settings, np.random.default_rng(seed))
        assert reference == stats["best"]  # the same best action as the sequential search
        risky.append(stats["n"][1])
        reference_risky.append(reference_stats["n"][1])
    if batch_size == 1:  # and as much exploration (virtual visits in a pass explore more)
        assert np.mean(risky) == pytest.approx(np.mean(reference_risky), rel=0.25)


class _PythonBandit2:
    actions = ["safe", "risky"]

    def step(self, state, action, rng):
        if state == "start":
            return ("after_safe", 0.5) if action == "safe" else ("after_risky", float(rng.random() < 0.3))
        return "end", 2.0 if state == "after_safe" else 0.0


def test_the_compiled_rollouts_enter_the_values(batch_size=4):
    """The chain's model rollouts (always right) value the root higher than random ones, and both pick right."""
    base = dict(depth=4, n_iterations=20, exploration_constant=0.0, k_state=1.0, alpha_state=0.0,
                batch_size=batch_size)
    nominal = belief_search(Chain(), DPWSettings(**base, rollout="model"), DISCRETE2, *ROOT, 0)
    random = belief_search(Chain(), DPWSettings(**base), DISCRETE2, *ROOT, 0)
    assert nominal["best"] == random["best"] == 1
    assert nominal["q"][1] > np.nanmax(random["q"]) + 0.5


def _sequential(model, settings, actions, root):
    """Today's MCTSDPW.decide: ``dpw_search`` on ``BeliefMDP`` with one compiled call per expansion; also counts
    the belief transitions (1 + rollout steps per expansion)."""
    mdp, calls = BeliefMDP(model, actions, settings), []

    def expand(state, action, depth, rng):
        calls.append(1 + max(depth, 0))
        return mdp.expand(state, action, depth, rng, nominal=settings.rollout == "model")

    index, stats = dpw_search(mdp, root, settings, np.random.default_rng(0), expand=expand)
    return index, stats, sum(calls)


def test_batch_size_1_is_the_sequential_algorithm():
    settings = DPWSettings(depth=3, n_iterations=40, exploration_constant=1.5, k_action=10.0, alpha_action=0.3,
                           k_state=0.5, alpha_state=0.0, grid_points=3, rollout="model")
    actions = action_set(gym.spaces.Box(-1.0, 1.0, (1,), np.float32), 3)
    index, reference, calls = _sequential(Wiggle(), settings, actions, WIGGLE_ROOT)
    for seed in (0, 1):
        stats = belief_search(Wiggle(), settings, actions, *WIGGLE_ROOT, seed)
        assert stats["best"] == index
        assert stats["tree_size"] == reference["tree_size"] and stats["generative_calls"] == calls
        assert {a: int(stats["n"][a]) for a in reference["n"]} == reference["n"]
        for a, q in reference["q"].items():
            assert stats["q"][a] == pytest.approx(q, rel=1e-4, abs=1e-5)


@pytest.mark.parametrize("batch_size", [3, 20, 50])  # 50 > n_iterations: one pass of 20
def test_the_budget_is_the_sequential_one(batch_size):
    """n_iterations simulations (a partial last pass where batch_size does not divide them), at most one new
    state node each, at most n_iterations · depth belief transitions."""
    settings = DPWSettings(depth=4, n_iterations=20, grid_points=3, batch_size=batch_size)
    actions = action_set(gym.spaces.Box(-1.0, 1.0, (1,), np.float32), 3)
    stats = belief_search(Wiggle(), settings, actions, *WIGGLE_ROOT, 0)
    assert stats["root_visits"] == 20
    assert 1 < stats["tree_size"] <= 21
    assert stats["generative_calls"] <= 20 * 4
    assert np.all(np.isfinite(stats["q"][stats["n"] > 0]))


def test_widening_limits_are_floor_k_n_alpha():
    assert widening_limits(10.0, 0.3, 3).tolist() == [0, 10, 12, 13]
    assert widening_limits(3.0, 0.0, 2).tolist() == [3, 3, 3]


@pytest.mark.parametrize("field,value", [("batch_size", 0), ("batch_size", -3), ("batch_size", 1.5),
                                         ("batch_size", 10**6), ("virtual_loss", -1.0), ("virtual_loss", 1e9)])
def test_bad_batch_settings_raise_with_the_value(field, value):
    with pytest.raises(ValueError, match=str(value)):
        DPWSettings(n_iterations=25, **{field: value})


def test_the_batched_agent_plans_on_a_box_model():
    """The agent with batch_size > 1 on a Box model: one action of the grid, the budget kept."""
    agent = MCTSDPW(Wiggle(), gym.spaces.Box(-1.0, 1.0, (1,), np.float32),
                    gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
                    DPWSettings(depth=3, n_iterations=60, grid_points=5, batch_size=6, rollout="model"))
    agent.reset(seed=0)
    action = agent.act(np.zeros(2, np.float32))
    assert action.shape == (1,) and agent.last_info["generative_calls"] <= 60 * 3
    assert agent.last_info["tree_size"] > 1 and np.isfinite(agent.last_info["best_q"])
