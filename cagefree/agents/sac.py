"""Sequential action control (SAC) core, shared by SACBP (thesis ch. 3) and RSSAC (ch. 4).

Given a nominal control schedule ``u_n(t)`` (T, m) on a grid of step ``dtc``, sampled adjoint trajectories
``ρ_j(t)`` (N, T, m) — the costate of the controlled part of the state, already multiplied by the control
matrix, ``H(x)ᵀρ`` — and sample weights ``w_j`` (N,) (uniform for SACBP, risk weights for RSSAC), SAC finds
the perturbation ``v`` applied over ``[τ − ε, τ)`` that most decreases the expected cost. For a running cost
``½uᵀC u`` and control-affine dynamics the mode insertion gradient of a perturbation with value v at τ is

    dJ/dε(τ, v) = ½vᵀCv + ρ̄(τ)ᵀv − (½u_nᵀCu_n + ρ̄(τ)ᵀu_n),  ρ̄ = Σ_j w_j ρ_j,

minimised over the box by ``v*(τ) = clip(−C⁻¹ρ̄(τ))`` (C diagonal) and over τ in the allowed window.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Perturbation(NamedTuple):
    value: jnp.ndarray      # (m,) v*
    tau_index: jnp.ndarray  # () grid index of τ: the perturbation covers indices [τ − ε_steps, τ)
    score: jnp.ndarray      # () dJ/dε at (τ, v*); < 0 means the insertion decreases the cost
    scores: jnp.ndarray     # (T,) dJ/dε(t, v*(t)) on the whole grid (inf outside the window)


def mode_insertion_gradient(rho_bar, v, u_nominal, control_cost_diag):
    """dJ/dε for perturbation values v (..., m) against the nominal u_n (..., m); shapes broadcast."""
    c = control_cost_diag
    return 0.5 * jnp.sum(c * v**2, -1) + jnp.sum(rho_bar * v, -1) - (0.5 * jnp.sum(c * u_nominal**2, -1)
                                                                       + jnp.sum(rho_bar * u_nominal, -1))


def optimal_perturbation(rho, weights, u_nominal, control_cost_diag, u_low, u_high, window) -> Perturbation:
    """SAC's perturbation: rho (N, T, m), weights (N,), u_nominal (T, m), control_cost_diag (m,),
    u_low/u_high (m,), window (T,) bool mask of the allowed τ indices."""
    rho_bar = jnp.einsum("n,ntm->tm", weights, rho)
    v = jnp.clip(-rho_bar / control_cost_diag, u_low, u_high)
    scores = mode_insertion_gradient(rho_bar, v, u_nominal, control_cost_diag)
    scores = jnp.where(window, scores, jnp.inf)
    k = jnp.argmin(scores)
    return Perturbation(v[k], k, scores[k], scores)


def insert(u_nominal, perturbation: Perturbation, eps_steps: int):
    """The schedule with v* on indices [τ − eps_steps, τ) when it lowers the cost (score < 0)."""
    idx = jnp.arange(u_nominal.shape[0])
    on = (idx >= perturbation.tau_index - eps_steps) & (idx < perturbation.tau_index) & (perturbation.score < 0)
    return jnp.where(on[:, None], perturbation.value, u_nominal)
