"""Multi-hypothesis EKF: reduces to the EKF, matches the exact Bayes class posterior in the linear case."""
import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import multivariate_normal

from cagefree.filters.gaussian import GaussianBelief
from cagefree.filters.kalman import ekf_predict, ekf_update
from cagefree.filters.mhekf import (MultiHypothesisBelief, class_probabilities, entropy, init_belief,
                                    mhekf_predict, mhekf_update)

DT = 0.1


def _pendulum(x, u):
    return jnp.array([x[0] + DT * x[1], x[1] + DT * (-9.81 * jnp.sin(x[0]) + u[0])])


def _range_bearing(x):
    return jnp.array([jnp.sqrt((x[0] - 2.0) ** 2 + (x[1] + 1.0) ** 2), jnp.arctan2(x[1] + 1.0, x[0] - 2.0)])


def test_one_hypothesis_equals_ekf():
    Q, R = 0.01 * jnp.eye(2), jnp.diag(jnp.array([0.05, 0.02]))
    ekf = GaussianBelief(jnp.array([0.3, -0.2]), 0.2 * jnp.eye(2))
    mh = init_belief(ekf.mean[None], ekf.cov[None])
    ekf_step = jax.jit(lambda b, u, y: ekf_update(ekf_predict(b, u, _pendulum, Q), y, _range_bearing, R))
    mh_step = jax.jit(lambda b, u, y: mhekf_update(mhekf_predict(b, lambda x, u_, h: _pendulum(x, u_), Q, u),
                                                   _range_bearing, R, y, True))
    rng = np.random.default_rng(0)
    for t in range(10):
        u = jnp.array([0.5 * np.sin(t)])
        y = jnp.asarray(rng.normal(size=2) * 0.2 + np.array([2.0, -2.5]), jnp.float32)
        ekf, mh = ekf_step(ekf, u, y), mh_step(mh, u, y)
        np.testing.assert_allclose(mh.mean[0], ekf.mean, atol=1e-5)
        np.testing.assert_allclose(mh.cov[0], ekf.cov, atol=1e-5)
        np.testing.assert_allclose(mh.log_weights, 0.0, atol=1e-6)
    assert float(entropy(mh)) == 0.0


def _exact_log_marginal(A, C, Q, R, m0, P0, ys):
    """log p(y_1..y_T | A) from the stacked joint Gaussian of the measurements (x_t = A x_{t-1} + w_t)."""
    T, p = ys.shape
    powers = [np.linalg.matrix_power(A, k) for k in range(T + 1)]
    mean = np.concatenate([C @ powers[t] @ m0 for t in range(1, T + 1)])
    cov = np.zeros((T * p, T * p))
    for t in range(1, T + 1):
        for s in range(1, T + 1):
            cx = powers[t] @ P0 @ powers[s].T
            cx = cx + sum(powers[t - k] @ Q @ powers[s - k].T for k in range(1, min(t, s) + 1))
            cov[(t - 1) * p:t * p, (s - 1) * p:s * p] = C @ cx @ C.T + (R if t == s else 0.0)
    return multivariate_normal(mean, cov).logpdf(ys.reshape(-1))


def test_linear_gaussian_class_posterior_is_exact_bayes():
    As = np.array([[[1.0, 0.1], [0.0, 1.0]],
                   [[0.95, 0.1], [-0.1, 0.95]],
                   [[1.0, 0.0], [0.1, 0.9]]])
    C = np.array([[1.0, 0.0]])
    Q, R = 0.02 * np.eye(2), np.array([[0.1]])
    m0, P0 = np.array([1.0, 0.5]), 0.3 * np.eye(2)
    rng = np.random.default_rng(1)
    x, ys = rng.multivariate_normal(m0, P0), []
    for _ in range(6):  # simulated under hypothesis 1
        x = As[1] @ x + rng.multivariate_normal(np.zeros(2), Q)
        ys.append(C @ x + rng.normal(size=1) * np.sqrt(R[0, 0]))
    ys = np.array(ys)

    A_j = jnp.asarray(As, jnp.float32)
    f = lambda x, u, h: A_j[h] @ x
    g = lambda x: jnp.asarray(C, jnp.float32) @ x
    step = jax.jit(lambda b, y: mhekf_update(mhekf_predict(b, f, Q, jnp.zeros(1)), g, R, y, True))
    belief = init_belief(np.tile(m0, (3, 1)).astype(np.float32), np.tile(P0, (3, 1, 1)).astype(np.float32))
    for y in ys:
        belief = step(belief, jnp.asarray(y, jnp.float32))

    logml = np.array([_exact_log_marginal(A, C, Q, R, m0, P0, ys) for A in As])
    exact = np.exp(logml - logml.max())
    exact /= exact.sum()
    probs = np.asarray(class_probabilities(belief))
    np.testing.assert_allclose(probs, exact, atol=1e-4)
    assert 0.01 < exact.min() and exact.max() < 0.99  # a non-trivial posterior
    ent = -np.sum(exact * np.log(exact))
    np.testing.assert_allclose(float(entropy(belief)), ent, atol=1e-4)


