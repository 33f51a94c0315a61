"""highway-env adapter groundwork: the ego vehicle's kinematic bicycle model exactly as highway-env integrates
it, as pure ``xp`` functions (``jax.numpy`` for the planners, ``numpy`` for checks).

highway-env (``highway_env.vehicle.kinematics.Vehicle.step``) moves a ``ContinuousAction`` ego vehicle with
``simulation_frequency / policy_frequency`` Euler sub-steps of ``1 / simulation_frequency`` s per env step,
holding the action: slip angle β = arctan(½ tan δ); position += v (cos(ψ + β), sin(ψ + β)) dt; heading ψ +=
v sin β / (L/2) dt; speed v += a dt, all from the state at the start of the sub-step, with the acceleration
limited so that the speed returns inside [min_speed, max_speed] (``clip_actions``). The action [-1, 1]² maps
linearly to (acceleration, steering) over ``acceleration_range`` × ``steering_range`` after clipping.

State x = (px, py, heading, speed) (m, m, rad, m/s); crashes (highway-env's impact and braking) are not
modelled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.config import Validated, param


@dataclass(frozen=True)
class EgoParams(Validated):
    """The ego's kinematics as a highway-env config sets them (defaults: highway-env's ``Vehicle`` and
    ``ContinuousAction``)."""

    length: float = param(5.0, ge=0.1, le=100)                         # m, Vehicle.LENGTH
    acceleration_range: tuple[float, float] = param((-5.0, 5.0), ge=-1e3, le=1e3)  # m/s², ACCELERATION_RANGE
    steering_range: tuple[float, float] = param((-math.pi / 4, math.pi / 4), ge=-math.pi / 2,
                                                le=math.pi / 2)        # rad, STEERING_RANGE (tan finite)
    min_speed: float = param(-40.0, ge=-1e3, le=1e3)                   # m/s, Vehicle.MIN_SPEED
    max_speed: float = param(40.0, ge=-1e3, le=1e3)                    # m/s, Vehicle.MAX_SPEED
    simulation_frequency: int = param(15, ge=1, le=10_000)             # Hz, sub-steps per second
    policy_frequency: int = param(1, ge=1, le=10_000)                  # Hz, env steps per second

    def check(self) -> None:
        for name in ("acceleration_range", "steering_range"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} must be increasing, got {(lo, hi)}")
        if not self.min_speed < self.max_speed:
            raise ValueError(f"min_speed must be below max_speed, got {self.min_speed}, {self.max_speed}")
        if self.simulation_frequency % self.policy_frequency:
            raise ValueError(f"simulation_frequency ({self.simulation_frequency}) must be a multiple of "
                             f"policy_frequency ({self.policy_frequency})")

    @property
    def substeps(self) -> int:
        """Sub-steps per env step."""
        return self.simulation_frequency // self.policy_frequency

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        return 1.0 / self.policy_frequency

    @classmethod
    def from_highway_config(cls, config: dict[str, Any]) -> EgoParams:
        """The ego's params from a highway-env env's ``config`` (its ``action`` entry may set the ranges)."""
        action = config.get("action") or {}
        kwargs: dict[str, Any] = {"simulation_frequency": int(config["simulation_frequency"]),
                                  "policy_frequency": int(config["policy_frequency"])}
        for key in ("acceleration_range", "steering_range"):
            if action.get(key) is not None:
                kwargs[key] = tuple(float(v) for v in action[key])
        if action.get("speed_range") is not None:
            kwargs["min_speed"], kwargs["max_speed"] = (float(v) for v in action["speed_range"])
        return cls(**kwargs)


def action_to_controls(action, params: EgoParams, xp: Any = jnp):
    """ContinuousAction's mapping: action (2,) in [-1, 1] (clipped) -> (acceleration m/s², steering rad)."""
    a = xp.clip(xp.asarray(action), -1.0, 1.0)
    (a_lo, a_hi), (s_lo, s_hi) = params.acceleration_range, params.steering_range
    return a_lo + (a[0] + 1.0) * (a_hi - a_lo) / 2.0, s_lo + (a[1] + 1.0) * (s_hi - s_lo) / 2.0


def ego_substep(x, acceleration, steering, params: EgoParams, xp: Any = jnp):
    """One highway-env sub-step of 1 / simulation_frequency s: x (4,) -> (4,)."""
    px, py, heading, speed = x[0], x[1], x[2], x[3]
    acceleration = xp.where(speed > params.max_speed, xp.minimum(acceleration, params.max_speed - speed),
                            xp.where(speed < params.min_speed, xp.maximum(acceleration, params.min_speed - speed),
                                     acceleration))
    dt = 1.0 / params.simulation_frequency
    beta = xp.arctan(0.5 * xp.tan(steering))
    return xp.stack([px + speed * xp.cos(heading + beta) * dt, py + speed * xp.sin(heading + beta) * dt,
                     heading + speed * xp.sin(beta) / (params.length / 2) * dt, speed + acceleration * dt])


