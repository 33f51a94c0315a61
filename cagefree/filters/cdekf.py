"""Continuous-discrete extended Kalman filter: Euler prediction of ẋ = f(x, u) + w, discrete EKF updates.

The covariance is propagated in square-root form, Σ = L Lᵀ, L ← L + (A L + ½ Q L⁻ᵀ)·dt (the correct L⁻ᵀ, by
a triangular solve), re-triangularised each sub-step by QR (Mᵀ = QR, L ← Rᵀ). Why, measured on the stiff
2-D example ẋ = [[−1, 1], [0, −λ]] x + w, Q = diag(0.1, 1), Σ₀ = diag(1e-6, 1e4), dt = 0.01 s, 1 s:
Euler on the Lyapunov equation, Σ ← Σ + (AΣ + ΣAᵀ + Q)·dt, is indefinite after the first sub-step already
at λ·dt = 0.3 (min eigenvalue −2.5: the off-diagonal step outgrows the anisotropic diagonal), and after an
eigenvalue floor its 1 s covariance is 159 % off; the square-root step is a Gram matrix M Mᵀ, positive
definite by construction (measured up to λ·dt = 1.5; at 2.5 every explicit Euler scheme diverges), 1 % off
at λ·dt = 0.3 (first order in dt). Caveat: its O(dt²) term ¼ Q Σ⁻¹ Q dt² over-estimates a variance σ² far
below q·dt, by a factor q·dt/(4σ²) of q·dt per sub-step (conservative, never indefinite). The input
covariance must be positive definite (it is Cholesky-factored once per call).
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from cagefree.filters.gaussian import GaussianBelief, symmetrize
from cagefree.filters.kalman import _gain_update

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
    steps (static int) the number of sub-steps of the mean and of the square-root covariance, with
    A = ∂f/∂x (jax.jacfwd) at the current mean and u.
    """
    Q = jnp.asarray(Q, belief.cov.dtype)

    def step(_, carry):
        x, L = carry
        A = jax.jacfwd(f)(x, u)
        QLiT = jax.scipy.linalg.solve_triangular(L, Q, lower=True).T      # Q L⁻ᵀ = (L⁻¹ Q)ᵀ, Q symmetric
        M = L + (A @ L + 0.5 * QLiT) * dt
        return x + f(x, u) * dt, jnp.linalg.qr(M.T, mode="r").T             # M Mᵀ = Rᵀ R, Rᵀ lower

    L0 = jnp.linalg.cholesky(symmetrize(belief.cov))
    x, L = jax.lax.fori_loop(0, steps, step, (belief.mean, L0))
    return GaussianBelief(x, symmetrize(L @ L.T))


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
    out = _gain_update(belief, innovation, H, R(belief.mean) if callable(R) else R)
    if wrap_state:
        idx = jnp.asarray(wrap_state)
        out = out._replace(mean=out.mean.at[idx].set(wrap_to_2pi(out.mean[idx])))
    return out
