"""Functional ``cagefree/MotionCommunication-v0``: the same MDP as ``cagefree.envs.motion_communication`` (see its
docstring for the observation, action, reward and ``info``), stepped by ``models.motion_communication.true_step``
in float32 as the class env steps it. Its belief id ``cagefree/MotionCommunicationBelief-v0`` composes it with
the MHEKF's pure functions (``MotionCommunicationFilter.functional_*``), the first lap fitted in JAX
(``models.motion_communication.fit_class_poses_jax``; the class env fits it with SciPy).

Reset: the true class uniformly (``class_sampling: seed`` has no seed to follow here: it draws uniformly too),
the receiver's pose (``pose_from_unit_draws``), then the first lap with the receiver stationary, as the class
env plays it. Noise per step: standard normal draws ``process`` (9,) and ``pixel`` (2,), scaled in ``apply``
by √Q and the pixel noise's standard deviation (what the class env draws from its motion and sensor
generators).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import spaces

from cagefree.functional._base import FunctionalEnv, FunctionalParams, box
from cagefree.models import motion_communication as mc


@struct.dataclass
class MotionCommunicationState:
    time: jax.Array        # controlled steps taken
    s: jax.Array           # (9,) float32 true (ω, t, x): receiver attitude, position, sender position
    k: jax.Array           # int32 the sender's waypoint index
    true_class: jax.Array  # int32
    window: jax.Array      # (n, 3) float32 the last n measurements (u, v, visible), oldest first


class MotionCommunication(FunctionalEnv):
    pomdp_id = "cagefree/MotionCommunication-v0"
    params_class = mc.MotionCommunicationParams

    def model(self, params: FunctionalParams) -> mc.MotionCommunicationModel:
        return mc.MotionCommunicationModel(params.scenario)

    def initial(self, key, params):
        p = params.scenario
        n, f32 = p.waypoints_per_lap, jnp.float32
        k_class, k_pose, k_motion, k_pixel = jax.random.split(key, 4)
        m = jax.random.randint(k_class, (), 0, p.num_classes)
        units = jax.random.uniform(k_pose, (2,), f32, -1.0, 1.0)
        receiver = mc.pose_from_unit_draws(units[0], units[1], p).astype(f32)
        senders = (jnp.asarray(mc.codebook_waypoints(p), f32)[m]
                   + jnp.sqrt(jnp.asarray(p.true_process_noise_diag[6:], f32)) * jax.random.normal(k_motion, (n, 3), f32))
        pixel_noise = self._pixel_std(p) * jax.random.normal(k_pixel, (n, 2), f32)

        def row(sender, noise):  # the first lap, receiver stationary
            pixel, visible = mc.measure(jnp.concatenate([receiver, sender]), p)
            return mc.measurement_row(pixel + noise, visible, p)

        window = jax.vmap(row)(senders, pixel_noise)
        state = MotionCommunicationState(time=jnp.asarray(0, jnp.int32), s=jnp.concatenate([receiver, senders[-1]]),
                                         k=jnp.asarray(n - 1, jnp.int32), true_class=m.astype(jnp.int32),
                                         window=window)
        return self._obs(state), state

    def costly_reset(self, params) -> bool:
        """The first lap (n noisy projections) costs about 4 steps."""
        return True

    def sample_noise(self, key, state, params):
        k_motion, k_pixel = jax.random.split(key)
        return {"process": jax.random.normal(k_motion, (mc.STATE_DIM,), jnp.float32),
                "pixel": jax.random.normal(k_pixel, (2,), jnp.float32)}

    def apply(self, state, action, noise, params):
        p = params.scenario
        out = mc.true_step(p, state.s, action, state.k, state.true_class,
                           jnp.sqrt(jnp.asarray(p.true_process_noise_diag, jnp.float32)) * noise["process"],
                           self._pixel_std(p) * noise["pixel"])
        row = mc.measurement_row(out[9:11], out[11] > 0.5, p)
        nxt = MotionCommunicationState(time=state.time + 1, s=out[:9], k=(state.k + 1) % p.waypoints_per_lap,
                                       true_class=state.true_class,
                                       window=jnp.concatenate([state.window[1:], row[None]]))
        info = {"state": nxt.s, "true_class": nxt.true_class, "cost": jnp.zeros((), jnp.float32)}
        return self._obs(nxt), nxt, jnp.zeros((), jnp.float32), jnp.asarray(False), info

    @staticmethod
    def _pixel_std(p: mc.MotionCommunicationParams) -> jax.Array:
        return jnp.sqrt(jnp.asarray(p.measurement_noise_var, jnp.float32))

    @staticmethod
    def _obs(state: MotionCommunicationState) -> jax.Array:
        return jnp.append(state.window.ravel(), state.time).astype(jnp.float32)

    def action_space(self, params):
        return spaces.Discrete(params.scenario.num_actions)

    def observation_space(self, params):
        p = params.scenario
        high = np.append(np.tile([p.image_width, p.image_height, 1.0], p.waypoints_per_lap), p.max_steps)
        return box(np.zeros_like(high), high)
