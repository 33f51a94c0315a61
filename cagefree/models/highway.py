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
# The planners' model of a highway-env scene (a cagefree.protocols.CurvatureModel).
# ----------------------------------------------------------------------------------------------

FEATURES = ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h")  # the Kinematics observation the adapter asks for
ADAPTER_SET_KEYS = frozenset({"action", "observation"})  # highway-env config keys the adapter sets itself
OBSERVATIONS = ("absolute", "relative")   # HighwayParams.observation; the planners read "absolute"
ACTIONS = ("continuous", "discrete_meta")  # HighwayParams.action; the planners drive "continuous"
PREDICTIONS = ("idm", "constant_velocity")  # HighwayParams.prediction: how the model moves the other vehicles
FAR = 1.0e3  # m: where absent vehicles are put, so that their collision term vanishes
SPEED_EPS = 0.1  # m/s: a vehicle's direction is v / sqrt(|v|² + eps²) (0 for a standing or absent one)


@dataclass(frozen=True)
class HighwayParams(Validated):
    """The adapter's own keys (highway-env's keys go to highway-env). Defaults are ours (*chosen*) except the
    ``idm_*`` ones, which are highway-env's ``IDMVehicle`` constants (the adapter sets the intersection's)."""

    max_steps: int = param(10**6, ge=1, le=10**6)        # the adapter truncates here (highway-env's duration first)
    vehicles: int = param(5, ge=2, le=50)                # rows of the Kinematics observation, the ego included
    reference_points: int = param(6, ge=3, le=100)       # points of the route in the observation
    reference_spacing: float = param(6.0, ge=0.1, le=1e3)  # m between them (the first one spacing behind the ego)
    target_speed: float = param(10.0, ge=0, le=1e3)      # m/s
    tracking_weight: float = param(1.0, ge=0, le=1e6)    # on the (soft) squared distance to the route's segments, 1/m²
    speed_weight: float = param(0.5, ge=0, le=1e6)       # on (v − target)², s²/m²
    control_weights: tuple[float, float] = param((0.2, 0.2), gt=0, le=1e6)  # on the [-1, 1] actions (throttle, steer)
    # collision: w · mean over the step's sub-step segments of Σ_j exp(−q_j / 2), q_j the closest approach on the
    # segment in the other vehicle's frame, q = (along / collision_length)² + (across / collision_width)²
    collision_weight: float = param(100.0, ge=0, le=1e6)
    collision_length: float = param(6.0, ge=0.01, le=1e3)   # m, along the other vehicle's heading
    collision_width: float = param(2.2, ge=0.01, le=1e3)    # m, across it (2-m wide cars touch at 2 m)
    collision_sweep: bool = True   # closest approach along the ego's sub-steps; False: at the knots only
    road_edges: tuple[float, float] | None = param(None, ge=-1e5, le=1e5)  # m, (low, high) y of a straight road's
    # edges (x along it); None: no road term. The ego's centre pays edge_weight · (excess)² beyond
    # edges ∓ edge_margin
    road_heading: float | None = param(None, ge=-10, le=10)  # rad, a straight road's direction (None: not known).
    # Where known, the others' velocity across it decays with lane_change_time: a car changing lanes settles in
    # the next lane instead of going on diagonally
    lane_change_time: float = param(1.0, gt=0, le=100)   # s
    lateral_weight: float = param(0.0, ge=0, le=1e6)     # s²/m²: ½ w (v sin(ψ − road_heading))², the ego's
    # velocity across a known road_heading (a knot reached at a steep heading swerves across lanes before the next)
    edge_weight: float = param(100.0, ge=0, le=1e6)      # 1/m²
    edge_margin: float = param(1.0, ge=0, le=100)        # m
    softmin_temperature: float = param(0.25, ge=1e-3, le=1e6)  # m², of the squared distances to the route's segments
    speed_noise: float = param(1.0, ge=1e-3, le=100)     # m/s per step: the others' velocity noise (std)
    prediction: str = param("idm", choices=PREDICTIONS)  # the others' mean motion (see ``others_substep``)
    idm_acc_max: float = param(6.0, gt=0, le=100)        # m/s², IDMVehicle.ACC_MAX
    idm_comfort_acc_max: float = param(3.0, gt=0, le=100)   # m/s², COMFORT_ACC_MAX
    idm_comfort_acc_min: float = param(-5.0, ge=-100, lt=0)  # m/s², COMFORT_ACC_MIN
    idm_distance_wanted: float = param(10.0, ge=0, le=1e3)  # m, DISTANCE_WANTED (centre to centre)
    idm_time_wanted: float = param(1.5, ge=0, le=100)    # s, TIME_WANTED
    idm_delta: float = param(4.0, gt=0, le=100)          # DELTA
    others_target_speed: float = param(21.0, ge=0, le=1e3)  # m/s: an other vehicle's IDM target speed is
    # max(its speed, this) (its own target is not observed; highway-fast draws 21-24 m/s)
    leader_lateral: float = param(3.0, gt=0, le=100)     # m: a vehicle this close across the heading is in the lane
    # (highway-env: half a 4-m lane + its 1-m margin)
    # what the env shows and takes (``cagefree.envs.highway``); the planners need the defaults
    observation: str = param("absolute", choices=OBSERVATIONS)  # "relative": highway-env's own normalised Kinematics
    action: str = param("continuous", choices=ACTIONS)   # "discrete_meta": highway-env's DiscreteMetaAction

    def check(self) -> None:
        if self.road_edges is not None and not self.road_edges[0] + 2 * self.edge_margin < self.road_edges[1]:
            raise ValueError(f"road_edges must be increasing and wider than 2 edge_margin ({self.edge_margin}), "
                             f"got {self.road_edges}")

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


