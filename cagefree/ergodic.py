"""The Fourier-basis ergodic metric and a box-constrained trajectory optimiser for it (pure, jit-able JAX).

Ergodic coverage (Mathew & Mezić 2011, "spectral multiscale coverage"; Miller & Murphey 2013, ergodic
trajectory optimisation): a trajectory x(t), t ∈ [0, T], in a rectangle [low, high] ⊂ Rᵈ is ergodic with
respect to a density φ when the time it spends in every region is proportional to φ's mass there. The
mismatch is measured in a cosine basis. With the normalised coordinates s = (x − low) / (high − low) ∈ [0, 1]ᵈ
and wave numbers k ∈ {0, …, K − 1}ᵈ,

    F_k(x) = Π_i cos(k_i π s_i) / h_k,   h_k² = ∫_[0,1]ᵈ Π_i cos²(k_i π s_i) ds = Π_i (1 if k_i = 0 else ½),

an orthonormal basis of L²([0, 1]ᵈ) whose members have zero normal derivative on the boundary. The density's
coefficients are φ_k = ∫ φ(s) F_k ds for φ normalised to ∫ φ ds = 1 (so φ_0 = 1), the trajectory's are its
time averages c_k = (1/T) ∫ F_k(x(t)) dt (c_0 = 1 inside the domain), and the ergodic metric is

    E = Σ_k Λ_k (c_k − φ_k)²,   Λ_k = (1 + ‖k‖²)^(−(d+1)/2),

a Sobolev norm of negative order of the difference of the two distributions (it stays finite for a curve,
whose time-average distribution is singular, and weights large scales most). Everything here is in the
normalised coordinates, so E does not change with the physical size of the domain.

Discretisation: a trajectory is its samples x_1 … x_N (``trajectory_coefficients``: the mean of F_k over them);
a density is its values at the centres of a regular grid of cells (``grid_points``, ``density_coefficients``:
the midpoint rule, which is exact for the products of cosines with k_i < 2·cells, so a uniform density on a
grid of at least K cells per axis has φ_k = 0 for every k ≠ 0 to rounding).

``projected_gradient`` minimises any smooth function of a control sequence over a box (the spectral projected
gradient method of Birgin, Martínez & Raydan 2000, monotone Armijo line search) in a bounded number of
iterations; ``cagefree.agents.ergodic`` plans with it.
"""
from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Array = Any


def wave_numbers(basis_size: int, dim: int) -> np.ndarray:
    """Every k ∈ {0, …, basis_size − 1}^dim, (basis_size^dim, dim) int, k = 0 first, the last axis fastest."""
    if basis_size < 1 or dim < 1:
        raise ValueError(f"wave_numbers needs basis_size >= 1 and dim >= 1, got {basis_size}, {dim}")
    return np.array(list(itertools.product(range(basis_size), repeat=dim)), dtype=np.int64).reshape(-1, dim)


def basis_norms(ks: np.ndarray) -> np.ndarray:
    """h_k = Π_i (1 if k_i = 0 else 1/√2) of each k (M, d) -> (M,)."""
    return np.prod(np.where(np.asarray(ks) == 0, 1.0, np.sqrt(0.5)), axis=-1)


def sobolev_weights(ks: np.ndarray) -> np.ndarray:
    """Λ_k = (1 + ‖k‖²)^(−(d+1)/2) of each k (M, d) -> (M,)."""
    ks = np.asarray(ks, np.float64)
    return (1.0 + np.sum(ks**2, axis=-1)) ** (-(ks.shape[-1] + 1) / 2.0)


def normalise(points: Array, low: Array, high: Array) -> Array:
    """s = (x − low) / (high − low) of points (..., d)."""
    low, high = jnp.asarray(low), jnp.asarray(high)
    return (points - low) / (high - low)


def basis(points: Array, low: Array, high: Array, ks: np.ndarray) -> Array:
    """F_k at each point: points (..., d) -> (..., M)."""
    s = normalise(points, low, high)
    norms = jnp.asarray(basis_norms(ks), s.dtype)
    cosines = jnp.cos(jnp.pi * s[..., None, :] * jnp.asarray(ks, s.dtype))          # (..., M, d)
    return jnp.prod(cosines, axis=-1) / norms


def trajectory_coefficients(positions: Array, low: Array, high: Array, ks: np.ndarray) -> Array:
    """c_k of a sampled trajectory: the mean of F_k over the samples (N, d) -> (M,)."""
    return jnp.mean(basis(positions, low, high, ks), axis=0)