def _two_hypothesis_belief():
    return MultiHypothesisBelief(jnp.log(jnp.array([0.3, 0.7])), jnp.array([[0.0, 1.0], [3.0, -1.0]]),
                                 jnp.stack([0.5 * jnp.eye(2), jnp.diag(jnp.array([0.2, 0.4]))]))


def test_invisible_measurement_leaves_belief_unchanged_under_jit():
    belief = _two_hypothesis_belief()
    R = 0.1 * jnp.eye(2)
    update = jax.jit(lambda b, y, v: mhekf_update(b, _range_bearing, R, y, v))
    y = jnp.array([1.5, -0.7])
    hidden = update(belief, y, jnp.asarray(False))
    for a, b in zip(hidden, belief):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    shown = update(belief, y, jnp.asarray(True))
    assert not np.allclose(shown.mean, belief.mean)
    assert not np.allclose(shown.log_weights, belief.log_weights)


def test_weights_stay_normalised_and_finite_for_an_extremely_unlikely_measurement():
    belief = MultiHypothesisBelief(jnp.log(jnp.array([0.5, 0.5])), jnp.array([[0.0, 0.0], [1e6, 0.0]]),
                                   jnp.stack([1e-3 * jnp.eye(2)] * 2))
    g = lambda x: x
    R = 1e-4 * jnp.eye(2)
    out = jax.jit(lambda b: mhekf_update(b, g, R, jnp.zeros(2), True))(belief)
    probs = np.asarray(class_probabilities(out))
    assert np.all(np.isfinite(out.log_weights)) and np.all(np.isfinite(probs))
    np.testing.assert_allclose(probs.sum(), 1.0, atol=1e-6)
    np.testing.assert_allclose(probs, [1.0, 0.0], atol=1e-6)
    assert np.isfinite(float(entropy(out)))
    for _ in range(3):  # repeated, still finite
        out = mhekf_update(out, g, R, jnp.array([1e7, -1e7]), True)
        assert np.all(np.isfinite(out.log_weights))
        np.testing.assert_allclose(float(jnp.sum(class_probabilities(out))), 1.0, atol=1e-6)


def _pendulum_jacobian(x, u, h):
    return jnp.array([[1.0, DT], [-DT * (9.81 + h) * jnp.cos(x[0]), 1.0]])


def _range_bearing_jacobian(x):
    dx, dy = x[0] - 2.0, x[1] + 1.0
    r2 = dx ** 2 + dy ** 2
    return jnp.array([[dx / jnp.sqrt(r2), dy / jnp.sqrt(r2)], [-dy / r2, dx / r2]])