def _direction(velocity, xp):
    """Unit-ish heading (..., 2) of velocities (..., 2): v / sqrt(|v|² + eps²); and the smoothed speed."""
    speed = xp.sqrt(xp.sum(velocity ** 2, axis=-1) + SPEED_EPS ** 2)
    return velocity / speed[..., None], speed


def idm_acceleration(me, others, params: HighwayParams, xp: Any = jnp):
    """highway-env's IDM acceleration (``IDMVehicle.acceleration``, clipped to ±ACC_MAX) of every other vehicle,
    (P,): a_c (1 − (v / v₀)^δ) − a_c (d* / d)², d* = d₀ + v τ + v Δv / (2√(a_c |b|)), Δv the speed towards its
    leader projected on its heading, d the centre distance along it. Its leader is the nearest vehicle (the ego
    included) ahead within ``leader_lateral`` across its heading (highway-env: in its lane); with several such
    the most braking term is kept (the nearest, in practice). v₀ = max(v, ``others_target_speed``)."""
    p = params
    e, _ = _direction(others[:, 2:], xp)
    speed = xp.sum(others[:, 2:] * e, axis=1)                     # v · e (= |v| up to eps)
    ego_velocity = me[3] * xp.stack([xp.cos(me[2]), xp.sin(me[2])])
    positions = xp.concatenate([me[None, :2], others[:, :2]])     # (P + 1, 2): ego first
    velocities = xp.concatenate([ego_velocity[None], others[:, 2:]])
    rel = positions[None, :, :] - others[:, None, :2]             # (P, P + 1): from follower j to candidate i
    along = xp.sum(rel * e[:, None, :], axis=2)
    across = rel[..., 0] * e[:, None, 1] - rel[..., 1] * e[:, None, 0]
    P = others.shape[0]
    not_self = ~np.eye(P, P + 1, 1, dtype=bool)
    leader = not_self & (along > 0) & (xp.abs(across) < p.leader_lateral)
    d = xp.where(leader, along, 1.0)
    dv = xp.sum((others[:, None, 2:] - velocities[None]) * e[:, None, :], axis=2)
    ab = -p.idm_comfort_acc_max * p.idm_comfort_acc_min
    d_star = p.idm_distance_wanted + speed[:, None] * (p.idm_time_wanted + dv / (2 * math.sqrt(ab)))
    braking = xp.max(xp.where(leader, (d_star / d) ** 2, 0.0), axis=1)
    target = xp.maximum(speed, p.others_target_speed)
    free = 1.0 - (xp.maximum(speed, 0.0) / xp.maximum(target, 1e-2)) ** p.idm_delta
    return xp.clip(p.idm_comfort_acc_max * (free - braking), -p.idm_acc_max, p.idm_acc_max)


