"""Continuous-discrete EKF oracles: exact discretisation (Van Loan) of a linear SDE, the Kalman update, finite-
difference Jacobians, angle wrapping, positive definiteness on ill-conditioned / stiff examples, jit and vmap."""
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

from cagefree import filters as F
from cagefree.filters.cdekf import wrap_to_2pi

B0 = F.GaussianBelief


def _spd(rng, n, scale=1.0):
    G = rng.standard_normal((n, n))
    return scale * (G @ G.T + 0.5 * np.eye(n))


def _corr_eigs(P):
    """Eigenvalues of the correlation matrix in float64: positive iff the stored P is positive definite."""
    P = np.asarray(P, np.float64)
    d = 1 / np.sqrt(np.diag(P))
    return np.linalg.eigvalsh(d[:, None] * P * d[None, :])


def _rel(a, b):
    return np.abs(np.asarray(a) - b).max() / np.abs(b).max()


def test_linear_prediction_converges_to_exact_discretisation_first_order_in_dt():
    """ẋ = A x + B u + w: mean expm(AT) x + ∫₀ᵀ expm(As) ds B u (augmented expm), covariance
    expm(AT) P expm(AT)ᵀ + ∫₀ᵀ expm(As) Q expm(As)ᵀ ds (Van Loan 1978). Full P and rank-2 Q, so the
    L⁻¹-instead-of-L⁻ᵀ bug would show. Euler: relative error ≈ 1.1·dt, so < 2e-3 at dt = 1e-3, 10× at 1e-2."""
    rng = np.random.default_rng(0)
    A = np.array([[-0.5, 1.0, 0.2], [-1.0, -0.3, 0.0], [0.1, 0.4, -0.8]])
    B, u, x0, T, n = np.array([[0.0], [1.0], [0.5]]), np.array([0.7]), np.array([1.0, -0.5, 0.3]), 1.0, 3
    P0, Gq = _spd(rng, n), rng.standard_normal((n, 2))
    Q = Gq @ Gq.T
    E = sl.expm(np.block([[A, B], [np.zeros((1, n + 1))]]) * T)
    V = sl.expm(np.block([[-A, Q], [np.zeros((n, n)), A.T]]) * T)
    Phi = E[:n, :n]
    m_ex, P_ex = Phi @ x0 + E[:n, n:] @ u, Phi @ P0 @ Phi.T + V[n:, n:].T @ V[:n, n:]
    errs = []
    with jax.enable_x64(True):
        f = lambda x, u: jnp.asarray(A) @ x + jnp.asarray(B) @ u
        for dt, steps in ((1e-2, 100), (1e-3, 1000)):
            b = F.cd_ekf_predict(B0(jnp.asarray(x0), jnp.asarray(P0)), jnp.asarray(u), f, Q, dt, steps)
            errs.append((_rel(b.mean, m_ex), _rel(b.cov, P_ex)))
    (mc, pc), (mf, pf) = errs
    assert mf < 2e-3 and pf < 2e-3, errs
    assert 8 < mc / mf < 12 and 8 < pc / pf < 12, errs            # first order: error ∝ dt


def test_linear_update_equals_kalman_update():
    rng = np.random.default_rng(1)
    P, H, R = jnp.asarray(_spd(rng, 4), jnp.float32), jnp.asarray(rng.standard_normal((2, 4)), jnp.float32), \
        jnp.asarray(_spd(rng, 2, 0.1), jnp.float32)
    b, y = B0(jnp.asarray(rng.standard_normal(4), jnp.float32), P), jnp.asarray([0.3, -1.2], jnp.float32)
    got, ref = jax.jit(lambda b, y: (F.cd_ekf_update(b, y, lambda x: H @ x, R), F.kf_update(b, y, H, R)))(b, y)
    np.testing.assert_allclose(got.mean, ref.mean, atol=1e-5)
    np.testing.assert_allclose(got.cov, ref.cov, atol=1e-5)
    assert not np.allclose(got.cov, P, atol=1e-2)                  # the update did something


