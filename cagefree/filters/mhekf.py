"""Multi-hypothesis extended Kalman filter (thesis Algorithm 2.1), pure JAX and jit-able.

The state is uncertain and so is the class of its dynamics: hypothesis h in {0, ..., H-1} carries a Gaussian
belief N(mean[h], cov[h]) over the state and a log weight log p(h | y_1..y_t).  Each hypothesis is an
ordinary EKF (``ekf_predict`` and the Joseph-form ``gain_update`` of :mod:`cagefree.filters.kalman`, vmapped
over hypotheses); the measurement update, linearised once per hypothesis, also scores it by its predictive likelihood
N(y; g(mean_h), G cov_h Gᵀ + R) and renormalises the weights in log space. After a very informative
measurement the Joseph form's float32 round-off can leave a covariance with a (tiny) negative eigenvalue:
``keep_positive_definite`` floors those, so every covariance stays positive definite.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from cagefree.filters.gaussian import GaussianBelief, keep_positive_definite, symmetrize
from cagefree.filters.kalman import ekf_predict, gain_update


class MultiHypothesisBelief(NamedTuple):
    log_weights: jnp.ndarray  # (H,), normalised: logsumexp(log_weights) == 0
    mean: jnp.ndarray         # (H, n)
    cov: jnp.ndarray          # (H, n, n)


def init_belief(mean, cov, log_weights=None) -> MultiHypothesisBelief:
    """A belief from per-hypothesis means (H, n) and covariances (H, n, n); uniform weights by default."""
    mean = jnp.asarray(mean)
    cov = jnp.asarray(cov, dtype=mean.dtype)
    num = mean.shape[0]
    if log_weights is None:
        log_weights = jnp.full((num,), -jnp.log(num), dtype=mean.dtype)
    return MultiHypothesisBelief(normalize_log_weights(jnp.asarray(log_weights, dtype=mean.dtype)), mean, cov)


def normalize_log_weights(log_weights: jnp.ndarray) -> jnp.ndarray:
    """Subtract the logsumexp; non-finite entries are floored to a very negative finite value first so the
    result stays finite and normalised even when a hypothesis has (numerically) zero likelihood."""
    floor = jnp.asarray(jnp.finfo(log_weights.dtype).min / 4, log_weights.dtype)
    log_weights = jnp.where(jnp.isnan(log_weights), floor, jnp.maximum(log_weights, floor))
    return log_weights - logsumexp(log_weights)


def _per_hypothesis(value, num: int, matrix_ndim: int = 2):
    """Broadcast a shared (…) noise matrix to (H, …) unless it is already per hypothesis."""
    value = jnp.asarray(value)
    return value if value.ndim == matrix_ndim + 1 else jnp.broadcast_to(value, (num,) + value.shape)


def mhekf_predict(belief: MultiHypothesisBelief, f: Callable, Q, u,
                  jacobian: Callable | None = None) -> MultiHypothesisBelief:
    """Hypothesis h propagates with x⁺ = f(x, u, h) + w, w ~ N(0, Q) (Q shared (n, n) or per hypothesis
    (H, n, n)), linearised at its mean; weights are unchanged (the class does not switch).

    ``jacobian(x, u, h)`` -> F (n, n), the closed-form ∂f/∂x, saves ``jax.jacfwd(f)`` (the default)."""
    num = belief.mean.shape[0]
    Qs = _per_hypothesis(Q, num)

    def one(mean, cov, Qh, h):
        jac = None if jacobian is None else (lambda x, u_: jacobian(x, u_, h))
        out = ekf_predict(GaussianBelief(mean, cov), u, lambda x, u_: f(x, u_, h), Qh, jac)
        return out.mean, out.cov

    mean, cov = jax.vmap(one)(belief.mean, belief.cov, Qs, jnp.arange(num))
    return MultiHypothesisBelief(belief.log_weights, mean, cov)


def _log_predictive(L, innovation):
    """log N(innovation; 0, S) from the lower Cholesky factor L of S."""
    r = jax.scipy.linalg.solve_triangular(L, innovation, lower=True)
    m = innovation.shape[-1]
    return -0.5 * (r @ r) - jnp.sum(jnp.log(jnp.diagonal(L))) - 0.5 * m * jnp.log(2 * jnp.pi)


def mhekf_update(belief: MultiHypothesisBelief, g: Callable, R, y, visible=True,
                 jacobian: Callable | None = None) -> MultiHypothesisBelief:
    """Per-hypothesis EKF update with y = g(x) + v, v ~ N(0, R) (R may be callable R(x), evaluated at each
    hypothesis' mean), and log w_h += log N(y; g(mean_h), G cov_h Gᵀ + R), then normalised.

    ``visible`` may be a traced bool: when False nothing changes (means, covariances and weights).
    ``jacobian(x)`` -> G (m, n), the closed-form ∂g/∂x, saves ``jax.jacfwd(g)`` (the default)."""
    y = jnp.asarray(y, dtype=belief.mean.dtype)
    jac = jax.jacfwd(g) if jacobian is None else jacobian

    def one(mean, cov):
        R_ = R(mean) if callable(R) else jnp.asarray(R, dtype=mean.dtype)
        G, innovation = jac(mean), y - g(mean)
        L = jnp.linalg.cholesky(symmetrize(G @ cov @ G.T + R_))   # S = G cov Gᵀ + R = L Lᵀ
        out = gain_update(GaussianBelief(mean, cov), innovation, G, R_, L)
        return out.mean, out.cov, _log_predictive(L, innovation)

    mean, cov, loglik = jax.vmap(one)(belief.mean, belief.cov)
    # a hypothesis whose update broke down numerically (non-finite) keeps its prediction and the least
    # likelihood of the others (or 0 if all broke down), so one failure never turns the belief into NaN
    ok = jnp.isfinite(loglik) & jnp.all(jnp.isfinite(mean), -1) & jnp.all(jnp.isfinite(cov), (-2, -1))
    mean = jnp.where(ok[:, None], mean, belief.mean)
    cov = keep_positive_definite(jnp.where(ok[:, None, None], cov, belief.cov))
    loglik = jnp.where(ok, loglik, jnp.min(jnp.where(ok, loglik, jnp.inf), initial=0.0))
    updated = MultiHypothesisBelief(normalize_log_weights(belief.log_weights + loglik), mean, cov)
    visible = jnp.asarray(visible, dtype=bool)
    return jax.tree.map(lambda new, old: jnp.where(visible, new, old), updated, belief)


def class_probabilities(belief: MultiHypothesisBelief) -> jnp.ndarray:
    """p(h | y_1..y_t), shape (H,), summing to one."""
    return jax.nn.softmax(belief.log_weights)


def entropy(belief: MultiHypothesisBelief) -> jnp.ndarray:
    """Shannon entropy (nats) of the class probabilities."""
    logp = jax.nn.log_softmax(belief.log_weights)
    return -jnp.sum(jnp.where(logp > -jnp.inf, jnp.exp(logp) * logp, 0.0))