def others_substep(me, others, dt: float, params: HighwayParams, xp: Any = jnp):
    """The other vehicles over one sub-step of dt s, (P, 4): along their heading, the speed changed by the IDM
    acceleration (``prediction="idm"``; Euler from the sub-step's start as highway-env integrates) or kept
    (``"constant_velocity"``). A lane change under way (velocity across a known ``road_heading``) settles in the
    next lane; new lane changes (MOBIL) are not predicted: the velocity noise covers them."""
    moved = others[:, :2] + others[:, 2:] * dt
    if params.prediction == "constant_velocity":
        return xp.concatenate([moved, others[:, 2:]], axis=1)
    e, _ = _direction(others[:, 2:], xp)
    velocity = others[:, 2:] + e * (idm_acceleration(me, others, params, xp) * dt)[:, None]
    if params.road_heading is not None:  # a lane change ends in the next lane (an exponential, highway-env's
        # steering controller settles in about a second)
        across = np.array([-math.sin(params.road_heading), math.cos(params.road_heading)])
        lateral = velocity @ across
        velocity = velocity - (lateral * min(dt / params.lane_change_time, 1.0))[:, None] * across
    return xp.concatenate([moved, velocity], axis=1)


def substeps(x, u, ego: EgoParams, params: HighwayParams, xp: Any = jnp):
    """The scene over one env step, sub-step by sub-step: (ego (S + 1, 4), others (S + 1, P, 4)) from x to
    the next knot (S = ``ego.substeps``; a ``lax.scan`` in JAX)."""
    me, others, _ = split_state(x, params)
    acceleration, steering = action_to_controls(u, ego, xp)
    dt = 1.0 / ego.simulation_frequency

    def step(carry):
        me, others = carry
        return ego_substep(me, acceleration, steering, ego, xp), others_substep(me, others, dt, params, xp)

    if xp is jnp:
        dtype = jnp.result_type(jnp.asarray(x).dtype, jnp.float32)
        carry = (jnp.asarray(me, dtype), jnp.asarray(others, dtype))

        def body(c, _):
            nxt = tuple(a.astype(dtype) for a in step(c))
            return nxt, nxt

        _, (mes, os) = jax.lax.scan(body, carry, None, length=ego.substeps)
        return jnp.concatenate([carry[0][None], mes]), jnp.concatenate([carry[1][None], os])
    mes, os = [me], [others]
    for _ in range(ego.substeps):
        me, others = step((me, others))
        mes.append(me)
        os.append(others)
    return xp.stack(mes), xp.stack(os)


def dynamics(x, u, ego: EgoParams, params: HighwayParams, xp: Any = jnp):
    """One env step: the ego by its exact kinematics, the others by ``others_substep``, the route fixed."""
    mes, os = substeps(x, u, ego, params, xp)
    return xp.concatenate([mes[-1], os[-1].ravel(), split_state(x, params)[2].ravel()])


def route_distance2(position, route, xp: Any = jnp):
    """Squared distances (K − 1,) of a position (2,) to the route's segments (route (K, 2)); the first and
    the last segment extend as rays, so that the route goes on straight past its points."""
    return xp.sum(route_residuals(position, route, xp) ** 2, axis=1)


def route_residuals(position, route, xp: Any = jnp):
    """Offsets (K − 1, 2) of a position (2,) from its projections on the route's segments."""
    start, along = route[:-1], route[1:] - route[:-1]
    length2 = xp.sum(along ** 2, axis=1) + 1e-9
    fraction = xp.sum((position - start) * along, axis=1) / length2
    inner = xp.arange(len(along))
    fraction = xp.where(inner > 0, xp.maximum(fraction, 0.0), fraction)
    fraction = xp.where(inner < len(along) - 1, xp.minimum(fraction, 1.0), fraction)
    return position - start - fraction[:, None] * along


def collision_metric(others, params: HighwayParams, xp: Any = jnp):
    """Q (P, 2, 2) with q = dᵀ Q d = (d · e / length)² + (d × e / width)² in each other vehicle's frame (e its
    heading from its velocity; a standing vehicle gets the narrow, isotropic (|d| / width)²)."""
    e, _ = _direction(others[:, 2:], xp)
    lo, wi = params.collision_length, params.collision_width
    return (xp.eye(2) / wi ** 2)[None] + (1.0 / lo ** 2 - 1.0 / wi ** 2) * e[:, :, None] * e[:, None, :]