def ego_step(x, action, params: EgoParams, xp: Any = jnp):
    """One env step (``substeps`` sub-steps, the action held; a ``fori_loop`` in JAX): x (4,), action (2,) in
    [-1, 1] -> x⁺ (4,)."""
    acceleration, steering = action_to_controls(action, params, xp)
    if xp is jnp:  # a loop, not ``substeps`` copies of the sub-step in every compiled planner
        dtype = jnp.result_type(jnp.asarray(x).dtype, acceleration.dtype, steering.dtype, jnp.float32)
        return jax.lax.fori_loop(0, params.substeps, lambda _, x: ego_substep(x, acceleration, steering, params,
                                                                               xp).astype(dtype),
                                 jnp.asarray(x, dtype))
    for _ in range(params.substeps):
        x = ego_substep(x, acceleration, steering, params, xp)
    return x


# ----------------------------------------------------------------------------------------------
# The planners' model of a highway-env scene (a cagefree.protocols.TrajectoryModel).
# ----------------------------------------------------------------------------------------------

FEATURES = ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h")  # the Kinematics observation the adapter asks for
ADAPTER_SET_KEYS = frozenset({"action", "observation"})  # highway-env config keys the adapter sets itself
OBSERVATIONS = ("absolute", "relative")   # HighwayParams.observation; the planners read "absolute"
ACTIONS = ("continuous", "discrete_meta")  # HighwayParams.action; the planners drive "continuous"
FAR = 1.0e3  # m: where absent vehicles are put, so that their collision term vanishes


@dataclass(frozen=True)
class HighwayParams(Validated):
    """The adapter's own keys (highway-env's keys go to highway-env). Defaults are ours (*chosen*)."""

    max_steps: int = param(10**6, ge=1, le=10**6)        # the adapter truncates here (highway-env's duration first)
    vehicles: int = param(5, ge=2, le=50)                # rows of the Kinematics observation, the ego included
    reference_points: int = param(6, ge=3, le=100)       # points of the route in the observation
    reference_spacing: float = param(6.0, ge=0.1, le=1e3)  # m between them (the first one spacing behind the ego)
    target_speed: float = param(10.0, ge=0, le=1e3)      # m/s
    tracking_weight: float = param(1.0, ge=0, le=1e6)    # on the (soft) squared distance to the route's segments, 1/m²
    speed_weight: float = param(0.5, ge=0, le=1e6)       # on (v − target)², s²/m²
    control_weights: tuple[float, float] = param((0.2, 0.2), gt=0, le=1e6)  # on the [-1, 1] actions (throttle, steer)
    collision_weight: float = param(50.0, ge=0, le=1e6)  # Σ_j w exp(−d_j² / (2 s²)) over the other vehicles
    collision_scale: float = param(3.0, ge=0.01, le=1e3)  # s, m
    softmin_temperature: float = param(0.25, ge=1e-3, le=1e6)  # m², of the squared distances to the route's segments
    speed_noise: float = param(1.0, ge=1e-3, le=100)     # m/s per step: the others' constant-velocity noise (std)
    # what the env shows and takes (``cagefree.envs.highway``); the planners need the defaults
    observation: str = param("absolute", choices=OBSERVATIONS)  # "relative": highway-env's own normalised Kinematics
    action: str = param("continuous", choices=ACTIONS)   # "discrete_meta": highway-env's DiscreteMetaAction

    @property
    def others(self) -> int:
        return self.vehicles - 1

    @property
    def state_dim(self) -> int:
        """4 (ego) + 4 per other vehicle + 2 per route point."""
        return 4 + 4 * self.others + 2 * self.reference_points

    @property
    def observation_dim(self) -> int:
        """The adapter's observation: the Kinematics rows (vehicles × 7), the route points (× 2), time."""
        return len(FEATURES) * self.vehicles + 2 * self.reference_points + 1


def split_state(x, params: HighwayParams):
    """x (n,) -> ego (4,), others (P, 4) as (px, py, vx, vy), route points (K, 2)."""
    P, K = params.others, params.reference_points
    return x[:4], x[4:4 + 4 * P].reshape(P, 4), x[4 + 4 * P:].reshape(K, 2)


def dynamics(x, u, ego: EgoParams, params: HighwayParams, xp: Any = jnp):
    """One env step: the ego by ``ego_step``, the others at constant velocity, the route fixed."""
    me, others, route = split_state(x, params)
    moved = xp.concatenate([others[:, :2] + others[:, 2:] * ego.dt, others[:, 2:]], axis=1)
    return xp.concatenate([ego_step(me, u, ego, xp), moved.ravel(), route.ravel()])


