"""Object manipulation (thesis §3.4.2): the pymunk truth against the planners' model, the sensor, the metric and
cost, params validation, randomized plates, determinism. Registry-wide checks are in test_envs/test_core.

Tolerances (measured over 2 s with the 10 controls below, default plate):
- pymunk's body is exactly the model's explicit Euler at dtc = 0.01 s (forces are computed from the state at the
  start of each sub-step and chipmunk moves positions with the old velocity before integrating velocities):
  agreement to 1e-9.
- against RK4 of ``dynamics`` at dtc/10 (≈ the exact ODE) pymunk's Euler error is at most 1.04e-3 m in position,
  2.8e-3 rad in θ, 2.1e-3 m/s in velocity and 7.9e-4 rad/s in ω; asserted at 2e-3 m, 6e-3 rad, 4e-3 m/s, 2e-3 rad/s.
- the noise-free reading equals ``sensor(x, u)`` to float32 precision for positions and velocities; the
  accelerations (finite differences of pymunk's velocities, extrapolated) to 5.5e-4 (asserted 2e-3).
"""
import math

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree.filters import GaussianBelief
from cagefree.models import manipulation as mp

ID = "cagefree/ObjectManipulation-v0"
CONTROLS = np.array([[3, 0, 0], [0, 3, 0], [-3, -3, 1], [1.5, -2, -2], [-1, 2, 3], [2.5, 2.5, -3], [0, -3, 0.5],
                     [-2, 0, -1], [1, 1, 2], [-3, 1.5, 0]], np.float32)


def _run(config=None, seed=0, controls=CONTROLS):
    env = gym.make(ID, config=config)
    obs, info = env.reset(seed=seed)
    states, observations, rewards = [info["state"]], [obs], []
    for u in controls:
        obs, r, _, _, info = env.step(u)
        states.append(info["state"])
        observations.append(obs)
        rewards.append(r)
    env.close()
    return np.array(states), np.array(observations), np.array(rewards)


def _integrate(x, step, h, p):
    out = [x]
    for u in CONTROLS.astype(np.float64):
        for _ in range(round(p.dt / h)):
            x = step(x, u, h)
        out.append(x)
    return np.array(out)


def _pose_error(a, b):
    e = a[:, :6] - b[:, :6]
    e[:, 2] = mp.angle_error(a[:, 2], b[:, 2], np)
    return np.abs(e)


def test_pymunk_matches_the_model():
    p = mp.ManipulationParams()
    truth, _, _ = _run()
    f = lambda x, u: mp.dynamics(x, u, p, np)  # noqa: E731

    def euler(x, u, h):
        return x + h * f(x, u)

    def rk4(x, u, h):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    assert _pose_error(_integrate(truth[0], euler, p.dtc, p), truth).max() < 1e-9
    err = _pose_error(_integrate(truth[0], rk4, p.dtc / 10, p), truth).max(axis=0)
    assert err[:2].max() < 2e-3 and err[2] < 6e-3 and err[3:5].max() < 4e-3 and err[5] < 2e-3, err
    np.testing.assert_array_equal(truth[:, 6:], np.tile(p.true_parameters, (len(truth), 1)))  # no drift, no noise
    assert np.abs(truth[:, 3:5]).max() > 0.2 and np.abs(truth[:, 5]).max() > 0.2  # the controls did move the plate


def test_noise_free_reading_is_the_sensor_model():
    p = mp.ManipulationParams()
    states, obs, _ = _run({"sensor_noise": [0.0] * 9})
    model = np.array([mp.sensor(states[k + 1], CONTROLS[k].astype(np.float64), p, np) for k in range(len(CONTROLS))])
    reading = obs[1:, :9].astype(np.float64)
    err = np.abs(reading - model)
    err[:, 2] = np.abs(mp.angle_error(reading[:, 2], model[:, 2], np))
    assert err[:, :6].max() < 1e-5, err[:, :6].max(axis=0)
    assert err[:, 6:].max() < 2e-3, err[:, 6:].max(axis=0)
    np.testing.assert_allclose(obs[:, 9], np.arange(len(obs)) * p.dt, atol=1e-6)
    # the reset reading is the start state with u = 0
    np.testing.assert_allclose(obs[0, :9], mp.sensor(states[0], np.zeros(3), p, np), atol=1e-6)
    # with the default R the readings are noisy, with roughly the right spread on the positions
    _, noisy, _ = _run()
    assert 0.05 < np.std(noisy[:, :2] - obs[:, :2]) < 0.8


