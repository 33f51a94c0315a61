"""Kalman filter (linear-Gaussian) and extended Kalman filter (first-order linearisation)."""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from cagefree.filters.gaussian import GaussianBelief, symmetrize


def kf_predict(belief: GaussianBelief, u, A, B, Q) -> GaussianBelief:
    """x⁺ = A x + B u + w, w ~ N(0, Q)."""
    mean = A @ belief.mean + B @ u
    return GaussianBelief(mean, symmetrize(A @ belief.cov @ A.T + Q))


def gain_update(belief: GaussianBelief, innovation, H, R, S_cholesky=None) -> GaussianBelief:
    """Joseph-form measurement update with observation Jacobian H (m, n) and noise R (m, m).

    ``S_cholesky``: the lower Cholesky factor (m, m) of the innovation covariance S = H P Hᵀ + R if the caller
    has it; the gain then comes from two triangular solves instead of an LU solve of S."""
    P = belief.cov
    if S_cholesky is None:
        K = jnp.linalg.solve(symmetrize(H @ P @ H.T + R), H @ P).T   # P Hᵀ S⁻¹ (S, P symmetric)
    else:
        K = jax.scipy.linalg.cho_solve((S_cholesky, True), H @ P).T
    I_KH = jnp.eye(P.shape[0], dtype=P.dtype) - K @ H
    cov = I_KH @ P @ I_KH.T + K @ R @ K.T
    return GaussianBelief(belief.mean + K @ innovation, symmetrize(cov))


def kf_update(belief: GaussianBelief, y, H, R) -> GaussianBelief:
    """y = H x + v, v ~ N(0, R)."""
    return gain_update(belief, y - H @ belief.mean, H, R)


def ekf_predict(belief: GaussianBelief, u, f: Callable, Q, jacobian: Callable | None = None) -> GaussianBelief:
    """x⁺ = f(x, u) + w, w ~ N(0, Q), linearised at the mean with F = ``jacobian(x, u)`` (n, n), the closed-form
    ∂f/∂x if given, else ``jax.jacfwd(f)``."""
    F = (jax.jacfwd(f) if jacobian is None else jacobian)(belief.mean, u)
    return GaussianBelief(f(belief.mean, u), symmetrize(F @ belief.cov @ F.T + Q))


def ekf_update(belief: GaussianBelief, y, h: Callable, R, jacobian: Callable | None = None) -> GaussianBelief:
    """y = h(x) + v, v ~ N(0, R); R may be a callable R(x), evaluated at the mean (state-dependent noise).
    H = ``jacobian(x)`` (m, n), the closed-form ∂h/∂x if given, else ``jax.jacfwd(h)``."""
    H = (jax.jacfwd(h) if jacobian is None else jacobian)(belief.mean)
    R_ = R(belief.mean) if callable(R) else R
    return gain_update(belief, y - h(belief.mean), H, R_)