def grid_points(low: Array, high: Array, cells: int) -> np.ndarray:
    """Centres of a regular grid of ``cells`` cells per axis over [low, high], (cells^d, d), the last axis
    fastest."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    axes = [lo + (np.arange(cells) + 0.5) * (hi - lo) / cells for lo, hi in zip(low, high)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))


def density_coefficients(values: Array, grid_basis: Array) -> Array:
    """φ_k of a density given by its non-negative values at the grid centres (P,) and the basis there
    (P, M) (``basis(grid_points(...), ...)``): the midpoint rule of ∫ φ F_k ds with φ normalised to unit mass
    on the grid. A density that is zero everywhere (or not finite) is taken as uniform."""
    values = jnp.maximum(values, 0.0)
    total = jnp.sum(values)
    ok = jnp.isfinite(total) & (total > 0)
    weights = jnp.where(ok, values / jnp.where(ok, total, 1.0), 1.0 / values.shape[0])
    return weights @ grid_basis


def ergodic_metric(c: Array, phi: Array, weights: Array) -> Array:
    """E = Σ_k Λ_k (c_k − φ_k)²."""
    return jnp.sum(weights * (c - phi) ** 2)


class SolveResult(NamedTuple):
    U: Array            # the best iterate (shape of U0)
    value: Array        # () its objective
    initial_value: Array  # () objective of the projected initial guess
    iterations: Array   # () int, iterations run
    stationarity: Array  # () max |P(U − ∇f) − U|: 0 at a stationary point of the box-constrained problem


def projected_gradient(fun: Callable[[Array], Array], U0: Array, low: Array, high: Array, iterations: int,
                       backtracks: int = 20, tolerance: float = 1e-6, armijo: float = 1e-4,
                       step_bounds: tuple[float, float] = (1e-10, 1e10)) -> SolveResult:
    """Minimise ``fun`` over the box low ≤ U ≤ high (broadcast against U0) by spectral projected gradient:
    direction d = P(U − α∇f) − U with the Barzilai–Borwein step α = sᵀs / sᵀy (clipped to ``step_bounds``),
    then halving λ from 1 until the Armijo condition f(U + λd) ≤ f(U) + ``armijo``·λ∇fᵀd holds (at most
    ``backtracks`` halvings; a step that still fails it is not taken and the solve stops). Stops after
    ``iterations`` iterations or when the stationarity measure max|P(U − ∇f) − U| ≤ ``tolerance``. Every
    iterate is feasible and f never increases. Jit-able (``iterations`` and ``backtracks`` bound
    while loops, so they may be traced values)."""
    low = jnp.broadcast_to(jnp.asarray(low, U0.dtype), U0.shape)
    high = jnp.broadcast_to(jnp.asarray(high, U0.dtype), U0.shape)
    project = lambda U: jnp.clip(U, low, high)
    value_and_grad = jax.value_and_grad(fun)
    U = project(U0)
    f, g = value_and_grad(U)

    def measure(U, g):
        return jnp.max(jnp.abs(project(U - g) - U))

    alpha0 = 1.0 / jnp.maximum(measure(U, g), 1e-12)
    alpha0 = jnp.clip(alpha0, *step_bounds)

    def cond(carry):
        i, _, _, _, _, stat, stalled = carry
        return (i < iterations) & (stat > tolerance) & ~stalled

    def body(carry):
        i, U, f, g, alpha, _, _ = carry
        d = project(U - alpha * g) - U
        slope = jnp.vdot(g, d)

        def search_cond(state):
            k, lam, f_new = state
            return (k < backtracks) & ~(f_new <= f + armijo * lam * slope)

        def search_body(state):
            k, lam, _ = state
            lam = 0.5 * lam
            return k + 1, lam, fun(U + lam * d)

        _, lam, f_new = jax.lax.while_loop(search_cond, search_body, (0, jnp.ones((), U.dtype), fun(U + d)))
        accept = jnp.isfinite(f_new) & (f_new <= f + armijo * lam * slope) & (slope < 0)
        U_new = jnp.where(accept, U + lam * d, U)
        f_new, g_new = value_and_grad(U_new)
        s, y = U_new - U, g_new - g
        sy = jnp.vdot(s, y)
        alpha_new = jnp.where(sy > 0, jnp.vdot(s, s) / jnp.where(sy > 0, sy, 1.0), step_bounds[1])
        alpha_new = jnp.clip(alpha_new, *step_bounds)
        return i + 1, U_new, f_new, g_new, alpha_new, measure(U_new, g_new), ~accept

    init = (jnp.zeros((), jnp.int32), U, f, g, alpha0, measure(U, g), jnp.zeros((), bool))
    i, U, f_end, g, _, stat, _ = jax.lax.while_loop(cond, body, init)
    return SolveResult(U, f_end, f, i, stat)
