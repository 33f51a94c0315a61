"""Ergodic exploration: the Fourier-basis metric against closed forms, the projected-gradient solver, the
range sensor's information map against the filter's own update, and the agent behind ``act()``."""
import math
import pickle

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree import agents, ergodic
from cagefree.agents.ergodic import Ergodic, ErgodicSettings, ergodic_plan, plan_objective
from cagefree.evaluation import evaluate
from cagefree.filters import GaussianBelief
from cagefree.models import target_tracking as tt
from conftest import PC, smoke_episode

BELIEF = "cagefree/RangeOnlyTrackingBelief-v0"
LOW, HIGH = np.array([-1.0, 2.0]), np.array([3.0, 4.0])   # a 4 × 2 rectangle, not at the origin
SMALL = {"horizon_s": 1.0, "basis_size": 4, "grid_cells": 8, "iterations": 3}


def _analytic_basis(x, k):
    """Π_i cos(k_i π (x_i − low_i)/L_i) / h_k, written out."""
    s = (np.asarray(x) - LOW) / (HIGH - LOW)
    h = np.prod([1.0 if ki == 0 else math.sqrt(0.5) for ki in k])
    return np.prod([math.cos(ki * math.pi * si) for ki, si in zip(k, s)]) / h


def test_wave_numbers_weights_and_orthonormal_basis():
    ks = ergodic.wave_numbers(3, 2)
    assert ks.shape == (9, 2) and ks[0].tolist() == [0, 0] and ks[1].tolist() == [0, 1]
    assert ergodic.sobolev_weights(np.array([[0, 0], [1, 2]])) == pytest.approx([1.0, 6.0**-1.5])
    assert ergodic.sobolev_weights(np.array([[1, 1, 1]])) == pytest.approx([4.0**-2])  # (d + 1)/2 = 2 in 3-D
    points = ergodic.grid_points(LOW, HIGH, 16)
    B = np.asarray(ergodic.basis(jnp.asarray(points), LOW, HIGH, ergodic.wave_numbers(5, 2)))
    np.testing.assert_allclose(B.T @ B / len(points), np.eye(25), atol=1e-5)  # midpoint rule: exact
    with pytest.raises(ValueError):
        ergodic.wave_numbers(0, 2)


def test_stationary_point_coefficients_are_the_basis_there():
    ks = ergodic.wave_numbers(6, 2)
    point = np.array([0.3, 3.7])
    c = np.asarray(ergodic.trajectory_coefficients(jnp.tile(jnp.asarray(point), (7, 1)), LOW, HIGH, ks))
    np.testing.assert_allclose(c, [_analytic_basis(point, k) for k in ks], atol=1e-5)
    assert c[0] == pytest.approx(1.0)


def test_straight_line_coefficients_match_the_closed_form():
    """x(t) from (a, y) to (b, y) at constant speed: c_k = cos(k2 π s_y)/h_k · (sin(k1 π s_b) − sin(k1 π s_a)) /
    (k1 π (s_b − s_a)) for k1 > 0 (the time average of the cosine along x), cos(k2 π s_y)/h_k for k1 = 0."""
    a, b, y, N = -0.5, 2.5, 2.6, 4000
    xs = a + (b - a) * (np.arange(N) + 0.5) / N          # midpoint samples of the uniform-speed motion
    traj = np.stack([xs, np.full(N, y)], axis=1)
    ks = ergodic.wave_numbers(7, 2)
    c = np.asarray(ergodic.trajectory_coefficients(jnp.asarray(traj), LOW, HIGH, ks))
    sa, sb = (a - LOW[0]) / (HIGH[0] - LOW[0]), (b - LOW[0]) / (HIGH[0] - LOW[0])
    sy = (y - LOW[1]) / (HIGH[1] - LOW[1])
    expected = []
    for k1, k2 in ks:
        h = (1.0 if k1 == 0 else math.sqrt(0.5)) * (1.0 if k2 == 0 else math.sqrt(0.5))
        along = 1.0 if k1 == 0 else (math.sin(k1 * math.pi * sb) - math.sin(k1 * math.pi * sa)) / (k1 * math.pi * (sb - sa))
        expected.append(math.cos(k2 * math.pi * sy) * along / h)
    np.testing.assert_allclose(c, expected, atol=2e-5)


