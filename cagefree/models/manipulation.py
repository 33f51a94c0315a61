"""Object manipulation with unknown mass properties (thesis §3.4.2; values of the authors' SACBP.jl code).

A robot rigidly attached to a rectangular plate (top-down, no gravity) pushes it to a goal pose while the
plate's mass properties are unknown. State x (11,) = (px, py, θ, vx, vy, ω, m, J, rx, ry, µ):
centre-of-mass position (m), heading (rad), velocity (m/s), angular rate (rad/s), mass (kg), moment of
inertia (kg·m²), attachment point in the body frame (m), linear viscous friction (N·s/m). Control
u (3,) = (fx, fy, τ): world-frame force (N) at the attachment point and a torque (N·m), each in [−3, 3].

Model (``dynamics``, the planners' ODE; the parameters are constant):
    ṗ = v, θ̇ = ω, v̇ = (f − µ v)/m, ω̇ = (−(rx sinθ + ry cosθ) fx + (rx cosθ − ry sinθ) fy + τ)/J.
Sensor (``sensor``, 9-D, at the attachment point r_w = R(θ) r): (p + r_w, θ, v + ω × r_w, ω,
a_com + α × r_w − ω² r_w, α) with a_com = (f − µ v)/m and α = ω̇ from the last control; additive noise
N(0, R), R = diag(``sensor_noise``). Cost (``belief_cost``): c(b, u) = ½(µ − x*)ᵀCx(µ − x*) + ½tr(Cx Σ)
+ ½uᵀCu u per second (``terminal_belief_cost`` without u). Metric ``residual_norm`` = ‖x[0:6] − x*‖ with θ
in [0, 2π) (as the authors' evaluation script).

Functions take an array namespace ``xp`` (``jax.numpy`` by default; the env passes ``numpy``) and work on
batches (..., 11) / (..., 3). The Gymnasium env's truth is simulated in pymunk by ``cagefree.envs.manipulation``
(``physics="pymunk"``); ``euler_step`` is the same body as the explicit Euler of ``dynamics`` at dtc (equal to
pymunk to 1e-9, ``tests/test_manipulation.py``), the truth of ``physics="euler"`` and of the functional env.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.config import Validated, param, whole_ratio
from cagefree.filters import (GaussianBelief, cd_ekf_predict, cd_ekf_sample_update, cd_ekf_update, flat_size,
                              flatten, unflatten)
from cagefree.jax_setup import shared_jit
from cagefree.linalg import cho_factor

STATE_DIM = 11   # (px, py, θ, vx, vy, ω, m, J, rx, ry, µ)
POSE_DIM = 6     # (px, py, θ, vx, vy, ω): the part the cost and the residual norm see
SENSOR_DIM = 9   # (pxr, pyr, θ, vxr, vyr, ω, axr, ayr, α)
ACTION_DIM = 3   # (fx, fy, τ)
THETA = 2        # index of θ in the state and in the sensor reading
TWO_PI = 2.0 * math.pi
DEG = math.pi / 180.0
_NOT_THETA = np.array([1.0, 1.0, 0.0, 1.0, 1.0, 1.0])  # the pose entries other than θ


@dataclass(frozen=True)
class ManipulationParams(Validated):
    """Scenario settings; defaults are the authors' values (``reference_code_facts.md`` §2)."""

    renamed = {"dto": "dt"}  # old config key -> new one (merge_config names it)

    # Ranges: lengths 0.01-100 m, positions within ±1e4 m, masses 0.01-1e4 kg, forces <= 1e3 N, weights <= 1e6,
    # variances <= 1e4, 2 to 10_000 pymunk sub-steps per env step, episodes <= 1e6 steps.
    plate_width: float = param(1.0, ge=0.01, le=100)    # m, along the body x axis (the authors' b)
    plate_height: float = param(0.5, ge=0.01, le=100)   # m, along the body y axis (the authors' a)
    mass: float = param(2.0, ge=0.01, le=1e4)           # kg, true m
    moment: float = param(2.5 / 3.0, ge=1e-4, le=1e6)   # kg·m², true J = (1/3)·m·(a² + b²) as the authors
    attachment: tuple[float, float] = param((0.25, 0.25), ge=-50, le=50)  # m, true r in the body frame (on the plate)
    friction: float = param(4.0, ge=0, le=1e4)          # N·s/m, true µ (linear, at the centre of mass)
    u_max: float = param(3.0, gt=0, le=1e3)             # N and N·m, box [−u_max, u_max]³
    dt: float = param(0.2, gt=0, le=10)                 # s, observation / control interval (one env step)
    dtc: float = param(0.01, gt=0, le=10)               # s, pymunk sub-step and the planners' discretisation
    max_steps: int = param(100, ge=1, le=10**6)         # 20 s, then truncated
    start: tuple[float, float, float, float, float, float] = param((1.5, 1.0, 11 * math.pi / 6, 0.0, 0.0, 0.0),
                                                                   ge=-1e4, le=1e4)
    goal: tuple[float, float, float, float, float, float] = param((0.0, 0.0, math.pi, 0.0, 0.0, 0.0),
                                                                  ge=-1e4, le=1e4)  # x*, θ in [0, 2π)
    # R: variances of the 9 sensor entries (m², rad², (m/s)², (rad/s)², (m/s²)², (rad/s²)²); 0 = noise-free
    sensor_noise: tuple[float, ...] = param((0.1, 0.1, 5 * DEG, 0.1, 0.1, 5 * DEG, 0.2, 0.2, 10 * DEG),
                                            ge=0, le=1e4, length=SENSOR_DIM)
    # Q: the filter's continuous process noise (per second) on the 11 states; the truth has none
    process_noise: tuple[float, ...] = param((0.05, 0.05, DEG, 0.05, 0.05, DEG, 0.0, 0.0, 0.0, 0.0, 0.0),
                                             ge=0, le=1e4, length=STATE_DIM)
    prior_mean: tuple[float, ...] = param((4.0, 4.0, math.pi / 4, 0.1, -0.1, math.pi / 10, 6.0, 2.0, 0.3, 0.1, 7.0),
                                          ge=-1e4, le=1e4, length=STATE_DIM)
    prior_variance: tuple[float, ...] = param((10.0, 10.0, (math.pi / 2) ** 2, 2.0, 2.0, (math.pi / 4) ** 2,
                                               1.0, 1.0, 1.0, 1.0, 5.0), ge=1e-8, le=1e4, length=STATE_DIM)
    state_cost: tuple[float, ...] = param((20.0, 20.0, 20.0, 15.0, 15.0, 15.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                                          ge=0, le=1e6, length=STATE_DIM)   # diagonal of Cx
    control_cost: float = param(0.1, gt=0, le=1e6)      # Cu = control_cost·I₃
    # True (m, J, rx, ry, µ) drawn per episode from the prior's marginals, truncated to m ≥ random_min_mass,
    # J ≥ random_min_moment, µ ≥ 0 and r inside the plate (redrawn until valid), with the reset seed.
    randomize_parameters: bool = False
    random_min_mass: float = param(0.2, ge=0.01, le=1e4)      # kg
    random_min_moment: float = param(0.05, ge=1e-4, le=1e6)   # kg·m²
    success_residual: float = param(0.5, gt=0, le=1e4)        # is_success: final residual_norm below this (our choice)
    # The Gymnasium env's truth: pymunk's rigid body, or "euler", the explicit Euler of ``dynamics`` at dtc
    # (``euler_step``: the same trajectory to 1e-9, accelerations exact instead of finite differences), which is
    # also the truth of the functional env ``cagefree.functional.manipulation``.
    physics: str = param("pymunk", choices=("pymunk", "euler"))

    def check(self) -> None:
        whole_ratio(self, "dt", "dtc", 2, 10_000,
                    " (pymunk sub-steps per env step; the env's acceleration estimate uses the last two)")
        if self.friction * self.dtc > self.mass:
            raise ValueError(f"friction={self.friction} · dtc={self.dtc} = {self.friction * self.dtc:g} kg exceeds "
                             f"mass={self.mass}: the explicit friction step of the simulation would diverge "
                             f"(need friction·dtc <= mass)")
        rx, ry = self.attachment
        if abs(rx) > self.plate_width / 2 or abs(ry) > self.plate_height / 2:
            raise ValueError(f"attachment {self.attachment} must lie on the plate: |rx| <= plate_width/2 = "
                             f"{self.plate_width / 2}, |ry| <= plate_height/2 = {self.plate_height / 2}")
        if not 0.0 <= self.goal[THETA] < TWO_PI:
            raise ValueError(f"goal heading {self.goal[THETA]} must be in [0, 2π)")
        if self.prior_mean[6] <= 0 or self.prior_mean[7] <= 0:
            raise ValueError(f"prior_mean mass and moment (entries 6, 7) must be positive, got "
                             f"{self.prior_mean[6]}, {self.prior_mean[7]}")

    @property
    def substeps(self) -> int:
        """dtc sub-steps per env step (20)."""
        return int(round(self.dt / self.dtc))

    @property
    def true_parameters(self) -> np.ndarray:
        """(m, J, rx, ry, µ) of the default (non-randomized) plate, (5,)."""
        return np.array([self.mass, self.moment, *self.attachment, self.friction])

    def _parameter_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (5,) of the random (m, J, rx, ry, µ); µ's upper bound is set per draw (``friction_limit``)."""
        low = np.array([self.random_min_mass, self.random_min_moment, -self.plate_width / 2,
                        -self.plate_height / 2, 0.0])
        high = np.array([np.inf, np.inf, self.plate_width / 2, self.plate_height / 2, np.inf])
        return low, high

    def friction_limit(self, mass):
        """The largest µ (N·s/m) for which the explicit friction step stays stable, µ·dtc ≤ m."""
        return mass / self.dtc

    def draw_parameters(self, rng: np.random.Generator) -> np.ndarray:
        """Random true (m, J, rx, ry, µ) (5,): the prior marginals truncated to physical values (rejection,
        64 candidates per entry at a time; clipped if none of 640 is valid); µ also to µ·dtc ≤ m, the drawn
        mass, where the explicit friction step stays stable (the rule ``check`` applies to ``friction``).
        ``sample_parameters`` draws the same distribution from a JAX key."""
        mean, sd = np.asarray(self.prior_mean[6:]), np.sqrt(np.asarray(self.prior_variance[6:]))
        low, high = self._parameter_bounds()
        out = np.empty(5)
        for i in range(5):
            if i == 4:
                high[4] = self.friction_limit(out[0])
            for _ in range(10):
                c = mean[i] + sd[i] * rng.standard_normal(64)
                ok = np.flatnonzero((c >= low[i]) & (c <= high[i]))
                if ok.size:
                    out[i] = c[ok[0]]
                    break
            else:
                out[i] = np.clip(mean[i], low[i], high[i])
        return out

    def sample_parameters(self, key: jax.Array) -> jax.Array:
        """``draw_parameters`` from a JAX key (jit-able): per entry the first valid of 640 prior candidates,
        else the clipped prior mean; (5,) in JAX's default float."""
        mean, sd = jnp.asarray(self.prior_mean[6:]), jnp.sqrt(jnp.asarray(self.prior_variance[6:]))
        low, high = (jnp.asarray(b, mean.dtype) for b in self._parameter_bounds())
        candidates = mean[:, None] + sd[:, None] * jax.random.normal(key, (5, 640), mean.dtype)

        def first_valid(c, lo, hi, fallback):  # c (..., 640), lo/hi/fallback (...)
            ok = (c >= lo[..., None]) & (c <= hi[..., None])
            first = jnp.take_along_axis(c, jnp.argmax(ok, axis=-1)[..., None], axis=-1)[..., 0]
            return jnp.where(ok.any(axis=-1), first, jnp.clip(fallback, lo, hi))

        head = first_valid(candidates[:4], low[:4], high[:4], mean[:4])
        friction = first_valid(candidates[4], low[4], self.friction_limit(head[0]), mean[4])
        return jnp.append(head, friction)


# ----------------------------------------------------------------------------------------------
# Model functions: pure, any array namespace ``xp`` (jax.numpy for the planners, numpy in the env).
# ----------------------------------------------------------------------------------------------

def _unstack(x, xp):
    """Split the last axis into a tuple of arrays."""
    return tuple(xp.moveaxis(x, -1, 0))


def _angular_acceleration(th, rx, ry, J, fx, fy, tau, xp):
    return (-(rx * xp.sin(th) + ry * xp.cos(th)) * fx + (rx * xp.cos(th) - ry * xp.sin(th)) * fy + tau) / J


def dynamics(x, u, params: ManipulationParams | None = None, xp: Any = jnp):
    """ẋ = f(x, u) of the 11-D state (see the module docstring): x (..., 11), u (..., 3) -> (..., 11).
    ``params`` is unused (the plate's parameters are part of x); it is taken for a uniform signature."""
    px, py, th, vx, vy, w, m, J, rx, ry, mu = _unstack(x, xp)
    fx, fy, tau = _unstack(u, xp)
    zero = 0.0 * m
    return xp.stack([vx, vy, w, (fx - mu * vx) / m, (fy - mu * vy) / m,
                     _angular_acceleration(th, rx, ry, J, fx, fy, tau, xp),
                     zero, zero, zero, zero, zero], axis=-1)


def com_acceleration(x, u, xp: Any = jnp):
    """(ax, ay, α) (..., 3) of the centre of mass under u (m/s², rad/s²): x (..., 11), u (..., 3)."""
    px, py, th, vx, vy, w, m, J, rx, ry, mu = _unstack(x, xp)
    fx, fy, tau = _unstack(u, xp)
    return xp.stack([(fx - mu * vx) / m, (fy - mu * vy) / m,
                     _angular_acceleration(th, rx, ry, J, fx, fy, tau, xp)], axis=-1)


def attachment_reading(x, accel, xp: Any = jnp):
    """Noise-free 9-D reading at the attachment point given the centre-of-mass accelerations accel = (ax, ay,
    α) (..., 3) by rigid-body kinematics: (p + r_w, θ, v + ω × r_w, ω, a + α × r_w − ω² r_w, α) with r_w = R(θ) r.
    x (..., 11) -> (..., 9)."""
    px, py, th, vx, vy, w, m, J, rx, ry, mu = _unstack(x, xp)
    ax, ay, alpha = _unstack(accel, xp)
    c, s = xp.cos(th), xp.sin(th)
    rwx, rwy = rx * c - ry * s, rx * s + ry * c        # R(θ) r
    return xp.stack([px + rwx, py + rwy, th, vx - w * rwy, vy + w * rwx, w,
                     ax - alpha * rwy - w * w * rwx, ay + alpha * rwx - w * w * rwy, alpha], axis=-1)


def sensor(x, u, params: ManipulationParams | None = None, xp: Any = jnp):
    """Noise-free 9-D reading h(x, u) at the attachment point (authors' code): (pxr, pyr, θ, vxr, vyr, ω,
    axr, ayr, α) in m, rad, m/s, rad/s, m/s², rad/s²; the accelerations use the last control u.
    x (..., 11), u (..., 3) -> (..., 9). ``params`` is unused."""
    return attachment_reading(x, com_acceleration(x, u, xp), xp)


def euler_step(x, u, params: ManipulationParams, xp: Any = jnp):
    """One env step of the truth without pymunk: ``params.substeps`` explicit-Euler steps of ``dynamics`` at
    dtc holding u, θ wrapped to [0, 2π) at the end. Returns (x (..., 11), accel (..., 3)): the state and the
    centre-of-mass accelerations the env's reading uses, 2·a_{n−1} − a_{n−2} (a_k: at sub-step k), which is
    what pymunk's extrapolated finite difference (2v_n − 3v_{n−1} + v_{n−2})/dtc of an Euler trajectory is,
    without its cancellation. x (..., 11), u (..., 3)."""
    h, n = params.dtc, params.substeps

    def sub(x):
        d = dynamics(x, u, xp=xp)
        return x + h * d, d[..., 3:6]

    if xp is np:
        for _ in range(n - 2):
            x = sub(x)[0]
    else:
        x = jax.lax.fori_loop(0, n - 2, lambda _, x: sub(x)[0], x)
    x, a0 = sub(x)
    x, a1 = sub(x)
    x = xp.concatenate([x[..., :THETA], xp.mod(x[..., THETA:THETA + 1], TWO_PI), x[..., THETA + 1:]], axis=-1)
    return x, 2.0 * a1 - a0


def angle_error(theta, target, xp: Any = jnp):
    """θ − target wrapped to [−π, π)."""
    return xp.mod(theta - target + math.pi, TWO_PI) - math.pi


def residual_norm(x, params: ManipulationParams, xp: Any = jnp):
    """‖x[0:6] − x*‖ with θ taken in [0, 2π) (the authors' metric): x (..., ≥6) -> (...)."""
    e = x[..., :POSE_DIM] - xp.asarray(params.goal)
    e_th = xp.mod(x[..., THETA], TWO_PI) - params.goal[THETA]
    return xp.sqrt(xp.sum(xp.asarray(_NOT_THETA, e.dtype) * e**2, axis=-1) + e_th**2)


def _state_cost(mean, cov, params: ManipulationParams, xp):
    """½(µ − x*)ᵀCx(µ − x*) + ½tr(Cx Σ), with the θ error wrapped to [−π, π).

    The authors do not wrap, but their mean is kept in [0, 2π) and x*_θ = π, so their error mod2pi(θ) − π
    is the wrapped one: the same number for every mean they see, and also for means of the planners' JAX
    rollouts that leave [0, 2π)."""
    cx = np.asarray(params.state_cost)
    e = mean[..., :POSE_DIM] - xp.asarray(params.goal)
    e_th = angle_error(mean[..., THETA], params.goal[THETA], xp)
    quad = xp.sum(xp.asarray(cx[:POSE_DIM] * _NOT_THETA) * e**2, axis=-1) + cx[THETA] * e_th**2
    trace = xp.sum(xp.asarray(cx) * xp.diagonal(cov, axis1=-2, axis2=-1), axis=-1)
    return 0.5 * (quad + trace)


def belief_cost(mean, cov, u, params: ManipulationParams, xp: Any = jnp):
    """Running cost per second c(b, u) = ½(µ − x*)ᵀCx(µ − x*) + ½tr(Cx Σ) + ½uᵀCu u:
    mean (..., 11), cov (..., 11, 11), u (..., 3) -> (...). A true state is a belief with Σ = 0."""
    return _state_cost(mean, cov, params, xp) + 0.5 * params.control_cost * xp.sum(u**2, axis=-1)


def terminal_belief_cost(mean, cov, params: ManipulationParams, xp: Any = jnp):
    """Terminal cost h(b) = ½(µ − x*)ᵀCx(µ − x*) + ½tr(Cx Σ): mean (..., 11), cov (..., 11, 11) -> (...)."""
    return _state_cost(mean, cov, params, xp)


def prior(params: ManipulationParams) -> GaussianBelief:
    """The prior belief over the 11-D state: mean (11,), covariance diag(prior_variance) (11, 11)."""
    return GaussianBelief(jnp.asarray(params.prior_mean), jnp.diag(jnp.asarray(params.prior_variance)))


def plate_outline(params: ManipulationParams, px: float, py: float, th: float) -> np.ndarray:
    """The plate's closed outline (5, 2) in the world frame (m) for the pose (px, py, θ): drawing only."""
    w, h = params.plate_width / 2, params.plate_height / 2
    local = np.array([[w, h], [-w, h], [-w, -h], [w, -h], [w, h]])
    c, s = math.cos(th), math.sin(th)
    return local @ np.array([[c, s], [-s, c]]) + np.array([px, py])


def initial_state(params: ManipulationParams, plate=None, xp: Any = np):
    """The true initial state (11,): ``start`` (θ wrapped to [0, 2π)) and the plate's (m, J, rx, ry, µ)
    (default: the params' true values); float64 in NumPy, JAX's default float in ``jax.numpy``."""
    start = list(params.start)
    start[THETA] %= TWO_PI
    plate = params.true_parameters if plate is None else plate
    dtype = np.float64 if xp is np else None
    return xp.concatenate([xp.asarray(start, dtype), xp.asarray(plate, dtype)])


# ----------------------------------------------------------------------------------------------
# The planners' belief model and the env's filter: a continuous-discrete EKF over the 11-D state.
# ----------------------------------------------------------------------------------------------

MAX_FRICTION = 20.0  # N·s/m: with m ≥ random_min_mass, µ·dtc/m stays below 1 (explicit Euler stays stable)
FLAT_DIM = flat_size(STATE_DIM)  # 77: mean and the covariance's upper triangle


def position_controller(mean, params: ManipulationParams):
    """The authors' position controller on the belief mean: f = −1.0·µ[px, py], τ = −0.5·(µθ − π) (θ error
    wrapped), clipped to ±u_max (3,)."""
    goal = jnp.asarray(params.goal)
    f = -1.0 * (mean[:2] - goal[:2])
    tau = -0.5 * angle_error(mean[THETA], params.goal[THETA])
    return jnp.clip(jnp.concatenate([f, tau[None]]), -params.u_max, params.u_max)


@dataclass(frozen=True)
class ManipulationModel:
    """What planners know (a ``cagefree.protocols.BeliefModel``): the ODE, the sensor, the CD-EKF and the
    belief cost. The planners' exactly known "robot" state r (3,) is the control of the last cell (the
    sensor's accelerations depend on it); a rollout sets it with its first control, so the belief
    observation does not carry it."""

    params: ManipulationParams = field(default_factory=ManipulationParams)

    dt = property(lambda self: self.params.dt)
    dtc = property(lambda self: self.params.dtc)
    action_low = property(lambda self: np.full(ACTION_DIM, -self.params.u_max, np.float32))
    action_high = property(lambda self: np.full(ACTION_DIM, self.params.u_max, np.float32))
    control_cost_diag = property(lambda self: jnp.full(ACTION_DIM, self.params.control_cost))
    observation_noise_shape = (SENSOR_DIM,)

    def project(self, belief: GaussianBelief) -> GaussianBelief:
        """The estimate projected onto physical plates (Simon's estimate projection, a choice beyond the
        authors' code, whose filter crashed on some seeds): m ≥ random_min_mass, J ≥ random_min_moment, the
        attachment on the plate, 0 ≤ µ ≤ MAX_FRICTION; the covariance is kept. Without it an early linearisation
        error (m̂ < 0, µ̂ ≈ 100 after 0.6 s was seen) makes every later prediction diverge."""
        p = self.params
        low = jnp.array([p.random_min_mass, p.random_min_moment, -p.plate_width / 2, -p.plate_height / 2, 0.0])
        high = jnp.array([jnp.inf, jnp.inf, p.plate_width / 2, p.plate_height / 2, MAX_FRICTION])
        return belief._replace(mean=belief.mean.at[6:].set(jnp.clip(belief.mean[6:], low, high)))

    @property
    def process_noise(self):
        return jnp.diag(jnp.asarray(self.params.process_noise))

    @property
    def sensor_noise(self):
        return jnp.diag(jnp.asarray(self.params.sensor_noise))

    def split_belief_observation(self, observation) -> tuple[np.ndarray, GaussianBelief, float]:
        """Belief-env observation (78,) = ``flatten`` of the 11-D belief and t -> (r = 0 (3,), belief, t)."""
        obs = np.asarray(observation, np.float32)
        if obs.shape != (FLAT_DIM + 1,):
            raise ValueError(f"belief observation must have shape {(FLAT_DIM + 1,)}, got {obs.shape}")
        return np.zeros(ACTION_DIM, np.float32), unflatten(obs[:-1], STATE_DIM), float(obs[-1])

    def belief_flow(self, r, belief: GaussianBelief, u):
        """One dtc cell of the CD-EKF prediction under u; r becomes u, without a gradient: the adjoint jumps at
        an update by ∂b⁺/∂b only, as in the authors' SACBP (with the sampled reading held fixed, the reading's
        predicted accelerations would otherwise make u of the last cell before an update look hugely
        influential)."""
        return jax.lax.stop_gradient(u), cd_ekf_predict(belief, u, dynamics, self.process_noise, self.dtc)

    def belief_update(self, belief: GaussianBelief, r, y) -> GaussianBelief:
        """EKF update with the 9-D reading y taken after the control r; θ innovation wrapped, θ in [0, 2π),
        the estimate projected onto physical plates (``project``: no m or J ≤ 0 ever reaches the ODE)."""
        return self.project(cd_ekf_update(belief, y, lambda x: sensor(x, r), self.sensor_noise,
                                          wrap_innovation=(THETA,), wrap_state=(THETA,)))

    def sample_observation(self, predicted: GaussianBelief, r, z):
        """y ~ N(h(µ), HΣHᵀ + R) from z (9,) ~ N(0, I) (the authors' planner version)."""
        return cd_ekf_sample_update(predicted, z, lambda x: sensor(x, r), self.sensor_noise)[1]

    def running_cost(self, r, belief: GaussianBelief, u):
        return belief_cost(belief.mean, belief.cov, u, self.params)

    def terminal_cost(self, belief: GaussianBelief):
        return terminal_belief_cost(belief.mean, belief.cov, self.params)

    def nominal_policy(self, r, belief: GaussianBelief):
        return position_controller(belief.mean, self.params)

    def belief_transition(self, r, belief: GaussianBelief, u, z):
        """The belief MDP's generative step (MCTS-DPW; the authors' coarse version): one Euler step of the
        CD-EKF prediction over dt, an update with a sampled reading; reward −c(b, u)·dt at the belief
        before the step."""
        predicted = cd_ekf_predict(belief, u, dynamics, self.process_noise, self.dt)
        nxt, _ = cd_ekf_sample_update(predicted, z, lambda x: sensor(x, u), self.sensor_noise,
                                      wrap_state=(THETA,))
        return u, self.project(nxt), -self.running_cost(r, belief, u) * self.dt

    # -- T-LQG (a ``cagefree.protocols.TLQGModel``) over the 11-D state (``reference_code_facts.md`` §2.7) ----
    tlqg_blocks = ((0, STATE_DIM),)
    tlqg_lqr_state_cost = property(lambda self: jnp.asarray(self.params.state_cost))  # Cs = Cx
    tlqg_process_noise = property(lambda self: self.process_noise)  # Q per second

    def tlqg_joint(self, r, belief: GaussianBelief):
        return belief.mean, belief.cov

    def tlqg_step(self, x, u):
        """One explicit Euler step of ``dynamics`` over dt (the authors' T-LQG ``f``; θ is not wrapped)."""
        return x + self.dt * dynamics(x, u)

    def tlqg_observe(self, x, u, v):
        """The 9-D ``sensor`` reading after control u, additive noise v (9,)."""
        return sensor(x, u) + v

    def tlqg_observation_noise(self, x, u):
        return self.sensor_noise

    def tlqg_stage_cost(self, x, P, u):
        """``belief_cost`` per second."""
        return belief_cost(x, P, u, self.params)

    def tlqg_terminal_cost(self, x, P):
        return terminal_belief_cost(x, P, self.params)

    def tlqg_nominal(self, x):
        """The position controller on the mean (the authors' initial guess)."""
        return position_controller(x, self.params)
    # -- the flat belief of belief iLQG (cagefree.protocols.FlatBeliefModel) -----------------------
    # b (132,) = (mean (11,), the covariance row by row (121,)): the authors' [µ; vec Σ], on which their
    # policy's L_k (3 × 132) acts (reference_code_facts.md §2.7).
    flat_stochastic_dims = tuple(range(STATE_DIM))  # an observation moves the mean only

    @staticmethod
    def _unflat(b) -> GaussianBelief:
        return GaussianBelief(b[:STATE_DIM], b[STATE_DIM:].reshape(STATE_DIM, STATE_DIM))

    def flat_belief(self, r, belief: GaussianBelief):
        """(r, belief) -> (mean, vec Σ) (132,); r (the last control) is not part of it: a step sets it."""
        return jnp.concatenate([jnp.asarray(belief.mean), jnp.asarray(belief.cov).reshape(-1)])

    def flat_belief_step(self, b, u, z):
        """One env step of the env's filter (``_filter_step``): dt/dtc CD-EKF prediction cells under u, the
        update with the reading y = h(µ) + chol(HΣHᵀ + R)·z (z = 0: the most likely one), the estimate projected
        onto physical plates. θ is not wrapped (the cost and the position controller are 2π-periodic in θ, and
        an unwrapped θ keeps the planner's rollouts continuous; ``flat_belief_error`` wraps deviations). The
        Cholesky factor of the 9×9 innovation covariance is unrolled (``cagefree.linalg``: no LAPACK call in the
        solver's batched Jacobians)."""
        p = self.params
        predicted = cd_ekf_predict(self._unflat(b), u, dynamics, self.process_noise, p.dtc, p.substeps)
        post, _ = cd_ekf_sample_update(predicted, z, lambda x: sensor(x, u), self.sensor_noise, unrolled=True)
        return self.flat_belief(None, self.project(post))

    def flat_belief_cost(self, b, u):
        """c(b, u)·dt at the belief before the step (the belief env's reward, negated)."""
        belief = self._unflat(b)
        return belief_cost(belief.mean, belief.cov, u, self.params) * self.dt

    def flat_terminal_cost(self, b):
        belief = self._unflat(b)
        return terminal_belief_cost(belief.mean, belief.cov, self.params)

    def flat_belief_error(self, b, b_ref):
        """b − b_ref with the θ entry wrapped to [−π, π)."""
        d = b - b_ref
        return d.at[THETA].set(angle_error(b[THETA], b_ref[THETA]))

    def flat_belief_is_valid(self, b):
        """Finite, with a symmetric positive definite covariance (its Cholesky factor exists)."""
        cov = self._unflat(b).cov
        _, ok = cho_factor(0.5 * (cov + cov.T))
        return jnp.all(jnp.isfinite(b)) & ok

    def flat_nominal_policy(self, b):
        return position_controller(b[:STATE_DIM], self.params)


def _filter_step(model: ManipulationModel, belief, u, y, t):
    """One env step: dt/dtc prediction cells under u, the update with the reading y, the belief reward;
    a non-finite result keeps the previous belief (``filter_failed``)."""
    p = model.params
    predicted = cd_ekf_predict(belief, u, dynamics, model.process_noise, p.dtc, p.substeps)
    post = model.belief_update(predicted, u, y)
    ok = jnp.all(jnp.isfinite(post.mean)) & jnp.all(jnp.isfinite(post.cov))
    post = jax.tree_util.tree_map(lambda new, old: jnp.where(ok, new, old), post, belief)
    reward = -belief_cost(belief.mean, belief.cov, u, p) * p.dt
    return post, jnp.concatenate([flatten(post), jnp.asarray(t, jnp.float32)[None]]), reward, ~ok


@dataclass(frozen=True)
class ManipulationFilter:
    """The ``cagefree.protocols.BeliefFilter`` of ``ObjectManipulation-v0``: the CD-EKF from the prior (the
    first update at t = dt, the reset reading is not used, as the authors); reward −c(b, u)·dt at the belief
    before the step; metrics: estimation errors of (m, J, r, µ) against the true plate (``evaluate``)."""

    model: ManipulationModel

    @property
    def observation_low(self) -> np.ndarray:
        low = np.full(FLAT_DIM + 1, -np.inf, np.float32)
        low[-1] = 0.0
        return low

    @property
    def observation_high(self) -> np.ndarray:
        high = np.full(FLAT_DIM + 1, np.inf, np.float32)
        high[-1] = self.model.params.max_steps * self.model.dt
        return high

    def functional_initial(self, observation):
        """Pure (jit-able): the projected prior, its flat observation (78,) float32 with t = observation[-1],
        metrics {"filter_failed": False} (arrays)."""
        belief = self.model.project(prior(self.model.params))
        t = jnp.asarray(observation, jnp.float32)[-1:]
        return belief, jnp.concatenate([flatten(belief).astype(jnp.float32), t]), {"filter_failed": jnp.asarray(False)}

    def functional_step(self, belief, action, observation):
        """Pure (jit-able): ``_filter_step`` with the reading observation[:-1] (9,) at t = observation[-1] under
        the action (3,) -> (belief, flat (78,) float32, reward, {"filter_failed": bool array})."""
        obs = jnp.asarray(observation, jnp.float32)
        post, flat, reward, failed = _filter_step(self.model, belief, jnp.asarray(action, jnp.float32), obs[:-1],
                                                  obs[-1])
        return post, flat.astype(jnp.float32), reward, {"filter_failed": failed}

    @staticmethod
    def functional_evaluate(belief, info) -> dict:
        """Estimate minus truth (info["state"], (11,)) of m, J, µ and the attachment error ‖r̂ − r‖ (evaluation
        only); operators only, so NumPy in gives NumPy out (``evaluate``) and JAX in gives JAX out."""
        err = belief.mean[6:] - info["state"][6:]
        return {"mass_error": err[0], "moment_error": err[1], "attachment_error": (err[2] ** 2 + err[3] ** 2) ** 0.5,
                "friction_error": err[4]}

    def initial(self, observation):
        belief, flat, metrics = shared_jit(ManipulationFilter.functional_initial, self)(
            np.asarray(observation, np.float32))
        return belief, np.asarray(flat), {"filter_failed": bool(metrics["filter_failed"])}

    def step(self, belief, action, observation):
        post, flat, reward, metrics = shared_jit(ManipulationFilter.functional_step, self)(
            belief, np.asarray(action, np.float32), np.asarray(observation, np.float32))
        return post, np.asarray(flat), float(reward), {"filter_failed": bool(metrics["filter_failed"])}

    def evaluate(self, belief, info) -> dict[str, float]:
        """``functional_evaluate`` in float64 NumPy, as floats."""
        mean = np.asarray(belief.mean, np.float64)
        errors = self.functional_evaluate(belief._replace(mean=mean), {"state": np.asarray(info["state"], np.float64)})
        return {k: float(v) for k, v in errors.items()}


def make_filter(model: ManipulationModel) -> ManipulationFilter:
    """The filter ``BeliefWrapper`` uses for this scenario (named in the belief id's registration)."""
    return ManipulationFilter(model)
