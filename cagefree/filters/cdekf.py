"""Continuous-discrete extended Kalman filter: Euler prediction of ẋ = f(x, u) + w, discrete EKF updates.

The covariance takes Euler steps of its linearised flow in product form, Σ ← (I + A dt) Σ (I + A dt)ᵀ + Q dt
(A = ∂f/∂x at the current mean): positive definite by construction whenever Σ is (a Gram matrix plus a PSD
term), first order in dt like the flow Σ̇ = AΣ + ΣAᵀ + Q, and two matrix products per sub-step, so that
planners can differentiate through thousands of sub-steps. Measured on the stiff 2-D example
ẋ = [[−1, 1], [0, −λ]] x + w, Q = diag(0.1, 1), Σ₀ = diag(1e-6, 1e4), dt = 0.01 s, 1 s: Euler on the
Lyapunov equation, Σ ← Σ + (AΣ + ΣAᵀ + Q)·dt, is indefinite after the first sub-step already at λ·dt = 0.3
(min eigenvalue −2.5: the off-diagonal step outgrows the anisotropic diagonal); the product form stays
positive definite (at 2.5 every explicit Euler scheme diverges). A square-root form (Σ = L Lᵀ,
L ← L + (A L + ½ Q L⁻ᵀ)·dt, re-triangularised by QR) is also PD but over-estimates variances far below q·dt
by a factor q·dt/(4σ²) and costs a QR and a triangular solve per sub-step (it made SACBP's compiled
gradient several times slower).
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from cagefree.filters.gaussian import GaussianBelief, symmetrize
from cagefree.filters.kalman import gain_update
from cagefree.linalg import cho_factor, cho_solve

TWO_PI = 2.0 * jnp.pi


def wrap_to_pi(angle):
    """Wrap angles to (−π, π]."""
    return jnp.pi - jnp.mod(jnp.pi - angle, TWO_PI)


def wrap_to_2pi(angle):
    """Wrap angles to [0, 2π) (a float32 round-up to 2π is mapped to 0)."""
    r = jnp.mod(angle, TWO_PI)
    return jnp.where(r >= TWO_PI, r - TWO_PI, r)


def cd_ekf_predict(belief: GaussianBelief, u, f: Callable, Q, dt: float, steps: int = 1) -> GaussianBelief:
    """Continuous-time prediction over steps·dt seconds of ẋ = f(x, u) + w, E[w wᵀ] = Q dt.

    belief: mean (n,), cov (n, n) SPD; u (k,) held over the interval; f(x (n,), u (k,)) -> (n,);
    Q (n, n) continuous-time spectral density, PSD, may be singular; dt (s) the Euler sub-step;
    steps (static int) the number of Euler sub-steps of the mean and of the covariance, with
    A = ∂f/∂x (jax.jacfwd) at the current mean and u.
    """
    Q = jnp.asarray(Q, belief.cov.dtype)
    eye = jnp.eye(belief.mean.shape[-1], dtype=belief.cov.dtype)

    def step(_, carry):
        x, P = carry
        F = eye + jax.jacfwd(f)(x, u) * dt
        return x + f(x, u) * dt, symmetrize(F @ P @ F.T + Q * dt)

    x, P = jax.lax.fori_loop(0, steps, step, (belief.mean, symmetrize(belief.cov)))
    return GaussianBelief(x, P)


def cd_ekf_update(belief: GaussianBelief, y, h: Callable, R, wrap_innovation: tuple[int, ...] = (),
                  wrap_state: tuple[int, ...] = ()) -> GaussianBelief:
    """Discrete measurement y = h(x) + v, v ~ N(0, R): Joseph-form EKF update, H = ∂h/∂x at the mean.

    belief: mean (n,), cov (n, n); y (m,); h(x (n,)) -> (m,) (a closure: capture the last control if the
    measurement depends on it); R (m, m) or a callable R(x) evaluated at the mean. Innovation components
    in ``wrap_innovation`` are wrapped to (−π, π], state components in ``wrap_state`` to [0, 2π) after
    (static tuples of indices).
    """
    H = jax.jacfwd(h)(belief.mean)
    innovation = jnp.asarray(y) - h(belief.mean)
    if wrap_innovation:
        idx = jnp.asarray(wrap_innovation)
        innovation = innovation.at[idx].set(wrap_to_pi(innovation[idx]))
    out = gain_update(belief, innovation, H, R(belief.mean) if callable(R) else R)
    if wrap_state:
        idx = jnp.asarray(wrap_state)
        out = out._replace(mean=out.mean.at[idx].set(wrap_to_2pi(out.mean[idx])))
    return out


def cd_ekf_sample_update(belief: GaussianBelief, z, h: Callable, R, wrap_state: tuple[int, ...] = (),
                         unrolled: bool = False):
    """The update with a reading drawn from the predictive N(h(µ), HΣHᵀ + R) by z ~ N(0, I) (m,), as a planner's
    generative model needs it: H and S are formed once, the innovation is chol(S)·z. Returns (belief, y).
    Equal to ``cd_ekf_update`` with that y (and no innovation wrapping: the draw is already the innovation).
    ``unrolled``: the Cholesky factor and solves of S by ``cagefree.linalg`` (no LAPACK call for m <= 12; the
    same factorisation), for planners that batch thousands of these (see ``cagefree.linalg``)."""
    P = belief.cov
    H = jax.jacfwd(h)(belief.mean)
    R_ = R(belief.mean) if callable(R) else R
    S = symmetrize(H @ P @ H.T + R_)
    if unrolled:
        chol = cho_factor(S)[0]
        K = cho_solve(chol, H @ P).T                                 # P Hᵀ S⁻¹
    else:
        chol = jnp.linalg.cholesky(S)
        K = jax.scipy.linalg.cho_solve((chol, True), H @ P).T          # P Hᵀ S⁻¹
    innovation = chol @ z
    I_KH = jnp.eye(P.shape[0], dtype=P.dtype) - K @ H
    out = GaussianBelief(belief.mean + K @ innovation, symmetrize(I_KH @ P @ I_KH.T + K @ R_ @ K.T))
    if wrap_state:
        idx = jnp.asarray(wrap_state)
        out = out._replace(mean=out.mean.at[idx].set(wrap_to_2pi(out.mean[idx])))
    return out, h(belief.mean) + innovation
