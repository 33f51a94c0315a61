"""The Gaussian belief pytree and its flat-vector form."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class GaussianBelief(NamedTuple):
    mean: jnp.ndarray  # (..., n)
    cov: jnp.ndarray   # (..., n, n), symmetric positive definite


def flat_size(n: int) -> int:
    """Length of a flattened n-dimensional belief: n + n(n+1)/2."""
    return n + n * (n + 1) // 2


def flatten(belief: GaussianBelief) -> jnp.ndarray:
    """(..., n), (..., n, n) -> (..., n + n(n+1)/2): mean, then the covariance's upper triangle row by row."""
    n = belief.mean.shape[-1]
    iu = np.triu_indices(n)
    return jnp.concatenate([belief.mean, belief.cov[..., iu[0], iu[1]]], axis=-1)


def unflatten(vector, n: int) -> GaussianBelief:
    """Inverse of ``flatten`` for an n-dimensional belief; a NumPy input gives NumPy leaves (no JAX dispatch:
    what an agent's ``act`` wants), anything else JAX arrays."""
    xp = np if isinstance(vector, np.ndarray) else jnp
    vector = xp.asarray(vector)
    if vector.shape[-1] != flat_size(n):
        raise ValueError(f"a flattened {n}-dimensional belief has length {flat_size(n)}, got {vector.shape[-1]}")
    iu = np.triu_indices(n)
    upper = np.zeros((n, n), np.int64)
    upper[iu] = np.arange(iu[0].size)
    index = np.where(np.arange(n)[:, None] <= np.arange(n)[None, :], upper, upper.T)  # (i, j) -> triangle entry
    cov = vector[..., n:][..., index]
    return GaussianBelief(vector[..., :n], cov)


def symmetrize(cov: jnp.ndarray, jitter: float = 0.0) -> jnp.ndarray:
    """(P + Pᵀ)/2 + jitter·I: keeps round-off from breaking symmetry or definiteness."""
    n = cov.shape[-1]
    return 0.5 * (cov + jnp.swapaxes(cov, -1, -2)) + jitter * jnp.eye(n, dtype=cov.dtype)


PD_RELATIVE_FLOOR = 1e-6  # smallest eigenvalue kept, relative to the largest (about 10 float32 epsilons)


def keep_positive_definite(cov: jnp.ndarray, rel_floor: float = PD_RELATIVE_FLOOR) -> jnp.ndarray:
    """Covariances (..., n, n) returned bit for bit where every eigenvalue is at least ``rel_floor`` times the
    largest; otherwise (round-off of a nearly singular update, e.g. a float32 Joseph update after a very
    informative measurement) the offending matrices get their eigenvalues floored at 10 × ``rel_floor`` times
    the largest (a margin over the round-off of the recomposition), so every covariance a filter hands on is
    positive definite. jit-able; the repair runs only when some matrix needs it."""
    eig = jnp.linalg.eigvalsh(cov)
    scale = jnp.max(jnp.abs(eig), axis=-1)
    ok = eig[..., 0] >= rel_floor * scale

    def repair(c):
        lam, V = jnp.linalg.eigh(c)
        lam = jnp.maximum(lam, 10 * rel_floor * scale[..., None])
        fixed = symmetrize((V * lam[..., None, :]) @ jnp.swapaxes(V, -1, -2))
        return jnp.where(ok[..., None, None], c, fixed)

    return jax.lax.cond(jnp.all(ok), lambda c: c, repair, cov)
