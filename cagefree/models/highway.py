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

import jax.numpy as jnp

from cagefree.config import Validated, param


@dataclass(frozen=True)
class EgoParams(Validated):
    """The ego's kinematics as a highway-env config sets them (defaults: highway-env's ``Vehicle`` and
    ``ContinuousAction``)."""

    length: float = param(5.0, gt=0)                                   # m, Vehicle.LENGTH
    acceleration_range: tuple[float, float] = param((-5.0, 5.0))       # m/s², ContinuousAction.ACCELERATION_RANGE
    steering_range: tuple[float, float] = param((-math.pi / 4, math.pi / 4))  # rad, STEERING_RANGE
    min_speed: float = param(-40.0)                                    # m/s, Vehicle.MIN_SPEED
    max_speed: float = param(40.0)                                     # m/s, Vehicle.MAX_SPEED
    simulation_frequency: int = param(15, ge=1)                        # Hz, sub-steps per second
    policy_frequency: int = param(1, ge=1)                             # Hz, env steps per second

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
    """One env step (``substeps`` sub-steps, the action held): x (4,), action (2,) in [-1, 1] -> x⁺ (4,)."""
    acceleration, steering = action_to_controls(action, params, xp)
    for _ in range(params.substeps):
        x = ego_substep(x, acceleration, steering, params, xp)
    return x
