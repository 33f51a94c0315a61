"""Unicycle robot vs road-crossing pedestrian (thesis chapter 5): dynamics, cost, noise.

Joint state ``x = (rx, ry, v, heading, px, py)`` (m, m, m/s, rad, m, m); control ``u = (a, b)``
(acceleration m/s², turn rate rad/s). Euler steps of ``dt`` with additive noise ``w``.

The planners' model says ``w ~ N(0, W)``. The truth differs for the pedestrian's two components:
a "hurry or hesitate" mixture ``½ N((0, +c), σ²I) + ½ N((0, −c), σ²I)`` with ``σ² = W_pedestrian``
and ``c`` solved so that the KL divergence KL(true || model) of the noise sequence over the planning
horizon (``kl_horizon`` = 20 steps) equals ``kl``. ``kl = 0`` makes truth = model.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.config import Validated, param

@dataclass(frozen=True)
class PedestrianCrossingParams(Validated):
    """Scenario settings; defaults are the thesis' values or the spec's documented choices."""

    # Ranges: positions within ±1e4 m, speeds ±100 m/s, weights <= 1e6, variances <= 1e4 (per s). With
    # collision_offset >= 0.1 and collision_power <= 20 the collision cost stays below 1e6·0.1^-20 = 1e26 and
    # its derivatives finite in float32.
    dt: float = param(0.1, gt=0, le=10)                 # s, Euler step
    max_steps: int = param(80, ge=1, le=10**6)          # episode length (8 s), then truncated
    kl: float = param(32.02, ge=0, le=1e3)              # nats, KL(true || model) of the noise over kl_horizon steps
    kl_horizon: int = param(20, ge=1, le=10**4)         # N + 1 noise steps the KL bound refers to
    terminate_on_collision: bool = False
    action_low: tuple[float, float] = param((-3.0, -2.0), ge=-1e3, le=1e3)  # (m/s², rad/s)
    action_high: tuple[float, float] = param((3.0, 2.0), ge=-1e3, le=1e3)
    robot_start: tuple[float, float, float, float] = param((0.0, 0.0, 1.0, 0.0), ge=-1e4, le=1e4)  # rx, ry, v, heading
    pedestrian_start_low: tuple[float, float] = param((3.5, -4.5), ge=-1e4, le=1e4)  # px0, py0 ~ U[low, high]
    pedestrian_start_high: tuple[float, float] = param((4.5, -3.5), ge=-1e4, le=1e4)
    pedestrian_velocity: tuple[float, float] = param((0.0, 1.0), ge=-100, le=100)   # m/s, nominal
    reference_speed: float = param(1.0, ge=-100, le=100)                            # m/s, r(t) = (speed·t, 0)
    noise_variance: tuple[float, ...] = param((1e-10, 1e-10, 1e-3, 1e-4, 2e-2, 2e-2), gt=0, le=1e4,
                                              length=6)  # W / dt
    tracking_weights: tuple[float, float, float, float] = param((1.0, 1.0, 1.0, 1.0), ge=0, le=1e6)  # Q, (ex, ey, ev, eθ)
    control_weights: tuple[float, float] = param((0.1, 0.1), gt=0, le=1e6)                   # R on (a, b)
    collision_weight: float = param(10.0, ge=0, le=1e6)  # c_coll = weight / (scale·dist + offset)^power (eq. 5.34)
    collision_scale: float = param(0.2, gt=0, le=100)   # 1/m
    collision_offset: float = param(0.9, ge=0.1, le=100)
    collision_power: float = param(10.0, gt=0, le=20)
    radius: float = param(0.25, gt=0, le=100)            # m, both agents are discs

    def check(self) -> None:
        if any(lo >= hi for lo, hi in zip(self.action_low, self.action_high)):
            raise ValueError(f"action_low {self.action_low} must be below action_high {self.action_high} "
                             f"component-wise")
        if any(lo > hi for lo, hi in zip(self.pedestrian_start_low, self.pedestrian_start_high)):
            raise ValueError(f"pedestrian_start_low {self.pedestrian_start_low} must not exceed "
                             f"pedestrian_start_high {self.pedestrian_start_high}")

    @property
    def noise_cov_diag(self) -> np.ndarray:
        """Diagonal of the model noise covariance W (per step), shape (6,)."""
        return np.asarray(self.noise_variance, dtype=np.float64) * self.dt


# ----------------------------------------------------------------------------------------------
# Dynamics and cost: pure functions of arrays, ``xp`` = jax.numpy (planners) or numpy (env).
# ----------------------------------------------------------------------------------------------

def _unstack(x, xp):
    """Split the last axis into a tuple of arrays (NumPy scalars for a single state: fast)."""
    return tuple(xp.moveaxis(x, -1, 0))


def dynamics(x, u, params: PedestrianCrossingParams, xp: Any = jnp):
    """Noiseless Euler step f(x, u): x (..., 6), u (..., 2) -> (..., 6)."""
    dt = params.dt
    rx, ry, v, th, px, py = _unstack(x, xp)
    a, b = _unstack(u, xp)
    vx, vy = params.pedestrian_velocity
    return xp.stack([rx + v * xp.cos(th) * dt, ry + v * xp.sin(th) * dt, v + a * dt,
                     th + b * dt, px + vx * dt, py + vy * dt], axis=-1)


def reference(t, params: PedestrianCrossingParams):
    """Target robot state (rx, ry, v, heading) at time t (s): (speed·t, 0, speed, 0); any array namespace."""
    s = params.reference_speed
    return s * t, 0.0, s, 0.0


def distance(x, xp: Any = jnp):
    """Centre distance robot-pedestrian (m), shape (...)."""
    rx, ry, _, _, px, py = _unstack(x, xp)
    return xp.sqrt((rx - px) ** 2 + (ry - py) ** 2)


def separation(x, params: PedestrianCrossingParams, xp: Any = jnp):
    """Centre distance minus the two radii (m); negative means collision."""
    return distance(x, xp) - 2.0 * params.radius


def tracking_error(x, t, params: PedestrianCrossingParams, xp: Any = jnp):
    """Position error ‖(rx, ry) − r(t)‖ (m)."""
    rx, ry = _unstack(x, xp)[:2]
    ref_x, ref_y = reference(t, params)[:2]
    return xp.sqrt((rx - ref_x) ** 2 + (ry - ref_y) ** 2)


def collision_of_distance(d, params: PedestrianCrossingParams):
    """Thesis eq. 5.34 as a function of the centre distance d (m): weight / (scale·d + offset)^power; convex
    and decreasing in d."""
    return params.collision_weight / (params.collision_scale * d + params.collision_offset) ** params.collision_power


def collision_cost(x, params: PedestrianCrossingParams, xp: Any = jnp):
    """Thesis eq. 5.34: weight / (scale·‖r − p‖ + offset)^power."""
    return collision_of_distance(distance(x, xp), params)


def _tracking_cost(x, t, params, xp):
    """½ eᵀQe with e = (rx, ry, v, heading) − reference(t)."""
    q = params.tracking_weights
    e = [xi - ri for xi, ri in zip(_unstack(x, xp)[:4], reference(t, params))]
    return 0.5 * (q[0] * e[0] ** 2 + q[1] * e[1] ** 2 + q[2] * e[2] ** 2 + q[3] * e[3] ** 2)


def stage_cost(x, u, t, params: PedestrianCrossingParams, xp: Any = jnp):
    """c(k, x, u) = c_track + c_coll + c_ctrl (thesis eq. 5.33) at time t (s). Shape (...)."""
    ra, rb = params.control_weights
    a, b = _unstack(u, xp)
    c_ctrl = 0.5 * (ra * a**2 + rb * b**2)
    return _tracking_cost(x, t, params, xp) + collision_cost(x, params, xp) + c_ctrl


def terminal_cost(x, t, params: PedestrianCrossingParams, xp: Any = jnp):
    """h(x_{N+1}) = c_track + c_coll at the last state (time t)."""
    return _tracking_cost(x, t, params, xp) + collision_cost(x, params, xp)


def _collision_gauss_newton(x, params: PedestrianCrossingParams):
    """Gauss-Newton Hessian (6, 6) of c_coll = φ(d(x)): φ''(d) ∇d ∇dᵀ. It leaves out φ'(d) ∇²d, the negative
    curvature across the robot-pedestrian line (φ' < 0), so it is PSD and never below the exact Hessian."""
    rx, ry, _, _, px, py = _unstack(x, jnp)
    d = jnp.sqrt(jnp.maximum((rx - px) ** 2 + (ry - py) ** 2, 1e-12))
    along = jnp.stack([rx - px, ry - py]) / d
    grad_d = jnp.concatenate([along, jnp.zeros(2), -along])
    curvature = jnp.maximum(jax.grad(jax.grad(lambda r: collision_of_distance(r, params)))(d), 0.0)
    return curvature * jnp.outer(grad_d, grad_d)


def stage_cost_hessian(x, u, t, params: PedestrianCrossingParams):
    """PSD (Gauss-Newton) Hessian of ``stage_cost`` in (x, u), (8, 8): exact for the quadratic tracking and
    control terms, ``_collision_gauss_newton`` for the collision term. JAX only."""
    quadratic = lambda z: _tracking_cost(z[:6], t, params, jnp) + 0.5 * (
        params.control_weights[0] * z[6] ** 2 + params.control_weights[1] * z[7] ** 2)
    H = jax.hessian(quadratic)(jnp.concatenate([x, u]))
    return H.at[:6, :6].add(_collision_gauss_newton(x, params))


def terminal_cost_hessian(x, t, params: PedestrianCrossingParams):
    """PSD (Gauss-Newton) Hessian of ``terminal_cost``, (6, 6). JAX only."""
    return jax.hessian(lambda y: _tracking_cost(y, t, params, jnp))(x) + _collision_gauss_newton(x, params)


# ----------------------------------------------------------------------------------------------
# Noise: the model Gaussian and the true Gaussian mixture.
# ----------------------------------------------------------------------------------------------

def _log_cosh(z):
    z = np.abs(z)
    return z + np.log1p(np.exp(-2.0 * z)) - math.log(2.0)


@functools.lru_cache(maxsize=1)
def _hermite_nodes() -> tuple[np.ndarray, np.ndarray]:
    """200-point Gauss-Hermite (probabilists') nodes and weights, computed once."""
    return np.polynomial.hermite_e.hermegauss(200)


def mixture_kl_per_step(offset_ratio: float) -> float:
    """KL(½N(+a,1) + ½N(−a,1) || N(0,1)) for a = c/σ, by Gauss-Hermite quadrature (nats).

    Equals ``−a²/2 + E_{u~N(a,1)}[log cosh(a·u)]``; the other noise components add nothing.
    """
    nodes, weights = _hermite_nodes()
    a = float(offset_ratio)
    return float(-0.5 * a * a + np.sum(weights * _log_cosh(a * (nodes + a))) / math.sqrt(2 * math.pi))


@functools.lru_cache(maxsize=256)
def solve_mixture_offset(kl: float, kl_horizon: int = 20) -> float:
    """The offset ratio a = c/σ whose mixture has KL ``kl`` over ``kl_horizon`` i.i.d. steps (solved once per
    process for each value)."""
    if not (math.isfinite(kl) and kl >= 0):
        raise ValueError(f"kl must be finite and >= 0, got {kl}")
    target = kl / kl_horizon
    if target == 0:
        return 0.0
    lo, hi = 0.0, 1.0
    for _ in range(64):  # KL grows like a²/2: a bracket is found long before the bound
        if mixture_kl_per_step(hi) >= target:
            break
        hi *= 2.0
    for _ in range(100):  # KL is increasing in a: bisection
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mixture_kl_per_step(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def mixture_kl_monte_carlo(offset_ratio: float, n_samples: int = 1_000_000, kl_horizon: int = 20,
                           seed: int = 0) -> float:
    """Monte Carlo estimate of the horizon KL(true || model) from samples of the true mixture."""
    rng = np.random.default_rng(seed)
    a = float(offset_ratio)
    u = rng.standard_normal(n_samples) + a * rng.choice([-1.0, 1.0], size=n_samples)
    return float(kl_horizon * np.mean(-0.5 * a * a + _log_cosh(a * u)))


def true_noise(normal, sign, params: PedestrianCrossingParams, offset_ratio: float, xp: Any = jnp):
    """Map standard draws to true noise: normal (..., 6) ~ N(0, I), sign (...) ∈ {−1, +1} -> (..., 6).

    Robot components: N(0, W_robot). Pedestrian: σ·z + sign·(0, c) with c = offset_ratio·σ.
    """
    std = xp.asarray(np.sqrt(params.noise_cov_diag))
    shift = xp.asarray([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]) * (offset_ratio * std[5])
    return normal * std + sign[..., None] * shift


@dataclass(frozen=True)
class PedestrianCrossingModel:
    """What a planner may know: the Gaussian model (dynamics, cost, W), Gauss-Newton cost Hessians for the
    iLQG family (a ``CurvatureModel``) and, for PETS, a sampler of the true mixture. Methods are jit-able JAX
    functions; ``t`` is absolute time in seconds."""

    params: PedestrianCrossingParams = field(default_factory=PedestrianCrossingParams)
    action_dim: int = 2  # (a, b)

    @cached_property
    def offset_ratio(self) -> float:
        """c/σ of the true mixture for ``params.kl``."""
        return solve_mixture_offset(self.params.kl, self.params.kl_horizon)

    @property
    def dt(self) -> float:
        return self.params.dt

    @property
    def action_low(self) -> np.ndarray:
        return np.asarray(self.params.action_low, dtype=np.float32)

    @property
    def action_high(self) -> np.ndarray:
        return np.asarray(self.params.action_high, dtype=np.float32)

    @property
    def noise_cov(self) -> jnp.ndarray:
        """Model noise covariance W, shape (6, 6)."""
        return jnp.diag(jnp.asarray(self.params.noise_cov_diag, dtype=jnp.float32))

    def split_observation(self, observation) -> tuple[np.ndarray, float]:
        """Observation (7,) -> (state (6,), time in s)."""
        obs = np.asarray(observation, dtype=np.float32)
        return obs[:6], float(obs[6])

    def dynamics(self, x, u, t):
        return dynamics(x, u, self.params)

    def cost(self, x, u, t):
        return stage_cost(x, u, t, self.params)

    def terminal_cost(self, x, t):
        return terminal_cost(x, t, self.params)

    def cost_hessian(self, x, u, t):
        return stage_cost_hessian(x, u, t, self.params)

    def terminal_cost_hessian(self, x, t):
        return terminal_cost_hessian(x, t, self.params)

    def sample_true_noise(self, key: jax.Array, shape: tuple[int, ...]) -> jnp.ndarray:
        """Draws of the *true* noise, shape (*shape, 6) (PETS samples these, as in the thesis)."""
        k1, k2 = jax.random.split(key)
        normal = jax.random.normal(k1, (*shape, 6))
        sign = jnp.where(jax.random.bernoulli(k2, 0.5, shape), 1.0, -1.0)
        return true_noise(normal, sign, self.params, self.offset_ratio)