def test_uniform_density_has_only_phi_0_and_a_zero_density_is_taken_as_uniform():
    ks = ergodic.wave_numbers(8, 2)
    grid_basis = ergodic.basis(jnp.asarray(ergodic.grid_points(LOW, HIGH, 8)), LOW, HIGH, ks)
    coefficients = jax.jit(ergodic.density_coefficients)
    for values in (jnp.full(64, 3.7), jnp.zeros(64), jnp.full(64, jnp.nan)):
        phi = np.asarray(coefficients(values, grid_basis))
        assert phi[0] == pytest.approx(1.0, abs=1e-6)
        np.testing.assert_allclose(phi[1:], 0.0, atol=1e-5)


def test_metric_is_zero_for_a_matching_distribution_and_positive_otherwise():
    """A trajectory that visits the grid's cell centres with counts n_p and the density ∝ n_p have the same
    coefficients: E = 0. A trajectory at one point against a uniform density: E > 0."""
    points = ergodic.grid_points(LOW, HIGH, 6)
    counts = np.random.default_rng(0).integers(0, 4, len(points))
    traj = jnp.asarray(np.repeat(points, counts, axis=0))
    ks = ergodic.wave_numbers(6, 2)
    lam = jnp.asarray(ergodic.sobolev_weights(ks))

    @jax.jit
    def metric(traj, values):
        grid_basis = ergodic.basis(jnp.asarray(points), LOW, HIGH, ks)
        phi = ergodic.density_coefficients(values, grid_basis)
        return ergodic.ergodic_metric(ergodic.trajectory_coefficients(traj, LOW, HIGH, ks), phi, lam)

    assert float(metric(traj, jnp.asarray(counts, jnp.float32))) == pytest.approx(0.0, abs=1e-9)
    assert float(metric(jnp.asarray(points[:1]).repeat(len(traj), 0), jnp.ones(len(points)))) > 0.1


def test_projected_gradient_finds_the_box_constrained_minimum_of_a_quadratic():
    """f(U) = ½ Σ a (U − t)²: the minimiser over the box is clip(t, lo, hi); the iterates stay feasible."""
    a = jnp.array([[1.0, 10.0], [0.1, 3.0], [2.0, 0.5]])
    t = jnp.array([[3.0, -0.2], [-5.0, 0.4], [0.7, 9.0]])
    fun = lambda U: 0.5 * jnp.sum(a * (U - t) ** 2)
    result = jax.jit(lambda U0: ergodic.projected_gradient(fun, U0, -1.0, 1.0, 200))(jnp.zeros((3, 2)))
    np.testing.assert_allclose(result.U, np.clip(t, -1, 1), atol=1e-5)
    assert float(result.value) <= float(result.initial_value) and float(result.stationarity) <= 1e-5
    assert int(result.iterations) < 200  # stopped at the tolerance


def _two_bump_model(dt=0.5, high=10.0):
    """A planar single integrator in [0, high]² whose information sits in two bumps."""

    class Model:
        action_low = np.full(2, -1.0, np.float32)
        action_high = np.full(2, 1.0, np.float32)
        control_cost_diag = jnp.full(2, 0.1)
        domain_low = np.zeros(2, np.float32)
        domain_high = np.full(2, high, np.float32)

        def __init__(self):
            self.dt = dt

        def split_belief_observation(self, observation):
            return observation[:2], None, 0.0

        def robot_step(self, r, u):
            return r + u * self.dt

        def robot_position(self, r):
            return r

        def information_density(self, r, belief, points):
            bumps = jnp.array([[2.5, 2.5], [7.5, 6.0]])
            return jnp.sum(jnp.exp(-jnp.sum((points[:, None] - bumps) ** 2, axis=-1) / 2.0), axis=-1)

    return Model()


