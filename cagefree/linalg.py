"""Small dense linear algebra without LAPACK calls (used by the iLQG solvers and the planners' belief steps).

For n <= ``UNROLL_MAX_DIM`` the Cholesky factorisation and solves are unrolled into elementwise JAX ops: fast for
small n and under vmap, and free of jaxlib's CPU LAPACK kernels, whose batched calls split the batch over XLA's
intra-op thread pool and wait for it (seen to deadlock a 100-knot belief iLQG linearisation on two cores, every
pool thread blocked in a batched triangular solve). Above it, LAPACK.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

UNROLL_MAX_DIM = 12  # cho_factor/cho_solve unroll up to this size and call LAPACK above it


def cho_factor(A):
    """Cholesky factor of an SPD matrix A (n, n). Returns (L, ok); ok is False when A is not positive definite.

    Unrolled for n <= ``UNROLL_MAX_DIM`` (no LAPACK call: fast for small n and under vmap); above it
    ``jnp.linalg.cholesky``, because the unrolled graph grows as n³ (at n = 40 it took minutes and ~9 GB to
    compile inside iLEQG)."""
    n = A.shape[-1]
    if n > UNROLL_MAX_DIM:
        L = jnp.linalg.cholesky(A)
        ok = jnp.all(jnp.isfinite(L))
        return jnp.where(ok, L, jnp.eye(n, dtype=A.dtype)), ok
    L = [[jnp.zeros((), A.dtype)] * n for _ in range(n)]
    ok = jnp.array(True)
    for j in range(n):
        d2 = A[j, j] - sum((L[j][k] ** 2 for k in range(j)), jnp.zeros((), A.dtype))
        ok = ok & (d2 > 0)
        d = jnp.sqrt(jnp.where(d2 > 0, d2, 1.0))
        L[j][j] = d
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), jnp.zeros((), A.dtype))) / d
    return jnp.stack([jnp.stack(row) for row in L]), ok


def cho_solve(L, B):
    """Solve (L Lᵀ) X = B for X; L (n, n) lower triangular from ``cho_factor``, B (n,) or (n, p)."""
    n = L.shape[0]
    if n > UNROLL_MAX_DIM:
        return jax.scipy.linalg.cho_solve((L, True), B)
    y = []
    for i in range(n):  # forward substitution L y = B
        y.append((B[i] - sum((L[i, k] * y[k] for k in range(i)), jnp.zeros_like(B[0]))) / L[i, i])
    x = [None] * n
    for i in reversed(range(n)):  # back substitution Lᵀ x = y
        x[i] = (y[i] - sum((L[k, i] * x[k] for k in range(i + 1, n)), jnp.zeros_like(B[0]))) / L[i, i]
    return jnp.stack(x)