def _fd(fun, x, eps=1e-6):
    return np.stack([(np.asarray(fun(x + eps * e)) - np.asarray(fun(x - eps * e))) / (2 * eps)
                     for e in np.eye(len(x))], axis=1)


def _pendulum(x, u, xp=jnp):
    return xp.stack([x[1], -9.81 * xp.sin(x[0]) - x[2] * x[1] + u[0] * xp.cos(x[0]), 0.0 * x[2]])


def _range_bearing(x, xp=jnp):
    d = xp.array([3.0, 1.0]) - x[:2]
    return xp.stack([xp.linalg.norm(d), xp.arctan2(d[1], d[0]) - x[2]])


def test_jacobians_are_those_of_f_and_h_at_the_mean_by_central_differences():
    """jacfwd equals central differences (rtol 1e-3, float64), and the filter uses exactly that linearisation:
    each Euler sub-step equals the step of f linearised at the current mean and u; the update equals the
    Kalman update of h linearised at the mean."""
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        m, u, Q = jnp.array([0.6, -0.4, 0.3]), jnp.array([0.8]), jnp.diag(jnp.array([0.0, 0.2, 0.0]))
        fd_A = lambda x: _fd(lambda z: _pendulum(z, np.asarray(u), np), np.asarray(x))
        np.testing.assert_allclose(jax.jit(jax.jacfwd(_pendulum))(m, u), fd_A(m), rtol=1e-3)
        b = B0(m, jnp.asarray(_spd(rng, 3, 0.1)))
        lin_step = jax.jit(lambda b, A, c: F.cd_ekf_predict(b, u, lambda x, _: c + A @ (x - b.mean), Q, 0.2))
        ref = b
        for _ in range(2):                                        # two sub-steps, A re-linearised at each mean
            ref = lin_step(ref, fd_A(ref.mean), _pendulum(np.asarray(ref.mean), np.asarray(u), np))
        got = jax.jit(lambda b: F.cd_ekf_predict(b, u, _pendulum, Q, 0.2, steps=2))(b)
        np.testing.assert_allclose(got.mean, ref.mean, rtol=1e-3)
        np.testing.assert_allclose(got.cov, ref.cov, rtol=1e-3)

        m = jnp.array([0.5, -0.2, 0.4, 1.0])
        H = jnp.asarray(_fd(lambda x: _range_bearing(x, np), np.asarray(m)))
        np.testing.assert_allclose(jax.jit(jax.jacfwd(_range_bearing))(m), H, rtol=1e-3)
        b, R, y = B0(m, jnp.asarray(_spd(rng, 4, 0.2))), jnp.diag(jnp.array([0.05, 0.01])), jnp.array([2.9, 0.1])
        both = jax.jit(lambda b, y, H: (F.cd_ekf_update(b, y, _range_bearing, R),
                                        F.kf_update(b, y - _range_bearing(b.mean) + H @ b.mean, H, R)))
        got, ref = both(b, y, H)
        np.testing.assert_allclose(got.mean, ref.mean, rtol=1e-3)
        np.testing.assert_allclose(got.cov, ref.cov, rtol=1e-3)


