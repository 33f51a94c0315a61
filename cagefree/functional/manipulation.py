"""Functional ``cagefree/ObjectManipulation-v0``: the MDP of ``cagefree.envs.manipulation`` (see its docstring for
the observation, action, reward and ``info``), stepped by ``cagefree.models.manipulation``.

Which truth: the Gymnasium id ``cagefree/ObjectManipulation-v0`` simulates the plate in pymunk (its default
``physics="pymunk"``); this functional env always steps ``manipulation.euler_step``, the explicit-Euler rigid-body
ODE at dtc that ``tests/test_manipulation.py`` shows equal to pymunk to 1e-9 (the ``physics`` key is accepted
and ignored here). The class env with ``physics="euler"`` steps the same function, so the two agree to float
rounding (``tests/test_functional_manipulation.py``); against pymunk's truth they agree to the 1e-9 of that test
(measured: ≤ 2e-13 in the state and ≤ 7e-13 in the noise-free reading, accelerations included, over 100 steps
in float64), so observations match pymunk's to float32 rounding.
``cagefree/ObjectManipulationBelief-v0`` composes this env with ``ManipulationFilter``'s pure functions.

Noise: at reset, the plate (``ManipulationParams.sample_parameters``, with ``randomize_parameters``) and the
reset reading's N(0, I) (9,); per step, the reading's N(0, I) (9,), scaled by √diag(``sensor_noise``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from cagefree.functional._base import FunctionalEnv, FunctionalParams, box
from cagefree.models import manipulation as mp


@struct.dataclass
class ObjectManipulationState:
    time: jax.Array  # steps taken
    x: jax.Array     # (11,) true state (px, py, θ ∈ [0, 2π), vx, vy, ω, m, J, rx, ry, µ)


class ObjectManipulation(FunctionalEnv):
    pomdp_id = "cagefree/ObjectManipulation-v0"
    params_class = mp.ManipulationParams

    def model(self, params: FunctionalParams) -> mp.ManipulationModel:
        return mp.ManipulationModel(params.scenario)

    def initial(self, key, params):
        p = params.scenario
        k_plate, k_noise = jax.random.split(key)
        plate = p.sample_parameters(k_plate) if p.randomize_parameters else None
        x = mp.initial_state(p, plate, jnp)
        accel = mp.com_acceleration(x, jnp.zeros(mp.ACTION_DIM, x.dtype))  # u = 0: friction only
        state = ObjectManipulationState(time=jnp.asarray(0, jnp.int32), x=x)
        return self._obs(state, accel, self.sample_noise(k_noise, state, params), p), state

    def sample_noise(self, key, state, params):
        return jax.random.normal(key, (mp.SENSOR_DIM,), state.x.dtype)

    def apply(self, state, action, noise, params):
        p = params.scenario
        reward = -mp.belief_cost(state.x, jnp.zeros((mp.STATE_DIM, mp.STATE_DIM), state.x.dtype), action, p) * p.dt
        x, accel = mp.euler_step(state.x, action.astype(state.x.dtype), p)
        nxt = ObjectManipulationState(time=state.time + 1, x=x)
        residual = mp.residual_norm(x, p)
        info = {"state": x, "residual_norm": residual, "cost": jnp.zeros((), jnp.float32),
                "is_success": residual < p.success_residual}
        return self._obs(nxt, accel, noise, p), nxt, reward, jnp.asarray(False), info

    @staticmethod
    def _obs(state: ObjectManipulationState, accel: jax.Array, noise: jax.Array, p) -> jax.Array:
        """The noisy reading (9,) and t, float32 (10,)."""
        reading = mp.attachment_reading(state.x, accel) + jnp.sqrt(jnp.asarray(p.sensor_noise, noise.dtype)) * noise
        return jnp.append(reading, state.time * p.dt).astype(jnp.float32)

    def action_space(self, params):
        p = params.scenario
        return box(jnp.full(mp.ACTION_DIM, -p.u_max), jnp.full(mp.ACTION_DIM, p.u_max))

    def observation_space(self, params):
        p = params.scenario
        high = jnp.full(mp.SENSOR_DIM + 1, jnp.inf).at[-1].set(p.max_steps * p.dt)
        return box(-high.at[-1].set(0.0), high)
