"""The Gaussian belief pytree and its flat-vector form."""
from __future__ import annotations

from typing import NamedTuple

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