def swept_q(ego_positions, other_positions, Q, xp: Any = jnp):
    """Closest approach (S, P) on each of the S segments between consecutive sub-step positions, relative
    motion linear along a segment: q(τ) = (d₀ + τδ)ᵀ Q (d₀ + τδ) minimised in closed form over τ ∈ [0, 1].
    ego_positions (S + 1, 2), other_positions (S + 1, P, 2), Q (P, 2, 2)."""
    d = ego_positions[:, None, :] - other_positions               # (S + 1, P, 2)
    d0, delta = d[:-1], d[1:] - d[:-1]
    Qd0 = xp.einsum("pij,spj->spi", Q, d0)
    Qdelta = xp.einsum("pij,spj->spi", Q, delta)
    a = xp.sum(delta * Qdelta, axis=2)
    b = xp.sum(d0 * Qdelta, axis=2)
    c = xp.sum(d0 * Qd0, axis=2)
    tau = xp.clip(-b / (a + 1e-9), 0.0, 1.0)
    return c + 2 * tau * b + tau ** 2 * a


def point_q(position, others, params: HighwayParams, xp: Any = jnp):
    """q (P,) of a position (2,) to the others' centres in their frames."""
    d = position[None] - others[:, :2]
    return xp.einsum("pi,pij,pj->p", d, collision_metric(others, params, xp), d)


def collision_q(x, u, ego: EgoParams, params: HighwayParams, xp: Any = jnp):
    """The collision term's q values of a stage: (S, P) closest approaches along the step's sub-step segments
    (``collision_sweep``), else (1, P) at the knot."""
    _, others, _ = split_state(x, params)
    if not params.collision_sweep:
        return point_q(x[:2], others, params, xp)[None]
    mes, os = substeps(x, u, ego, params, xp)
    return swept_q(mes[:, :2], os[:, :, :2], collision_metric(others, params, xp), xp)


Q_CUTOFF = 60.0  # q beyond which the collision term is 0 (exp(−30) ≈ 1e-13 there): float32 denormals far below
# it made the Riccati sweep ~30× slower


def _bump(q, xp):
    """exp(−q/2) for q < Q_CUTOFF, else 0."""
    return xp.where(q < Q_CUTOFF, xp.exp(-0.5 * xp.minimum(q, Q_CUTOFF)), 0.0)


def _collision(q, params: HighwayParams, xp):
    return params.collision_weight * xp.sum(_bump(q, xp)) / q.shape[0]


def _track(x, params: HighwayParams, xp):
    """½ w · soft minimum of the squared distances to the route's segments."""
    me, _, route = split_state(x, params)
    d2 = route_distance2(me[:2], route, xp)
    tau = params.softmin_temperature
    shift = xp.min(d2)
    return 0.5 * params.tracking_weight * (shift - tau * xp.log(xp.sum(xp.exp(-(d2 - shift) / tau))))


def _edge_excess(x, params: HighwayParams, xp):
    """How far (m) the ego's centre is past the road's edges less the margin, (2,) (low side, high side)."""
    if params.road_edges is None:
        return xp.zeros(2)
    lo, hi = params.road_edges
    y = x[1]
    return xp.stack([xp.maximum(lo + params.edge_margin - y, 0.0), xp.maximum(y - hi + params.edge_margin, 0.0)])


def _lateral_velocity(x, params: HighwayParams, xp):
    """The ego's velocity across a known ``road_heading`` (m/s; 0 where it is None), -> ()."""
    if params.road_heading is None:
        return xp.zeros(())
    return x[3] * xp.sin(x[2] - params.road_heading)


def _exact_quadratic_terms(x, params: HighwayParams, xp):
    """Speed tracking and the road edges (piecewise quadratic in x), -> ()."""
    return (0.5 * params.speed_weight * (x[3] - params.target_speed) ** 2
            + params.edge_weight * xp.sum(_edge_excess(x, params, xp) ** 2))