def test_residual_norm_and_costs():
    p = mp.ManipulationParams()
    goal = np.array([*p.goal, *p.true_parameters])
    for theta in (math.pi, 3 * math.pi, -math.pi):
        x = goal.copy()
        x[2] = theta
        assert float(mp.residual_norm(x, p, np)) == pytest.approx(0.0, abs=1e-12)
        assert float(mp.terminal_belief_cost(x, np.zeros((11, 11)), p, np)) == pytest.approx(0.0, abs=1e-12)
    x = goal.copy()
    x[2] = 0.1  # θ in [0, 2π): error 0.1 − π
    assert float(mp.residual_norm(x, p, np)) == pytest.approx(math.pi - 0.1)
    x[2] = 0.1 - 2 * math.pi
    assert float(mp.residual_norm(x, p, np)) == pytest.approx(math.pi - 0.1)
    x[:2] = (3.0, 4.0)
    x[2] = math.pi
    assert float(mp.residual_norm(x, p, np)) == pytest.approx(5.0)
    u = np.array([1.0, -2.0, 3.0])
    cov = np.eye(11)
    c = float(mp.belief_cost(x, cov, u, p, np))
    assert c == pytest.approx(0.5 * 20 * 25 + 0.5 * sum(p.state_cost) + 0.5 * 0.1 * 14)
    assert float(mp.terminal_belief_cost(x, cov, p, np)) == pytest.approx(c - 0.5 * 0.1 * 14)
    assert float(mp.belief_cost(jnp.asarray(x), jnp.asarray(cov), jnp.asarray(u), p)) == pytest.approx(c, rel=1e-5)
    # batched and jit-able; the wrapped θ error makes θ and θ − 2π cost the same
    xs = np.stack([goal, goal + np.eye(11)[2] * 0.5, goal + np.eye(11)[2] * (0.5 - 2 * math.pi)])
    costs = jax.jit(lambda m: mp.belief_cost(m, jnp.zeros((3, 11, 11)), jnp.zeros((3, 3)), p))(xs)
    np.testing.assert_allclose(costs, [0.0, 0.5 * 20 * 0.25, 0.5 * 20 * 0.25], rtol=1e-5, atol=1e-5)


def test_model_functions_in_numpy_and_jax_agree_and_prior():
    p = mp.ManipulationParams()
    x = np.array([0.3, -0.2, 1.0, 0.4, -0.5, 0.7, 2.0, 0.8, 0.25, 0.25, 4.0])
    u = np.array([1.0, -2.0, 0.5])
    for fn in (mp.dynamics, mp.sensor):
        np.testing.assert_allclose(fn(x, u, p, np), np.asarray(jax.jit(lambda a, b: fn(a, b, p))(x, u)),
                                   rtol=1e-5, atol=1e-6)
    dx = mp.dynamics(x, u, p, np)
    assert dx.shape == (11,) and np.all(dx[6:] == 0)
    assert mp.sensor(np.tile(x, (4, 1)), np.tile(u, (4, 1)), p, np).shape == (4, 9)
    b = mp.prior(p)
    assert isinstance(b, GaussianBelief) and b.mean.shape == (11,) and b.cov.shape == (11, 11)
    np.testing.assert_allclose(np.diag(b.cov), p.prior_variance, rtol=1e-6)
    assert p.moment == pytest.approx(0.8333, abs=1e-4) and p.substeps == 20


@pytest.mark.parametrize("config,key", [
    ({"mass": -1.0}, "mass"), ({"u_max": 0}, "u_max"), ({"moment": 0.0}, "moment"),
    ({"sensor_noise": [0.1] * 8}, "sensor_noise"), ({"prior_variance": [1.0] * 10 + [0.0]}, "prior_variance"),
    ({"friction": float("nan")}, "friction"), ({"randomize_parameters": "yes"}, "randomize_parameters"),
    ({"start": [0.0, 0.0]}, "start"), ({"max_steps": 0}, "max_steps"),
])
def test_bad_params_raise_naming_the_field(config, key):
    with pytest.raises(ValueError, match=rf"\.{key}(\[\d+\])?=.*invalid: expected"):
        gym.make(ID, config=config)


