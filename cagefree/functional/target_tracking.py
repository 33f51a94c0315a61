"""Functional ``cagefree/RangeOnlyTracking-v0``: the same MDP as ``cagefree.envs.target_tracking`` (see its
docstring for the observation, action, reward and ``info``), stepped by ``cagefree.models.target_tracking``.
Its belief id ``cagefree/RangeOnlyTrackingBelief-v0`` composes it with ``TrackingFilter``'s pure functions.

Targets start from the fixed layout of ``layout_seed`` (the class env's NumPy draw, a constant here) unless
``randomize_layout``, then from uniforms of the reset key. Noise per step: standard normals (2, K, 2), the
targets' Brownian increments (scaled by sqrt(Q·dt)) and the sensor noise (scaled by sqrt(R(p⁺, q⁺))).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cagefree.functional._base import FunctionalEnv, FunctionalParams, box
from cagefree.models import target_tracking as tt


@struct.dataclass
class RangeOnlyTrackingState:
    time: jax.Array     # steps taken
    robot: jax.Array    # (2,) robot position p, m
    targets: jax.Array  # (K, 2) true target positions q, m
    ranges: jax.Array   # (K,) ranges measured at the end of the last step (zeros at t = 0), m


class RangeOnlyTracking(FunctionalEnv):
    pomdp_id = "cagefree/RangeOnlyTracking-v0"
    params_class = tt.TargetTrackingParams

    def model(self, params: FunctionalParams) -> tt.TargetTrackingModel:
        return tt.TargetTrackingModel(params.scenario)

    def initial(self, key, params):
        p = params.scenario
        dtype = jnp.asarray(0.0).dtype  # JAX's default float
        if p.randomize_layout:
            targets = p.layout_from_unit(jax.random.uniform(key, (p.num_targets, 2), dtype))
        else:
            targets = jnp.asarray(p.layout(np.random.default_rng(p.layout_seed)), dtype)
        state = RangeOnlyTrackingState(time=jnp.asarray(0, jnp.int32), robot=jnp.asarray(p.robot_start, dtype),
                                       targets=targets, ranges=jnp.zeros(p.num_targets, dtype))
        return self._obs(state, p), state

    def sample_noise(self, key, state, params):
        return jax.random.normal(key, (2, *state.targets.shape), state.targets.dtype)

    def apply(self, state, action, noise, params):
        p = params.scenario
        robot = tt.robot_motion(state.robot, action, p.dt)
        targets = state.targets + jnp.sqrt(p.target_diffusion * p.dt) * noise[0]
        v = jnp.sqrt(tt.noise_variance(robot, targets, p))[:, None] * noise[1]
        nxt = RangeOnlyTrackingState(time=state.time + 1, robot=robot, targets=targets,
                                     ranges=tt.measure(robot, targets, v))
        reward = -tt.control_cost(action, p) * p.dt
        info = {"state": jnp.concatenate([robot, targets.ravel()]), "cost": jnp.asarray(0.0, jnp.float32)}
        return self._obs(nxt, p), nxt, reward, jnp.asarray(False), info

    @staticmethod
    def _obs(state: RangeOnlyTrackingState, p: tt.TargetTrackingParams) -> jax.Array:
        t = (state.time * p.dt)[None]
        return jnp.concatenate([state.robot, state.ranges, t.astype(state.robot.dtype)]).astype(jnp.float32)

    def action_space(self, params):
        u = params.scenario.u_max
        return box(jnp.full(2, -u), jnp.full(2, u))

    def observation_space(self, params):
        p = params.scenario
        K = p.num_targets
        low = jnp.concatenate([jnp.full(2, -jnp.inf), jnp.zeros(K + 1)])
        high = jnp.full(2 + K + 1, jnp.inf).at[-1].set(p.max_steps * p.dt)
        return box(low, high)