def test_closed_form_jacobians_give_the_jacfwd_belief():
    f = lambda x, u, h: jnp.array([x[0] + DT * x[1], x[1] + DT * (-(9.81 + h) * jnp.sin(x[0]) + u[0])])
    Q, R = 0.01 * jnp.eye(2), jnp.diag(jnp.array([0.05, 0.02]))
    x = jnp.array([0.3, -0.2])
    np.testing.assert_allclose(_pendulum_jacobian(x, None, 1), jax.jacfwd(f)(x, jnp.zeros(1), 1), atol=1e-6)
    np.testing.assert_allclose(_range_bearing_jacobian(x), jax.jacfwd(_range_bearing)(x), atol=1e-6)

    def step(b, u, y, exact):
        b = mhekf_predict(b, f, Q, u, jacobian=_pendulum_jacobian if exact else None)
        return mhekf_update(b, _range_bearing, R, y, True, jacobian=_range_bearing_jacobian if exact else None)

    auto, exact = jax.jit(lambda b, u, y: step(b, u, y, False)), jax.jit(lambda b, u, y: step(b, u, y, True))
    a = e = _two_hypothesis_belief()
    rng = np.random.default_rng(2)
    for t in range(8):
        u = jnp.array([0.5 * np.sin(t)])
        y = jnp.asarray(rng.normal(size=2) * 0.2 + np.array([2.0, -2.5]), jnp.float32)
        a, e = auto(a, u, y), exact(e, u, y)
        assert jax.tree.structure(a) == jax.tree.structure(e)
        for x_auto, x_exact in zip(a, e):
            assert x_auto.shape == x_exact.shape and x_auto.dtype == x_exact.dtype
            np.testing.assert_allclose(x_exact, x_auto, rtol=1e-5, atol=1e-5)
    assert not np.allclose(a.log_weights, _two_hypothesis_belief().log_weights, atol=1e-2)  # weights moved


def test_a_hypothesis_whose_update_breaks_down_keeps_its_prediction():
    """A non-positive-definite innovation covariance (negative R here) gives NaN for that hypothesis only:
    it keeps its prediction and the least likelihood of the others; the belief stays finite."""
    belief = MultiHypothesisBelief(jnp.log(jnp.array([0.5, 0.5])), jnp.array([[0.0, 0.0], [1.0, 0.0]]),
                                   jnp.stack([jnp.eye(2), 1e-3 * jnp.eye(2)]))
    R = lambda x: jnp.where(x[0] > 0.5, -1.0, 1.0) * 0.1 * jnp.eye(2)  # breaks hypothesis 1 only
    out = mhekf_update(belief, lambda x: x, R, jnp.array([0.2, 0.1]), True)
    assert np.all(np.isfinite(out.mean)) and np.all(np.isfinite(out.cov)) and np.all(np.isfinite(out.log_weights))
    np.testing.assert_allclose(out.mean[1], belief.mean[1])
    np.testing.assert_allclose(out.cov[1], belief.cov[1])
    np.testing.assert_allclose(np.exp(out.log_weights), [0.5, 0.5], atol=1e-6)  # equal likelihoods
    assert not np.allclose(out.mean[0], belief.mean[0])


def test_keep_positive_definite_leaves_healthy_covariances_and_repairs_broken_ones():
    from cagefree.filters.gaussian import keep_positive_definite

    rng = np.random.default_rng(0)
    A = rng.standard_normal((3, 5, 5)).astype(np.float32)
    healthy = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(5, dtype=np.float32)
    np.testing.assert_array_equal(np.asarray(keep_positive_definite(jnp.asarray(healthy))), healthy)  # bit for bit
    V = np.linalg.qr(rng.standard_normal((5, 5)))[0]
    broken = (V * np.array([-2e-8, 1e-3, 0.1, 0.5, 1.5])) @ V.T
    batch = np.stack([healthy[0], broken]).astype(np.float32)
    out = np.asarray(keep_positive_definite(jnp.asarray(batch)), np.float64)
    np.testing.assert_array_equal(out[0], batch[0])  # only the broken matrix changes
    lam = np.linalg.eigvalsh(out[1])
    assert lam.min() > 0
    np.testing.assert_allclose(lam[1:], [1e-3, 0.1, 0.5, 1.5], rtol=1e-4, atol=1e-6)  # the rest is kept


def test_motion_communication_belief_covariance_stays_positive_definite():
    """Seed 34 with random actions lost definiteness at step 24 in 0.6.0 (min eigenvalue -1.4e-8, float32)."""
    import gymnasium as gym

    env = gym.make("cagefree/MotionCommunicationBelief-v0")
    for seed in (34, 3):
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(30):
            *_, terminated, truncated, info = env.step(int(rng.integers(35)))
            assert np.linalg.eigvalsh(np.asarray(info["belief"].cov, np.float64)).min() > 0
            if terminated or truncated:
                break