@pytest.mark.parametrize("config,match", [
    ({"dtc": 0.03}, "multiple of dtc"), ({"dtc": 0.2}, "at least 2"), ({"attachment": [0.6, 0.0]}, "on the plate"),
    ({"goal": [0, 0, 7.0, 0, 0, 0]}, "goal heading"),
    ({"prior_mean": [4, 4, 0.8, 0.1, -0.1, 0.3, -6, 2, 0.3, 0.1, 7]}, "mass and moment"),
])
def test_cross_field_checks(config, match):
    with pytest.raises(ValueError, match=match):
        mp.ManipulationParams(**config)


def test_randomized_plates_differ_per_seed_and_stay_physical():
    env = gym.make(ID, config={"randomize_parameters": True})
    plates = []
    for seed in range(8):
        _, info = env.reset(seed=seed)
        plate = info["state"][6:]
        m, J, rx, ry, mu = plate
        assert m >= 0.2 and J >= 0.05 and mu >= 0.0 and abs(rx) <= 0.5 and abs(ry) <= 0.25
        body = env.unwrapped._body
        assert (body.mass, body.moment) == (m, J)  # the pymunk body carries the drawn values
        plates.append(plate)
        _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
        np.testing.assert_array_equal(info["state"][6:], plate)  # constant over the episode
    assert len({tuple(pl) for pl in plates}) == 8
    _, info = env.reset(seed=3)
    np.testing.assert_array_equal(info["state"][6:], plates[3])
    _, info = gym.make(ID).reset(seed=3)  # default: the authors' true plate
    np.testing.assert_array_equal(info["state"][6:], [2.0, 2.5 / 3, 0.25, 0.25, 4.0])
    # truncation: a prior far outside the physical range still gives physical plates
    p = mp.ManipulationParams(prior_mean=(4, 4, 0.8, 0.1, -0.1, 0.3, 0.1, 0.1, 5.0, 5.0, -50.0))
    m, J, rx, ry, mu = p.draw_parameters(np.random.default_rng(0))
    assert m >= 0.2 and J >= 0.05 and mu >= 0.0 and abs(rx) <= 0.5 and abs(ry) <= 0.25


def test_seeded_episode_is_deterministic_and_reports_metrics():
    config = {"randomize_parameters": True}
    a, b = _run(config, seed=5), _run(config, seed=5)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[1], _run(config, seed=6)[1])
    env = gym.make(ID)
    env.reset(seed=1)
    p = env.unwrapped.params
    rng = np.random.default_rng(0)
    x = env.unwrapped._state.copy()
    for k in range(p.max_steps):
        u = rng.uniform(-3, 3, 3).astype(np.float32)
        obs, r, term, trunc, info = env.step(u)
        cost = float(mp.belief_cost(x, np.zeros((11, 11)), u.astype(np.float64), p, np))
        assert r == pytest.approx(-cost * p.dt)  # the stage cost of the true state before the step
        assert info["cost"] == 0.0
        assert info["residual_norm"] == pytest.approx(float(mp.residual_norm(info["state"], p, np)))
        assert 0.0 <= info["state"][2] < 2 * math.pi
        x = info["state"]
        assert not term and trunc == (k == p.max_steps - 1)
    assert info["is_success"] == (info["residual_norm"] < p.success_residual)
    assert obs[-1] == pytest.approx(20.0)
    assert env.unwrapped.dt == 0.2
    assert set(env.unwrapped.episode_metrics) >= {"residual_norm_t10", "residual_norm_curve"}


def test_position_controller_on_the_truth_centres_the_plate_but_not_its_heading():
    """The spec's position controller on the true state brings the centre to x* (viscous friction damps v), but
    nothing damps the rotation (the model has no rotational friction): θ keeps swinging, as in the model."""
    env = gym.make(ID)
    _, info = env.reset(seed=0)
    for _ in range(100):
        x = info["state"]
        u = np.clip(np.concatenate([-1.0 * x[:2], [-0.5 * (x[2] - math.pi)]]), -3, 3).astype(np.float32)
        _, _, _, _, info = env.step(u)
    assert np.linalg.norm(info["state"][:2]) < 0.02 and np.linalg.norm(info["state"][3:5]) < 0.01
    assert abs(info["state"][5]) > 0.5 and not info["is_success"]


def test_render_with_a_belief():
    env = gym.make(ID, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([3.0, 0.0, 1.0], np.float32))
    plain = env.unwrapped.render_belief(None)
    with_belief = env.unwrapped.render_belief(mp.prior(env.unwrapped.params))
    assert plain.shape == with_belief.shape and plain.dtype == np.uint8
    assert not np.array_equal(plain, with_belief)
    env.close()
