"""Functional ``cagefree/PedestrianCrossing-v0``: the same MDP as ``cagefree.envs.pedestrian_crossing`` (see
its docstring for the observation, action, reward and ``info``), stepped by ``cagefree.models.pedestrian_crossing``.

Noise per step: one draw of the true Gaussian-mixture noise, (6,): ``pc.true_noise`` of 6 standard normals and a
sign, the sign taken from a seventh normal (a fair ±1, as ``model.sample_true_noise`` draws it; one random call
per step instead of two: random bits bound this env's speed).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from cagefree.functional._base import FunctionalEnv, FunctionalParams, box
from cagefree.models import pedestrian_crossing as pc


@struct.dataclass
class PedestrianCrossingState:
    time: jax.Array            # steps taken
    x: jax.Array               # (6,) true joint state (rx, ry, v, heading, px, py)
    min_separation: jax.Array  # m, so far this episode


class PedestrianCrossing(FunctionalEnv):
    pomdp_id = "cagefree/PedestrianCrossing-v0"
    params_class = pc.PedestrianCrossingParams

    def model(self, params: FunctionalParams) -> pc.PedestrianCrossingModel:
        return pc.PedestrianCrossingModel(params.scenario)

    def initial(self, key, params):
        p = params.scenario
        ped = jax.random.uniform(key, (2,), minval=jnp.asarray(p.pedestrian_start_low),
                                 maxval=jnp.asarray(p.pedestrian_start_high))
        x = jnp.concatenate([jnp.asarray(p.robot_start, ped.dtype), ped])
        state = PedestrianCrossingState(time=jnp.asarray(0, jnp.int32), x=x,
                                        min_separation=pc.separation(x, p))
        return self._obs(state, p), state

    def sample_noise(self, key, state, params):
        z = jax.random.normal(key, (7,))
        return pc.true_noise(z[:6], jnp.where(z[6] >= 0.0, 1.0, -1.0), params.scenario, self.model(params).offset_ratio)

    def apply(self, state, action, noise, params):
        p = params.scenario
        t = state.time * p.dt
        cost = pc.stage_cost(state.x, action, t, p)
        x = pc.dynamics(state.x, action, p) + noise
        time = state.time + 1
        sep = pc.separation(x, p)
        collided = sep < 0.0
        terminated = jnp.logical_and(collided, p.terminate_on_collision)
        t_next = time * p.dt
        ends = jnp.logical_or(terminated, time >= p.max_steps)
        cost = cost + jnp.where(ends, pc.terminal_cost(x, t_next, p), 0.0)
        nxt = PedestrianCrossingState(time=time, x=x, min_separation=jnp.minimum(state.min_separation, sep))
        info = {"cost": collided.astype(jnp.float32), "separation": sep, "min_separation": nxt.min_separation,
                "tracking_error": pc.tracking_error(x, t_next, p), "state": x,
                "is_success": nxt.min_separation >= 0.0}
        return self._obs(nxt, p), nxt, -cost, terminated, info

    @staticmethod
    def _obs(state: PedestrianCrossingState, p) -> jax.Array:
        return jnp.append(state.x, state.time * p.dt).astype(jnp.float32)

    def action_space(self, params):
        p = params.scenario
        return box(p.action_low, p.action_high)

    def observation_space(self, params):
        p = params.scenario
        high = jnp.full(7, jnp.inf).at[6].set(p.max_steps * p.dt)
        return box(-high.at[6].set(0.0), high)