def _smooth_state_cost(x, params: HighwayParams, xp):
    """Route tracking, speed tracking, the road edges and the lateral velocity, -> ()."""
    return (_track(x, params, xp) + _exact_quadratic_terms(x, params, xp)
            + 0.5 * params.lateral_weight * _lateral_velocity(x, params, xp) ** 2)


def state_cost(x, params: HighwayParams, xp: Any = jnp):
    """The terminal cost: route and speed tracking, the road edges and the collision term at the knot, -> ()."""
    return _smooth_state_cost(x, params, xp) + _collision(point_q(x[:2], split_state(x, params)[1], params, xp)[None],
                                                          params, xp)


def stage_cost(x, u, ego: EgoParams, params: HighwayParams, xp: Any = jnp):
    """Route and speed tracking and the road edges at the knot, the collision term along the step
    (``collision_q``) and ½ uᵀ diag(control_weights) u, -> ()."""
    return (_smooth_state_cost(x, params, xp) + _collision(collision_q(x, u, ego, params, xp), params, xp)
            + 0.5 * xp.sum(xp.asarray(params.control_weights) * xp.asarray(u) ** 2))


def _gauss_newton(x, u, ego: EgoParams, params: HighwayParams):
    """Gauss-Newton Hessian of ``stage_cost`` (u given) or ``state_cost`` (u None) in (x[, u]). Kept: the
    speed, edge and control terms exactly (piecewise quadratic); route tracking as w Σ_i π_i J_iᵀJ_i (π the
    soft minimum's weights, J_i the Jacobian of the offset from segment i); the lateral velocity r as
    w ∇r∇rᵀ; the collision term as Σ φ''(q) ∇q∇qᵀ, φ(q) = w exp(−q/2) / S. Dropped: the soft minimum's mixing
    −(w/2τ) Cov_π(∇d²_i) (NSD), the offsets' own curvature w Σ_i π_i Σ_c r_ic ∇²r_ic, the lateral velocity's
    w r ∇²r, and φ'(q) ∇²q (NSD: φ' < 0, q convex in the relative position). JAX only."""
    n = x.shape[0]
    z = x if u is None else jnp.concatenate([x, u])

    def features(z):
        xs = z[:n]
        me, others, route = split_state(xs, params)
        r = route_residuals(me[:2], route, jnp)
        q = (point_q(xs[:2], others, params, jnp)[None] if u is None
             else collision_q(xs, z[n:], ego, params, jnp))
        return r, q, _lateral_velocity(xs, params, jnp)

    (r, q, _), (Jr, Jq, Jl) = features(z), jax.jacfwd(features)(z)
    d2 = jnp.sum(r ** 2, axis=1)
    pi = jax.nn.softmax(-d2 / params.softmin_temperature)
    H = params.tracking_weight * jnp.einsum("k,kci,kcj->ij", pi, Jr, Jr)
    phi2 = params.collision_weight * 0.25 * _bump(q, jnp) / q.shape[0]
    H = H + jnp.einsum("sp,spi,spj->ij", phi2, Jq, Jq) + params.lateral_weight * jnp.outer(Jl, Jl)
    H = H.at[:4, :4].add(jax.hessian(lambda y: _exact_quadratic_terms(y, params, jnp))(x[:4]))
    if u is not None:
        H = H.at[n:, n:].add(jnp.diag(jnp.asarray(params.control_weights, H.dtype)))
    return H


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
    vehicles' IDM mean (``others_substep``) with Gaussian velocity noise (their truth is highway-env's IDM/MOBIL
    drivers), our cost and its Gauss-Newton Hessians (a ``cagefree.protocols.CurvatureModel``, so the iLQG
    family skips the PSD projection's eigendecompositions) and a ``SampledNoiseModel`` (PETS samples the same
    Gaussian: the true drivers' noise is not available)."""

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
        return stage_cost(x, u, self.ego, self.params)

    def terminal_cost(self, x, t):
        return state_cost(x, self.params)

    def cost_hessian(self, x, u, t):
        return _gauss_newton(x, u, self.ego, self.params)

    def terminal_cost_hessian(self, x, t):
        return _gauss_newton(x, None, self.ego, self.params)

    def sample_true_noise(self, key, shape: tuple[int, ...]):
        n = self.params.state_dim
        return jax.random.normal(key, (*shape, n)) * jnp.sqrt(jnp.diagonal(self.noise_cov))
