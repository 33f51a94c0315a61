"""Filters: EKF and UKF equal the Kalman filter on linear-Gaussian models; UKF vs Monte Carlo on a range model."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree import filters as F
from cagefree.filters.kalman import gain_update


def _linear(seed=0, n=4, m=2):
    rng = np.random.default_rng(seed)
    A = jnp.asarray(np.eye(n) + 0.1 * rng.standard_normal((n, n)))
    B = jnp.asarray(rng.standard_normal((n, 1)))
    H = jnp.asarray(rng.standard_normal((m, n)))
    G = rng.standard_normal((n, n))
    P0 = jnp.asarray(G @ G.T + np.eye(n))
    return A, B, H, jnp.asarray(0.1 * np.eye(n)), jnp.asarray(0.2 * np.eye(m)), P0, rng


@pytest.mark.parametrize("kind", ["ekf", "ukf"])
def test_nonlinear_filters_equal_kalman_on_linear_models(kind):
    A, B, H, Q, R, P0, rng = _linear()
    kf = ek = F.GaussianBelief(jnp.zeros(4), P0)
    f = lambda x, u: A @ x + B @ u
    h = lambda x: H @ x
    for _ in range(5):
        u, y = jnp.asarray(rng.standard_normal(1)), jnp.asarray(rng.standard_normal(2))
        kf = F.kf_update(F.kf_predict(kf, u, A, B, Q), y, H, R)
        if kind == "ekf":
            ek = F.ekf_update(F.ekf_predict(ek, u, f, Q), y, h, R)
        else:
            ek = F.ukf_update(F.ukf_predict(ek, u, f, Q), y, h, R)
        np.testing.assert_allclose(ek.mean, kf.mean, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(ek.cov, kf.cov, rtol=1e-4, atol=1e-5)
        assert np.all(np.linalg.eigvalsh(np.asarray(ek.cov)) > 0)


def test_ukf_matches_monte_carlo_posterior_of_a_range_measurement():
    """Range to a 2-D target from a sensor at the origin, y = ‖x‖ + v: posterior moments by importance
    sampling of the prior (the exact Bayes posterior up to Monte Carlo error)."""
    prior = F.GaussianBelief(jnp.array([3.0, 1.0]), jnp.array([[0.3, 0.05], [0.05, 0.2]]))
    r = 0.3**2
    y = 3.3
    post = F.ukf_update(prior, jnp.array([y]), lambda x: jnp.linalg.norm(x)[None], jnp.array([[r]]))
    rng = np.random.default_rng(0)
    xs = rng.multivariate_normal(np.asarray(prior.mean), np.asarray(prior.cov), 400_000)
    w = np.exp(-0.5 * (y - np.linalg.norm(xs, axis=1)) ** 2 / r)
    w /= w.sum()
    mean = w @ xs
    cov = (w[:, None] * (xs - mean)).T @ (xs - mean)
    np.testing.assert_allclose(post.mean, mean, atol=0.03)
    np.testing.assert_allclose(post.cov, cov, atol=0.02)


def test_flatten_roundtrip_and_errors():
    b = F.GaussianBelief(jnp.arange(3.0), jnp.array([[2.0, 0.1, 0.2], [0.1, 3.0, 0.3], [0.2, 0.3, 4.0]]))
    v = F.flatten(b)
    assert v.shape == (F.flat_size(3),) == (9,)
    back = F.unflatten(v, 3)
    np.testing.assert_array_equal(back.mean, b.mean)
    np.testing.assert_array_equal(back.cov, b.cov)
    with pytest.raises(ValueError, match="length 9"):
        F.unflatten(v[:-1], 3)
    batched = F.flatten(jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), b))
    assert batched.shape == (2, 9)


def test_augmented_ukf_equals_additive_ukf_for_additive_noise():
    """With h(x, v) = g(x) + v the augmented-state UKF gives the additive-noise UKF (same sigma rule)."""
    prior = F.GaussianBelief(jnp.array([3.0, 1.0]), jnp.array([[0.3, 0.05], [0.05, 0.2]]))
    g = lambda x: jnp.linalg.norm(x)[None]
    R = jnp.array([[0.09]])
    p = F.UKFParams(alpha=1.0, beta=0.0, kappa=0.0)
    a = F.ukf_update_augmented(prior, jnp.array([3.3]), lambda x, v: g(x) + v, R, p)
    # the additive UKF places 2n+1 points over x only; for an additive v the moments coincide when λ = 0
    b = F.ukf_update(prior, jnp.array([3.3]), g, R, p)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-3)
    np.testing.assert_allclose(a.cov, b.cov, atol=1e-3)


def test_gain_update_from_the_innovation_cholesky_equals_the_lu_solve():
    _, _, H, _, R, P0, rng = _linear(seed=3)
    belief, innovation = F.GaussianBelief(jnp.asarray(rng.standard_normal(4)), P0), jnp.asarray([0.3, -1.2])
    L = jnp.linalg.cholesky(H @ P0 @ H.T + R)
    lu, chol = gain_update(belief, innovation, H, R), gain_update(belief, innovation, H, R, L)
    np.testing.assert_allclose(chol.mean, lu.mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(chol.cov, lu.cov, rtol=1e-5, atol=1e-5)
