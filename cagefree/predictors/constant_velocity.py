"""A linear-Gaussian constant-velocity predictor: pure JAX, batched over agents and samples.

Model (per agent, per axis, step ``dt``): the velocity ``v0`` is estimated from the last measurements; the
future velocity is a Gaussian random walk ``v_k = v_{k-1} + noise · ε_k`` (ε_k ~ N(0, 1) i.i.d., k = 1..horizon),
i.e. white acceleration of std ``noise / dt``, and ``p_k = p_{k-1} + dt · v_k`` from ``p_0`` = the last
measurement. Hence the mean is ``p_0 + k·dt·v0`` and the deviation from it at step k has per-axis variance
``(dt · noise)² · k(k+1)(2k+1)/6``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from cagefree.config import Validated, param


def _step(histories: jnp.ndarray, fit_steps: int) -> jnp.ndarray:
    """(P, H, 2) positions -> (P, 2) displacement per step (velocity · dt): the least-squares slope over the
    last ``fit_steps`` samples (for 2, the last difference; kept in position units so that a straight,
    evenly sampled track is extrapolated without rounding from dividing and multiplying by dt)."""
    h = histories[:, -fit_steps:]
    if fit_steps == 2:
        return h[:, 1] - h[:, 0]
    t = jnp.arange(fit_steps, dtype=h.dtype) - (fit_steps - 1) / 2.0      # centred sample times (steps)
    return jnp.einsum("t,ptd->pd", t, h - h.mean(1, keepdims=True)) / jnp.sum(t * t)


def check_histories(histories, min_steps: int, who: str) -> jnp.ndarray:
    """Histories as a float JAX array (P, H, 2) with H >= ``min_steps``; ValueError naming ``who`` otherwise."""
    histories = jnp.asarray(histories)
    if not jnp.issubdtype(histories.dtype, jnp.floating):
        histories = histories.astype(jnp.float32)
    if histories.ndim != 3 or histories.shape[-1] != 2:
        raise ValueError(f"histories must have shape (P, H, 2) (agents, measurements, xy), got {histories.shape}")
    if histories.shape[1] < min_steps:
        raise ValueError(f"histories have H={histories.shape[1]} measurements; {who} needs H >= {min_steps}")
    return histories


def check_num_samples(num_samples) -> int:
    """``num_samples`` as an int >= 1; ValueError showing the bad value otherwise."""
    if isinstance(num_samples, bool) or int(num_samples) != num_samples or num_samples < 1:
        raise ValueError(f"num_samples={num_samples!r} is invalid: expected an integer >= 1")
    return int(num_samples)


@functools.partial(jax.jit, static_argnames=("horizon", "fit_steps"))
def _mean(histories, horizon: int, fit_steps: int):
    d = _step(histories, fit_steps)
    k = jnp.arange(1, horizon + 1, dtype=histories.dtype)
    return histories[:, -1, None, :] + k[None, :, None] * d[:, None, :]               # (P, horizon, 2)


@functools.partial(jax.jit, static_argnames=("horizon", "fit_steps", "num_samples"))
def _sample(key, histories, dt, noise, horizon: int, fit_steps: int, num_samples: int):
    p = histories.shape[0]
    d0 = _step(histories, fit_steps)
    eps = jax.random.normal(key, (p, num_samples, horizon, 2), histories.dtype)
    d = d0[:, None, None, :] + (dt * noise) * jnp.cumsum(eps, axis=2)                # (P, M, horizon, 2)
    return histories[:, None, -1:, :] + jnp.cumsum(d, axis=2)


@functools.partial(jax.jit, static_argnames=("horizon", "fit_steps"))
def _log_prob(histories, futures, dt, noise, horizon: int, fit_steps: int):
    e = futures - _mean(histories, horizon, fit_steps)                                # (P, horizon, 2)
    first = jnp.diff(e, axis=1, prepend=jnp.zeros_like(e[:, :1]))
    z = jnp.diff(first, axis=1, prepend=jnp.zeros_like(e[:, :1])) / (dt * noise)     # the ε_k, i.i.d. N(0, 1)
    return -0.5 * jnp.sum(z * z + jnp.log(2 * jnp.pi), axis=(1, 2)) - 2 * horizon * jnp.log(dt * noise)


@dataclass(frozen=True)
class ConstantVelocityPredictor(Validated):
    """Samples of future positions under constant velocity plus a velocity random walk (module docstring).

    Settings (validated on construction):
        dt: time step of the histories and the predictions, s (0.4 s in ETH/UCY).
        horizon: number of predicted steps (12 = 4.8 s at 0.4 s).
        noise: per-step std of the velocity random walk, m/s per step, per axis. The default 0.1 m/s
            gives a 1-σ spread of about 1.0 m per axis at step 12 (0.4 s steps); it had the best best-of-20
            ADE/FDE among 0.05, 0.1, 0.15, 0.2, 0.3 on the ETH/UCY val splits (never the test files).
            0 gives the deterministic prediction.
        fit_steps: number of last measurements the velocity is fitted to (least squares); 2 = the last
            difference.

    Positions are in metres (any consistent unit works; ``noise`` is then that unit per s per step).
    Both methods are jit-compiled (shapes, ``horizon``, ``fit_steps`` and ``num_samples`` are static).
    """

    dt: float = param(0.4, gt=0)
    horizon: int = param(12, ge=1)
    noise: float = param(0.1, ge=0)
    fit_steps: int = param(2, ge=2)

    def _check(self, histories) -> jnp.ndarray:
        return check_histories(histories, self.fit_steps, f"ConstantVelocityPredictor.fit_steps={self.fit_steps}")

    def mean(self, histories) -> jnp.ndarray:
        """(P, H, 2) measured positions (last = most recent) -> (P, horizon, 2) mean future positions."""
        return _mean(self._check(histories), self.horizon, self.fit_steps)

    def sample(self, key: jax.Array, histories, num_samples: int) -> jnp.ndarray:
        """(P, H, 2) measured positions -> (P, num_samples, horizon, 2) sampled future positions.

        Deterministic given ``key``; the same key and inputs give the same samples.
        """
        return _sample(key, self._check(histories), self.dt, self.noise, self.horizon, self.fit_steps,
                       check_num_samples(num_samples))

    def log_prob(self, histories, futures) -> jnp.ndarray:
        """log-density (nats) of true futures (P, horizon, 2) given histories (P, H, 2) -> (P,): the model is
        Gaussian, and the second differences of the deviation from the mean are its i.i.d. N(0, (dt·noise)²)
        draws. ValueError for ``noise = 0`` (no density)."""
        if self.noise == 0:
            raise ValueError("ConstantVelocityPredictor(noise=0) is deterministic: it has no density")
        h = self._check(histories)
        futures = jnp.asarray(futures, h.dtype)
        if futures.shape != (h.shape[0], self.horizon, 2):
            raise ValueError(f"futures must have shape (P, horizon, 2) = {(h.shape[0], self.horizon, 2)}, "
                             f"got {futures.shape}")
        return _log_prob(h, futures, self.dt, self.noise, self.horizon, self.fit_steps)
