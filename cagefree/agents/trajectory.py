"""Trajectory utilities shared by the planners: rollouts and their costs (pure JAX)."""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp


def rollout(dynamics: Callable, x0, U, t0, dt, noise=None):
    """Open-loop rollout ``x_{k+1} = dynamics(x_k, u_k, t_k) + w_k``.

    x0 (n,), U (T, m), noise (T, n) or None (noiseless) -> X (T+1, n).
    """
    ts = t0 + dt * jnp.arange(U.shape[0])
    noise = jnp.zeros((U.shape[0], x0.shape[0]), x0.dtype) if noise is None else noise

    def step(x, inp):
        u, t, w = inp
        x_next = dynamics(x, u, t) + w
        return x_next, x_next

    _, xs = jax.lax.scan(step, x0, (U, ts, noise))
    return jnp.concatenate([x0[None], xs], axis=0)


def trajectory_cost(cost: Callable, terminal_cost: Callable, X, U, t0, dt):
    """J = Σ_k cost(x_k, u_k, t_k) + terminal_cost(x_T, t_T) for X (T+1, n), U (T, m)."""
    T = U.shape[0]
    ts = t0 + dt * jnp.arange(T)
    return jnp.sum(jax.vmap(cost)(X[:-1], U, ts)) + terminal_cost(X[-1], t0 + dt * T)
