"""A predictor with a known velocity distribution: i.i.d. Gaussian per-step velocities from the last position.

Model (per agent, step ``dt``): ``p_k = p_0 + dt · Σ_{i≤k} v_i``, ``v_i ~ N(mean_velocity, diag(velocity_var))``
i.i.d., from ``p_0`` = the last measurement; the history before it is not used. This is the exact model of an
agent whose true motion is drawn from it (e.g. a synthetic scene), so planners can be scored against truth.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from cagefree.config import Validated, param
from cagefree.predictors.constant_velocity import check_histories, check_num_samples


@functools.partial(jax.jit, static_argnames=("horizon", "num_samples"))
def _sample(key, histories, dt, mean, std, horizon: int, num_samples: int):
    p = histories.shape[0]
    v = mean + std * jax.random.normal(key, (p, num_samples, horizon, 2), histories.dtype)
    return histories[:, None, -1:, :] + dt * jnp.cumsum(v, axis=2)                  # (P, M, horizon, 2)


@dataclass(frozen=True)
class GaussianVelocityPredictor(Validated):
    """Samples of future positions under i.i.d. Gaussian velocities (module docstring).

    Settings: ``dt`` (s per step), ``horizon`` (steps), ``mean_velocity`` (m/s, per axis) and
    ``velocity_var`` ((m/s)², per axis). Same interface as ``ConstantVelocityPredictor``.
    """

    dt: float = param(0.4, gt=0)
    horizon: int = param(12, ge=1)
    mean_velocity: tuple[float, float] = param((0.0, 1.0), length=2)
    velocity_var: tuple[float, float] = param((0.01, 0.15), ge=0, length=2)

    def _check(self, histories) -> jnp.ndarray:
        return check_histories(histories, 1, "GaussianVelocityPredictor")

    def mean(self, histories) -> jnp.ndarray:
        """(P, H, 2) measured positions -> (P, horizon, 2) mean future positions."""
        h = self._check(histories)
        k = jnp.arange(1, self.horizon + 1, dtype=h.dtype)
        return h[:, -1, None, :] + self.dt * k[None, :, None] * jnp.asarray(self.mean_velocity, h.dtype)

    def sample(self, key: jax.Array, histories, num_samples: int) -> jnp.ndarray:
        """(P, H, 2) measured positions -> (P, num_samples, horizon, 2) sampled future positions."""
        num_samples = check_num_samples(num_samples)
        h = self._check(histories)
        mean = jnp.asarray(self.mean_velocity, h.dtype)
        std = jnp.sqrt(jnp.asarray(self.velocity_var, h.dtype))
        return _sample(key, h, self.dt, mean, std, self.horizon, num_samples)