def route_distance2(position, route, xp: Any = jnp):
    """Squared distances (K − 1,) of a position (2,) to the route's segments (route (K, 2)); the first and
    the last segment extend as rays, so that the route goes on straight past its points."""
    start, along = route[:-1], route[1:] - route[:-1]
    length2 = xp.sum(along ** 2, axis=1) + 1e-9
    fraction = xp.sum((position - start) * along, axis=1) / length2
    inner = xp.arange(len(along))
    fraction = xp.where(inner > 0, xp.maximum(fraction, 0.0), fraction)
    fraction = xp.where(inner < len(along) - 1, xp.minimum(fraction, 1.0), fraction)
    return xp.sum((position - start - fraction[:, None] * along) ** 2, axis=1)


def state_cost(x, params: HighwayParams, xp: Any = jnp):
    """Route tracking (a soft minimum of the squared distances to the route's segments), speed tracking and
    the smooth collision term, -> ()."""
    me, others, route = split_state(x, params)
    d2 = route_distance2(me[:2], route, xp)
    tau = params.softmin_temperature
    shift = xp.min(d2)
    track = shift - tau * xp.log(xp.sum(xp.exp(-(d2 - shift) / tau)))
    gaps = xp.sum((others[:, :2] - me[:2]) ** 2, axis=1)
    collision = xp.sum(xp.exp(-gaps / (2 * params.collision_scale ** 2)))
    return (0.5 * params.tracking_weight * track + 0.5 * params.speed_weight * (me[3] - params.target_speed) ** 2
            + params.collision_weight * collision)


def stage_cost(x, u, params: HighwayParams, xp: Any = jnp):
    """``state_cost`` + ½ uᵀ diag(control_weights) u, -> ()."""
    return state_cost(x, params, xp) + 0.5 * xp.sum(xp.asarray(params.control_weights) * xp.asarray(u) ** 2)


def state_from_observation(observation, params: HighwayParams) -> tuple[Any, float]:
    """The adapter's observation -> (x (n,), time in s) (NumPy). Absent vehicles go to ``FAR``."""
    obs = np.asarray(observation, np.float64)
    if obs.shape != (params.observation_dim,):
        raise ValueError(f"observation must have shape ({params.observation_dim},), got {obs.shape}")
    rows = obs[:len(FEATURES) * params.vehicles].reshape(params.vehicles, len(FEATURES))
    route = obs[len(FEATURES) * params.vehicles:-1]
    present, x, y, vx, vy, c, s = rows.T
    heading = math.atan2(s[0], c[0])
    me = np.array([x[0], y[0], heading, vx[0] * c[0] + vy[0] * s[0]])
    far = FAR + 50.0 * np.arange(params.others)
    others = np.stack([np.where(present[1:] > 0.5, x[1:], far), np.where(present[1:] > 0.5, y[1:], FAR),
                       np.where(present[1:] > 0.5, vx[1:], 0.0), np.where(present[1:] > 0.5, vy[1:], 0.0)], axis=1)
    return np.concatenate([me, others.ravel(), route]).astype(np.float32), float(obs[-1])


@dataclass(frozen=True)
class HighwayModel:
    """What the trajectory planners know of a highway-env scene: the ego's exact kinematics, the other
    vehicles at constant velocity with Gaussian velocity noise (their truth is highway-env's IDM/MOBIL
    drivers), and our cost. A ``cagefree.protocols.SampledNoiseModel`` (PETS samples the same Gaussian:
    the true drivers' noise is not available)."""

    ego: EgoParams
    params: HighwayParams
    action_dim: int = 2

    @property
    def dt(self) -> float:
        return self.ego.dt

    @property
    def action_low(self):
        return np.full(2, -1.0, np.float32)

    @property
    def action_high(self):
        return np.full(2, 1.0, np.float32)

    @property
    def noise_cov(self):
        """W: tiny on the ego and the route (known), speed_noise² on the others' velocities, (n, n)."""
        p = self.params
        others = jnp.tile(jnp.array([1e-4, 1e-4, p.speed_noise ** 2, p.speed_noise ** 2]), p.others)
        return jnp.diag(jnp.concatenate([jnp.full(4, 1e-6), others, jnp.full(2 * p.reference_points, 1e-6)]))

    def split_observation(self, observation):
        return state_from_observation(observation, self.params)

    def dynamics(self, x, u, t):
        return dynamics(x, u, self.ego, self.params)

    def cost(self, x, u, t):
        return stage_cost(x, u, self.params)

    def terminal_cost(self, x, t):
        return state_cost(x, self.params)

    def sample_true_noise(self, key, shape: tuple[int, ...]):
        n = self.params.state_dim
        return jax.random.normal(key, (*shape, n)) * jnp.sqrt(jnp.diagonal(self.noise_cov))