def test_the_optimiser_lowers_the_ergodic_metric_within_the_bounds():
    model = _two_bump_model()
    settings = ErgodicSettings(horizon_s=20.0, basis_size=8, grid_cells=32, iterations=60)
    r0 = jnp.array([5.0, 5.0])
    U0 = jnp.zeros((40, 2))
    U, info = jax.jit(lambda r, U0: ergodic_plan(model, settings, r, None, U0, jnp.zeros((1, 2)), 0))(r0, U0)
    assert float(info["ergodic_metric"]) < 0.5 * float(info["ergodic_metric_initial"])
    assert float(info["objective"]) < float(info["objective_initial"])
    assert np.all(np.abs(np.asarray(U)) <= 1.0 + 1e-6)
    xs = np.asarray(info["planned_positions"])
    assert np.all((xs > -0.5) & (xs < 10.5))  # the barrier keeps the plan in the workspace
    # the plan visits both bumps
    assert min(np.linalg.norm(xs - [2.5, 2.5], axis=1)) < 1.5 and min(np.linalg.norm(xs - [7.5, 6.0], axis=1)) < 1.5


def test_memory_enters_the_time_average():
    """With remembered positions the coefficients are the mean over memory and plan together."""
    model = _two_bump_model()
    settings = ErgodicSettings(horizon_s=2.0, basis_size=4, grid_cells=8)
    ks = ergodic.wave_numbers(4, 2)
    U = jnp.full((4, 2), 0.5)
    past = jnp.array([[1.0, 1.0], [2.0, 3.0]])
    r0 = jnp.array([4.0, 4.0])
    phi = jnp.zeros(16)
    past_sum = jnp.sum(ergodic.basis(past, model.domain_low, model.domain_high, ks), axis=0)
    J, (E, xs) = jax.jit(lambda U: plan_objective(model, settings, r0, U, phi, past_sum, jnp.asarray(2.0)))(U)
    all_points = jnp.concatenate([past, xs])
    c = ergodic.trajectory_coefficients(all_points, model.domain_low, model.domain_high, ks)
    assert float(E) == pytest.approx(float(ergodic.ergodic_metric(c, phi, jnp.asarray(ergodic.sobolev_weights(ks)))),
                                     rel=1e-5)
    np.testing.assert_allclose(xs[-1], [5.0, 5.0], atol=1e-6)


# -- the range sensor's information map --------------------------------------------------------------
def _belief():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(5, 2, 2))
    covs = A @ np.swapaxes(A, -1, -2) * np.logspace(-2, 2.5, 5)[:, None, None] + 0.01 * np.eye(2)
    return GaussianBelief(jnp.asarray(rng.uniform(0, 30, (5, 2)), jnp.float32), jnp.asarray(covs, jnp.float32))


@pytest.mark.parametrize("noise", ["code", "thesis"])
def test_information_density_is_the_filters_entropy_drop(noise):
    """The closed form equals ½ log det S − ½ log det S⁺ of the UKF's own covariance update after one
    prediction, summed over the targets, at every point."""
    params = tt.TargetTrackingParams(num_targets=5, noise=noise)
    belief = _belief()
    points = jnp.asarray(np.random.default_rng(4).uniform(-5, 35, (50, 2)), jnp.float32)

    @jax.jit
    def both(belief, points):
        predicted = tt.belief_predict(belief, params)
        post = jax.vmap(lambda x: tt.belief_update(predicted, x, jnp.zeros(5), params).cov)(points)
        return predicted.cov, post, tt.information_density(belief, points, params)

    predicted, post, got = (np.asarray(a, np.float64) for a in both(belief, points))
    expected = 0.5 * np.sum(np.linalg.slogdet(predicted)[1][None] - np.linalg.slogdet(post)[1], axis=-1)
    np.testing.assert_allclose(got, expected, rtol=1e-3, atol=1e-4)
    assert np.all(got >= 0)


def test_information_density_limits():
    """Far from a tight belief it is ½ log(1 + êᵀSê/r) (the Fisher information of the range); at the mean of
    an isotropic belief it is 0 (the sigma points' ranges are symmetric: the filter learns nothing there)."""
    params = tt.TargetTrackingParams(num_targets=1)
    S = np.array([[0.02, 0.005], [0.005, 0.01]])
    belief = GaussianBelief(jnp.array([[10.0, 20.0]]), jnp.asarray(S[None]))
    x = np.array([[16.0, 28.0]])
    S_pred = S + params.target_diffusion * params.dt * np.eye(2)
    e = (x[0] - [10.0, 20.0]) / 10.0
    r = 0.001 + 0.01 * 10.0
    fisher = 0.5 * math.log1p(e @ S_pred @ e / r)
    density = jax.jit(lambda b, x: tt.information_density(b, x, params))
    assert float(density(belief, jnp.asarray(x))[0]) == pytest.approx(fisher, rel=2e-3)
    wide = GaussianBelief(jnp.array([[5.0, 5.0]]), jnp.array([[[300.0, 0.0], [0.0, 300.0]]]))
    at_mean, away = np.asarray(density(wide, jnp.array([[5.0, 5.0], [35.0, 5.0]])))
    assert at_mean == pytest.approx(0.0, abs=1e-4) and away > 0.3


