"""Unscented Kalman filter (Julier-Uhlmann sigma points, scaled with α, β, κ; Wan & van der Merwe 2000)."""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from cagefree.filters.gaussian import GaussianBelief, symmetrize


class UKFParams(NamedTuple):
    """Scaled sigma points: λ = α²(n + κ) − n. (α, β, κ) = (1, 0, λ) is Julier's basic κ-form."""

    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0


def sigma_points(belief: GaussianBelief, p: UKFParams):
    """2n+1 sigma points (2n+1, n) with mean weights and covariance weights (2n+1,)."""
    n = belief.mean.shape[-1]
    lam = p.alpha**2 * (n + p.kappa) - n
    L = jnp.linalg.cholesky(symmetrize((n + lam) * belief.cov))
    pts = jnp.concatenate([belief.mean[None], belief.mean + L.T, belief.mean - L.T], axis=0)
    wm = jnp.full(2 * n + 1, 0.5 / (n + lam)).at[0].set(lam / (n + lam))
    wc = wm.at[0].add(1 - p.alpha**2 + p.beta)
    return pts, wm, wc


def _moments(points, wm, wc):
    mean = wm @ points
    d = points - mean
    return mean, (wc[:, None] * d).T @ d, d


def ukf_predict(belief: GaussianBelief, u, f: Callable, Q, p: UKFParams = UKFParams()) -> GaussianBelief:
    """x⁺ = f(x, u) + w, w ~ N(0, Q), through the unscented transform."""
    pts, wm, wc = sigma_points(belief, p)
    mean, cov, _ = _moments(jax.vmap(lambda x: f(x, u))(pts), wm, wc)
    return GaussianBelief(mean, symmetrize(cov + Q))


def ukf_update(belief: GaussianBelief, y, h: Callable, R, p: UKFParams = UKFParams()) -> GaussianBelief:
    """y = h(x) + v, v ~ N(0, R); R may be a callable R(x), evaluated at the mean."""
    pts, wm, wc = sigma_points(belief, p)
    ys = jax.vmap(h)(pts)
    y_mean, S, dy = _moments(ys, wm, wc)
    S = symmetrize(S + (R(belief.mean) if callable(R) else R))
    dx = pts - belief.mean
    C = (wc[:, None] * dx).T @ dy                       # cross covariance (n, m)
    K = jnp.linalg.solve(S, C.T).T
    cov = belief.cov - K @ S @ K.T
    return GaussianBelief(belief.mean + K @ (y - y_mean), symmetrize(cov, 1e-12))


def ukf_update_augmented(belief: GaussianBelief, y, h: Callable, R, p: UKFParams = UKFParams()) -> GaussianBelief:
    """y = h(x, v), v ~ N(0, R) entering non-additively: sigma points on the augmented state [x; v] with
    covariance blkdiag(P, R); R may be a callable R(x) evaluated at the mean. Shapes: x (n,), v (r,), y (m,)."""
    n = belief.mean.shape[-1]
    R_ = R(belief.mean) if callable(R) else R
    r = R_.shape[-1]
    aug = GaussianBelief(jnp.concatenate([belief.mean, jnp.zeros(r, belief.mean.dtype)]),
                         jax.scipy.linalg.block_diag(belief.cov, R_))
    pts, wm, wc = sigma_points(aug, p)
    ys = jax.vmap(lambda z: h(z[:n], z[n:]))(pts)
    y_mean, S, dy = _moments(ys, wm, wc)
    dx = pts[:, :n] - belief.mean
    C = (wc[:, None] * dx).T @ dy
    K = jnp.linalg.solve(symmetrize(S), C.T).T
    cov = belief.cov - K @ C.T
    return GaussianBelief(belief.mean + K @ (y - y_mean), symmetrize(cov, 1e-12))