def test_innovation_and_state_wrapping():
    rng = np.random.default_rng(3)
    P, R = jnp.asarray(_spd(rng, 3), jnp.float32), jnp.array([[0.05]])
    h = lambda x: x[2:3]                                          # h(mean) = 0 below: the innovation is y itself

    @jax.jit
    def innovations(b, ys):
        one = lambda y, wrap=(): F.cd_ekf_update(b, y[None], h, R, wrap_innovation=wrap)
        return jax.vmap(lambda y: one(y, (0,)))(ys), jax.vmap(one)(ys)

    ys = jnp.array([2 * np.pi - 0.1, -np.pi, -0.1, np.pi])
    wrapped, plain = innovations(B0(jnp.array([0.3, -0.2, 0.0]), P), ys)
    for got, ref in ((0, 2), (1, 3), (2, 2)):                     # 2π − 0.1 acts as −0.1; −π as π: (−π, π]
        np.testing.assert_allclose(wrapped.mean[got], plain.mean[ref], atol=1e-5)
        np.testing.assert_allclose(wrapped.cov[got], plain.cov[ref], atol=1e-6)
    assert not np.allclose(plain.mean[0], plain.mean[2], atol=0.1)        # unwrapped, 2π − 0.1 differs

    @jax.jit
    def states(b, y, tiny):                                       # a step below 0 lands just under 2π
        upd = lambda **kw: F.cd_ekf_update(b, y, h, jnp.array([[1e-4]]), **kw)
        return upd(), upd(wrap_state=(2,)), wrap_to_2pi(tiny)

    raw, w, tiny = states(B0(jnp.array([0.3, -0.2, 0.05]), jnp.eye(3)), jnp.array([-0.3]), jnp.float32(-1e-9))
    assert raw.mean[2] < 0 and 0 <= w.mean[2] < 2 * np.pi
    np.testing.assert_allclose(w.mean[2], raw.mean[2] + 2 * np.pi, atol=1e-5)
    np.testing.assert_array_equal(w.mean[:2], raw.mean[:2])       # only the listed components are wrapped
    np.testing.assert_array_equal(w.cov, raw.cov)
    assert 0 <= float(tiny) < np.float32(2 * np.pi)              # no float32 round-up to 2π


def test_stiff_anisotropic_prediction_stays_positive_definite_and_accurate():
    """ẋ = [[−1, 1], [0, −λ]] x + w, Σ₀ = diag(1e-6, 1e4): Euler on the Lyapunov equation is indefinite after
    one sub-step (λ·dt = 0.3, min eigenvalue −2.5) and 159 % off at 1 s; the square-root step is not."""
    A, Q, P0 = np.array([[-1.0, 1.0], [0.0, -30.0]]), np.diag([0.1, 1.0]), np.diag([1e-6, 1e4])
    X = sl.solve_continuous_lyapunov(A, -Q)                       # stationary covariance
    Phi = sl.expm(A)
    P_ex = Phi @ P0 @ Phi.T + X - Phi @ X @ Phi.T
    f = lambda x, u: jnp.asarray(A, jnp.float32) @ x
    b = B0(jnp.zeros(2), jnp.asarray(P0, jnp.float32))
    one = F.cd_ekf_predict(b, jnp.zeros(1), f, Q, 0.01, 1)
    assert _corr_eigs(one.cov).min() > 0
    full = F.cd_ekf_predict(b, jnp.zeros(1), f, Q, 0.01, 100)
    assert _corr_eigs(full.cov).min() > 0 and _rel(full.cov, P_ex) < 0.03


def test_many_cycles_on_an_ill_conditioned_model_stay_symmetric_positive_definite():
    """7-D: planar kinematics plus two constant parameters (singular Q block), prior variances 1e-6 … 1e4,
    float32, 60 cycles of 20 sub-steps and an update with a wrapped angle."""
    def f(x, u, xp=jnp):
        return xp.stack([x[3] * xp.cos(x[2]), x[3] * xp.sin(x[2]), x[4], -x[5] * x[3] + u[0],
                         -x[6] * x[4] + u[1], 0.0 * x[5], 0.0 * x[6]])

    h = lambda x: x[np.array([0, 1, 2, 4])]
    Q = jnp.diag(jnp.array([1e-2, 1e-2, 3e-4, 5e-2, 5e-2, 0.0, 0.0]))
    R = jnp.diag(jnp.array([0.1, 0.1, 0.0076, 0.0076]))
    cycle = jax.jit(lambda b, u, y: F.cd_ekf_update(F.cd_ekf_predict(b, u, f, Q, 0.01, 20), y, h, R,
                                                    wrap_innovation=(2,), wrap_state=(2,)))
    b = B0(jnp.array([4.0, 4.0, 0.8, 0.1, -0.1, 6.0, 2.0]),
           jnp.diag(jnp.array([1e4, 1e4, (np.pi / 2) ** 2, 2.0, 2.0, 1e-6, 5.0])))
    x = np.array([1.5, 1.0, 5.76, 0.0, 0.0, 4.0, 1.0])
    rng = np.random.default_rng(4)
    for k in range(60):
        u = np.array([np.sin(0.3 * k), np.cos(0.2 * k)])
        for _ in range(20):
            x = x + 0.01 * f(x, u, np)
        y = h(x) + rng.normal(0, np.sqrt(np.diag(R)))
        b = cycle(b, jnp.asarray(u, jnp.float32), jnp.asarray(y, jnp.float32))
        P = np.asarray(b.cov)
        assert np.all(np.isfinite(P)) and np.all(np.isfinite(b.mean))
        np.testing.assert_array_equal(P, P.T)
        assert _corr_eigs(P).min() > 0, k
        assert 0 <= b.mean[2] < 2 * np.pi
    assert abs(float(b.mean[0]) - x[0]) < 1.0                     # and it tracks the state


