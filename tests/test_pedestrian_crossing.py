"""Pedestrian-crossing model: KL presets, noise family, env = model step for step."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree.models import pedestrian_crossing as pc
from conftest import PC

SPEC_RATIOS = {32.02: 2.1206, 7.78: 1.3048, 1.34: 0.7734}


@pytest.mark.parametrize("kl", [32.02, 7.78, 1.34])
def test_mixture_offset_and_monte_carlo_kl(kl):
    a = pc.solve_mixture_offset(kl)
    assert a == pytest.approx(SPEC_RATIOS[kl], abs=2e-4)
    assert pc.mixture_kl_per_step(a) * 20 == pytest.approx(kl, rel=1e-6)
    estimate = pc.mixture_kl_monte_carlo(a, n_samples=1_000_000, seed=1)
    assert abs(estimate - kl) / kl < 0.02


def test_zero_kl_is_the_model():
    assert pc.solve_mixture_offset(0.0) == 0.0
    with pytest.raises(ValueError):
        pc.solve_mixture_offset(float("nan"))


def test_true_noise_has_the_mixture_moments():
    params = pc.PedestrianCrossingParams(kl=32.02)
    a = pc.solve_mixture_offset(params.kl)
    rng = np.random.default_rng(0)
    n = 200_000
    w = pc.true_noise(rng.standard_normal((n, 6)), rng.choice([-1.0, 1.0], n), params, a, np)
    var = params.noise_cov_diag
    np.testing.assert_allclose(w.var(0)[:5], var[:5], rtol=0.02)
    assert w[:, 5].var() == pytest.approx(var[5] * (1 + a * a), rel=0.02)  # σ² + c²
    assert abs(w[:, 5].mean()) < 0.01


def test_env_steps_the_model():
    env = gym.make(PC, config={"kl": 0.0})
    obs, info = env.reset(seed=4)
    p = env.unwrapped.params
    u = np.array([0.5, -0.3])
    x, t = info["state"], obs[6]
    obs2, reward, *_, info2 = env.step(u)
    assert reward == pytest.approx(-float(pc.stage_cost(x, u, t, p, np)), rel=1e-9)
    w = info2["state"] - pc.dynamics(x, u, p, np)
    assert np.all(np.abs(w) < 6 * np.sqrt(p.noise_cov_diag))  # the residual is the noise draw
    import jax.numpy as jnp

    np.testing.assert_allclose(np.asarray(pc.dynamics(jnp.asarray(x), jnp.asarray(u), p)),
                               pc.dynamics(x, u, p, np), rtol=1e-5, atol=1e-6)


def test_pedestrian_start_distribution():
    env = gym.make(PC)
    starts = np.array([env.reset(seed=s)[0][4:6] for s in range(200)])
    assert starts[:, 0].min() >= 3.5 and starts[:, 0].max() <= 4.5
    assert starts[:, 1].min() >= -4.5 and starts[:, 1].max() <= -3.5


def test_gauss_newton_hessians_are_the_exact_ones_without_the_tangential_term():
    """cost_hessian = exact Hessian − φ'(d)∇²d, ∇²d = (I − δ̂δ̂ᵀ)/d on δ = r − p (closed form); PSD."""
    model = pc.PedestrianCrossingModel()
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = jnp.asarray(rng.normal(size=6), jnp.float32)
        u = jnp.asarray(rng.normal(size=2), jnp.float32)
        exact = jax.hessian(lambda z: model.cost(z[:6], z[6:], 0.4))(jnp.concatenate([x, u]))
        delta = np.asarray(x[:2] - x[4:], np.float64)
        d = np.linalg.norm(delta)
        dphi = float(jax.grad(lambda r: pc.collision_of_distance(r, model.params))(jnp.float32(d)))
        d2 = (np.eye(2) - np.outer(delta, delta) / d ** 2) / d
        lift = np.zeros((2, 8))
        lift[:, :2], lift[:, 4:6] = np.eye(2), -np.eye(2)
        expected = np.asarray(exact, np.float64) - dphi * lift.T @ d2 @ lift
        gn = np.asarray(model.cost_hessian(x, u, 0.4), np.float64)
        np.testing.assert_allclose(gn, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
        assert np.linalg.eigvalsh(gn).min() > -1e-5 * np.abs(gn).max()
        terminal = np.asarray(model.terminal_cost_hessian(x, 0.4))
        np.testing.assert_allclose(terminal, gn[:6, :6], rtol=1e-5, atol=1e-6)  # same terms without control