def test_exploration_domain_holds_the_groups_and_the_start():
    low, high = tt.exploration_domain(tt.TargetTrackingParams())
    margin = math.sqrt(0.1 * 1000 * 0.2)
    np.testing.assert_allclose(low, [-margin, -margin])
    np.testing.assert_allclose(high, [30 + margin, 30 + margin])
    model = gym.make(BELIEF).unwrapped.model
    assert model.domain_low.dtype == np.float32 and np.all(model.domain_high > model.domain_low)


# -- the agent ---------------------------------------------------------------------------------------
def test_smoke_episode_through_evaluate():
    rows = evaluate(lambda env: agents.make("ergodic", env, **SMALL), BELIEF, episodes=1, seed=0,
                    config={"max_steps": 6})
    r = rows[0]
    assert r["length"] == 6 and np.isfinite(r["return"]) and r["failed_mean"] == 0.0
    assert r["replanned_mean"] == 1.0 and np.isfinite(r["ergodic_metric_mean"])
    assert np.isfinite(r["worst_entropy_final"]) and r["worst_entropy_final"] < 8.6


def test_agent_acts_in_bounds_replans_on_schedule_and_pickles():
    env = gym.make(BELIEF, config={"max_steps": 5})
    agent = agents.make("ergodic", env, **{**SMALL, "replan_every": 2, "memory": 0.6})
    info, last = smoke_episode(agent, env)
    obs, _ = env.reset(seed=0)
    agent.reset(seed=0)
    flags = []
    for _ in range(5):
        action = agent.act(obs)
        assert env.action_space.contains(action)
        flags.append(agent.last_info["replanned"])
        obs, *_ = env.step(action)
    assert flags == [True, False, True, False, True]
    assert agent.last_info["planned_positions"].shape == (5, 2) and agent.last_info["iterations"] <= 3
    obs, _ = env.reset(seed=1)
    agent.reset(seed=1)
    copy = pickle.loads(pickle.dumps(agent))
    np.testing.assert_allclose(agent.act(obs), copy.act(obs), atol=1e-6)


def test_scenario_defaults_come_from_the_config():
    settings = agents.resolve_settings("ergodic", gym.make(BELIEF))
    assert settings == {**ErgodicSettings().__dict__}
    assert settings["horizon_s"] == 20.0 and settings["basis_size"] == 10


@pytest.mark.parametrize("overrides, match", [
    ({"grid_cells": 4, "basis_size": 6}, "grid_cells >= basis_size"),
    ({"horizon_s": 0.3}, "whole number of env steps"),
    ({"horizon_s": 1.0, "replan_every": 6}, "replan_every"),
    ({"basis_size": 0}, "basis_size"),
    ({"ergodic_weight": -1.0}, "ergodic_weight"),
    ({"iterations": 0}, "iterations"),
    ({"warm_start": 1}, "warm_start"),
    ({"memory": float("nan")}, "memory"),
    ({"basis_size": 100, "grid_cells": 1000}, "coefficients"),
    ({"no_such_key": 1}, "unknown ergodic setting"),
])
def test_bad_settings_raise(overrides, match):
    with pytest.raises(ValueError, match=match):
        agents.make("ergodic", gym.make(BELIEF), **overrides)


def test_wrong_envs_are_refused():
    with pytest.raises(ValueError, match="Ergodic needs an ErgodicModel"):
        agents.make("ergodic", gym.make(PC))
    with pytest.raises(ValueError, match="belief env"):
        agents.make("ergodic", gym.make("cagefree/RangeOnlyTracking-v0"))
    model = _two_bump_model()
    model.domain_high = np.array([10.0, -1.0], np.float32)
    with pytest.raises(ValueError, match="domain_high > domain_low"):
        Ergodic(model, gym.spaces.Box(-1, 1, (2,), np.float32), gym.spaces.Box(-np.inf, np.inf, (3,), np.float32))