def test_jit_and_vmap_over_a_batch_of_beliefs():
    rng = np.random.default_rng(5)
    Q, R = jnp.diag(jnp.array([0.0, 0.2, 0.0])), jnp.diag(jnp.array([0.05, 0.01]))
    h = lambda x: jnp.stack([x[0] + x[2], x[0]])

    def cycle(b, u, y):
        return F.cd_ekf_update(F.cd_ekf_predict(b, u, _pendulum, Q, 0.01, 10), y, h, R, wrap_innovation=(1,))

    means = jnp.asarray(rng.standard_normal((4, 3)), jnp.float32)
    covs = jnp.asarray(np.stack([_spd(rng, 3, 0.1) for _ in range(4)]), jnp.float32)
    us = jnp.asarray(rng.standard_normal((4, 1)), jnp.float32)
    ys = jnp.asarray(rng.standard_normal((4, 2)), jnp.float32)
    batch = jax.jit(jax.vmap(cycle))(B0(means, covs), us, ys)
    assert batch.mean.shape == (4, 3) and batch.cov.shape == (4, 3, 3)
    single = jax.jit(cycle)
    for i in range(4):
        one = single(B0(means[i], covs[i]), us[i], ys[i])
        np.testing.assert_allclose(batch.mean[i], one.mean, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(batch.cov[i], one.cov, rtol=1e-5, atol=1e-5)


def test_module_is_generic_and_small():
    text = (Path(F.__file__).parent / "cdekf.py").read_text()
    assert not re.search(r"manipulat|plate|pendulum|pedestrian|crossing|tracking|unicycle|RangeOnly|\btargets\b|"
                         r"friction|inertia|\bmass\b", text, re.I)
    assert len(text.splitlines()) < 110


def test_sample_update_equals_the_update_with_the_sampled_reading():
    belief = F.GaussianBelief(jnp.array([1.0, 2.0, 0.5]), jnp.array([[0.5, 0.1, 0.0], [0.1, 0.4, 0.05], [0.0, 0.05, 0.3]]))
    h = lambda x: jnp.array([jnp.hypot(x[0], x[1]), x[2] + 0.1 * x[0] ** 2])
    R = jnp.diag(jnp.array([0.05, 0.02]))
    z = jnp.array([0.7, -1.3])
    sampled, y = F.cd_ekf_sample_update(belief, z, h, R, wrap_state=(2,))
    direct = F.cd_ekf_update(belief, y, h, R, wrap_state=(2,))
    np.testing.assert_allclose(sampled.mean, direct.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sampled.cov, direct.cov, rtol=1e-5, atol=1e-6)
    H = jax.jacfwd(h)(belief.mean)  # the reading's distribution: N(h(µ), HΣHᵀ + R)
    np.testing.assert_allclose(y - h(belief.mean), jnp.linalg.cholesky(H @ belief.cov @ H.T + R) @ z, rtol=1e-5)
