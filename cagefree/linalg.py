"""Dense Cholesky factorisation and solves without LAPACK calls (used by the iLQG solvers and the planners'
belief steps).

jaxlib's CPU LAPACK kernels are slow here and unsafe under vmap: a 32 × 32 Cholesky factorisation plus a solve
costs ~1.3 ms of CPU per call (the same work as XLA ops: ~0.1 ms; a 132 × 132 one ~13 ms against ~1 ms), and
their batched calls split the batch over XLA's intra-op thread pool and wait for it (seen to deadlock a
100-knot belief iLQG linearisation on two cores, every pool thread blocked in a batched triangular solve). So
for n <= ``UNROLL_MAX_DIM`` the factorisation and the solves are unrolled into elementwise JAX ops (fastest for
small n), and above it they are ``lax.fori_loop``s over columns / rows of vector ops (the graph does not grow
with n: the unrolled one grows as n³, at n = 40 minutes and ~9 GB to compile inside iLEQG).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

UNROLL_MAX_DIM = 12  # cho_factor/cho_solve unroll up to this size and call LAPACK above it


def cho_factor(A):
    """Cholesky factor of an SPD matrix A (n, n). Returns (L, ok); ok is False when A is not positive definite.

    Unrolled for n <= ``UNROLL_MAX_DIM``, a loop over columns above it (module docstring); not PD: L is
    finite garbage (the identity where a pivot was not positive) and ok False."""
    n = A.shape[-1]
    if n > UNROLL_MAX_DIM:
        return _cho_factor_loop(A)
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
        return _cho_solve_loop(L, B)
    y = []
    for i in range(n):  # forward substitution L y = B
        y.append((B[i] - sum((L[i, k] * y[k] for k in range(i)), jnp.zeros_like(B[0]))) / L[i, i])
    x = [None] * n
    for i in reversed(range(n)):  # back substitution Lᵀ x = y
        x[i] = (y[i] - sum((L[k, i] * x[k] for k in range(i + 1, n)), jnp.zeros_like(B[0]))) / L[i, i]
    return jnp.stack(x)


def _cho_factor_loop(A):
    """Right-looking Cholesky, one column per loop iteration: (L, ok)."""
    n = A.shape[-1]
    idx = jnp.arange(n)

    def column(j, carry):
        M, ok = carry
        d2 = M[j, j]
        d = jnp.sqrt(jnp.where(d2 > 0, d2, 1.0))
        below = jnp.where(idx > j, M[:, j] / d, 0.0)
        M = M - jnp.outer(below, below)                       # the trailing block (rows and columns > j)
        return M.at[:, j].set(jnp.where(idx == j, d, below)), ok & (d2 > 0)

    M, ok = jax.lax.fori_loop(0, n, column, (A, jnp.array(True)))
    L = jnp.tril(M)
    ok = ok & jnp.all(jnp.isfinite(L))
    return jnp.where(ok, L, jnp.eye(n, dtype=A.dtype)), ok


def _cho_solve_loop(L, B):
    """(L Lᵀ) X = B by forward then back substitution, one row per loop iteration."""
    n = L.shape[0]

    def forward(i, Y):  # rows >= i of Y are still 0, so L[i] @ Y sums over k < i
        return Y.at[i].set((B[i] - L[i] @ Y) / L[i, i])

    Y = jax.lax.fori_loop(0, n, forward, jnp.zeros_like(B))

    def back(r, X):  # rows <= i of X are still 0 and L[:i, i] is 0, so L[:, i] @ X sums over k > i
        i = n - 1 - r
        return X.at[i].set((Y[i] - L[:, i] @ X) / L[i, i])

    return jax.lax.fori_loop(0, n, back, jnp.zeros_like(Y))
