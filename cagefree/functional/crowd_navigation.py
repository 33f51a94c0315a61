"""Functional ``cagefree/CrowdNavigation-v0`` and ``cagefree/CrowdIntersection-v0``: the same MDPs as
``cagefree.envs.crowd_navigation`` (see its docstring for the observation, action, reward and ``info``), built
from ``cagefree.models.crowd_navigation`` (robot, reference, cost) and ``cagefree.models.crowd_synthetic``.

Pedestrians are positions on the 0.4-s measurement grid, (HISTORY + steps, P, 2) with NaN where absent:

- replayed scenes (``eth``, ``hotel``, ``univ``): the window loaded once (``cn.load_replay``) into
  ``params.crowds`` (1, rows, P, 2); a reset draws only the goal shift, as the class env does;
- ``synthetic``: by default a bank of ``bank_size`` crowds simulated once by ``synthetic_crowd_jax`` (seeded
  by ``bank_seed``, ``synthetic_crowd_bank``) in ``params.crowds``, one drawn uniformly per reset; ``bank_size=None`` simulates a new
  crowd in every reset (as the class env does, about 100× more work per step under gymnax's auto-reset,
  which evaluates a reset every step);
- ``intersection``: the crossing pedestrian as a Markov process: the state holds the path's last H rows (the
  reset's: NaN, then ``crossing_start``); each new measurement row comes from ``cn.crossing_step`` of the
  previous one and 2 standard normals (the same iid draws per measurement as ``cn.crossing_path``).

A reset draws the goal with one random call (and, with a bank of several crowds or unbanked, the crowd with a
second). ``sample_noise`` returns an empty tuple, except in the intersection: 2 standard normals every step, used
on the steps where a measurement row begins (random bits bound these envs' speed: one call per step, no path
drawn in the reset that gymnax's auto-reset evaluates every step). ``apply`` takes the raw action
and projects it onto the disc (``cn.project_control``) as the class env does. ``info["pedestrians"]`` is a
padded ``cn.Measurements`` (all P columns; ``num_measured`` 0 for a pedestrian absent from the last measurement, whose
history is 0).
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cagefree.config import merge_config
from cagefree.functional._base import FunctionalEnv, FunctionalParams, box
from cagefree.models import crowd_navigation as cn
from cagefree.models.crowd_synthetic import SyntheticCrowdParams, synthetic_crowd_bank, synthetic_crowd_jax

H = cn.HISTORY


@struct.dataclass
class CrowdParams(FunctionalParams):
    """gymnax params plus the pedestrian data: ``crowds`` (B, rows, P, 2) positions (m, NaN absent; None for
    the intersection and an unbanked synthetic scene) and ``ids`` (P,)."""

    crowds: Any = None
    ids: Any = None


@struct.dataclass
class CrowdState:
    time: jax.Array              # steps taken
    x: jax.Array                 # (4,) robot (px, py, vx, vy)
    goal: jax.Array              # (2,) m
    reference: jax.Array         # (3,) reference start (2) and start time (s)
    crowd: jax.Array             # int32 index into params.crowds, or (rows, P, 2) this episode's positions
                                 # (intersection: (H, 1, 2) the last H rows of the path)
    min_distance: jax.Array      # m, so far
    path_length: jax.Array       # m, so far
    initial_goal_distance: jax.Array  # m
    crossed: jax.Array           # (2,) s, when the robot crossed x = 0 and the pedestrian y = 0 (inf: not yet)
    goal_time: jax.Array         # s, when the robot first reached the goal (within goal_radius; inf: not yet)


class CrowdNavigation(FunctionalEnv):
    pomdp_id = "cagefree/CrowdNavigation-v0"
    params_class = cn.CrowdNavigationParams
    scenes = ("synthetic", "eth", "hotel", "univ")

    def __init__(self, bank_size: int | None = 256, bank_seed: int = 0):
        super().__init__()
        self.bank_size, self.bank_seed = bank_size, bank_seed

    def make_params(self, config: Mapping[str, Any] | None = None) -> CrowdParams:
        p = merge_config(cn.CrowdNavigationParams(scene=self.scenes[0]), config)
        if p.scene not in self.scenes:
            raise ValueError(f"scene={p.scene!r} is invalid for {self.pomdp_id}: expected one of {list(self.scenes)}")
        if p.pedestrian_truth != "independent":
            raise ValueError(f"pedestrian_truth={p.pedestrian_truth!r} needs a planner in the loop: only the Gymnasium "
                             f"env (cagefree.evaluation) supports it; the functional env draws independently")
        p = cn.resolve_data_dir(p)
        crowds, ids = self._crowds(p)
        return CrowdParams(max_steps_in_episode=p.episode_steps, scenario=p, crowds=crowds, ids=ids)

    def model(self, params: FunctionalParams) -> cn.CrowdNavigationModel:
        return cn.CrowdNavigationModel(params.scenario)

    # -- pedestrians ------------------------------------------------------------------------------
    def _crowds(self, p: cn.CrowdNavigationParams) -> tuple[jax.Array | None, jax.Array]:
        if p.scene in cn.DATA_SCENES:
            positions, ids = cn.load_replay(p.data_dir, p.scene)
            return jnp.asarray(positions[None], float), jnp.asarray(ids, float)
        ids = jnp.arange(p.synthetic_pedestrians, dtype=float)
        if self.bank_size is None:
            return None, ids
        return synthetic_crowd_bank(jax.random.PRNGKey(self.bank_seed), self.bank_size, self._crowd_params(p),
                                    p.spec.steps, p.dto, H - 1), ids

    @staticmethod
    def _crowd_params(p: cn.CrowdNavigationParams) -> SyntheticCrowdParams:
        return SyntheticCrowdParams(num_pedestrians=p.synthetic_pedestrians)

    def costly_reset(self, params: CrowdParams) -> bool:
        """Unbanked (``bank_size=None``): every reset simulates a social-force crowd."""
        return params.crowds is None and params.scenario.scene == "synthetic"

    def _random_crowd(self, params: CrowdParams) -> bool:
        """Whether a reset draws the crowd (static)."""
        return params.crowds is None or params.crowds.shape[0] > 1

    def _new_crowd(self, key: jax.Array | None, params: CrowdParams) -> jax.Array:
        """This episode's crowd (``key`` None where ``_random_crowd`` is false)."""
        p = params.scenario
        if params.crowds is None:
            return synthetic_crowd_jax(key, self._crowd_params(p), p.spec.steps, p.dto, H - 1)
        if key is None:
            return jnp.asarray(0, jnp.int32)
        return jax.random.randint(key, (), 0, params.crowds.shape[0], jnp.int32)

    def _advance_crowd(self, crowd: jax.Array, time: jax.Array, noise: Any, params: CrowdParams) -> jax.Array:
        """The crowd after the step to ``time`` (replayed and banked crowds are fixed)."""
        return crowd

    def _rows(self, crowd, time, params: CrowdParams, n: int = H) -> jax.Array:
        """(n, P, 2) the last n measurement rows held at step ``time`` (NaN absent), oldest first."""
        p = params.scenario
        start = H - n + time // int(round(p.dto / p.dt))
        if params.crowds is None:
            return jax.lax.dynamic_slice_in_dim(crowd, start, n)
        zero = jnp.zeros((), jnp.int32)
        return jax.lax.dynamic_slice(params.crowds, (crowd, start, zero, zero), (1, n) + params.crowds.shape[2:])[0]

    @staticmethod
    def _measurement(rows: jax.Array):
        """The measurement of the last rows (n, P, 2): positions (P, 2) and previous positions (P, 2) (0 where
        absent; the previous is the current one for a pedestrian seen once or n = 1) and presence (P,)."""
        current = rows[-1]
        prev = rows[-2] if rows.shape[0] > 1 else current
        present = jnp.isfinite(current[:, 0])
        previous = jnp.where(jnp.isfinite(prev[:, :1]), prev, current)
        return jnp.where(present[:, None], current, 0.0), jnp.where(present[:, None], previous, 0.0), present

    def _measurements(self, rows, time, params: CrowdParams) -> cn.Measurements:
        """``info["pedestrians"]`` over all P columns (see the module docstring) from the last H rows."""
        p = params.scenario
        k = time // int(round(p.dto / p.dt))
        history = jnp.swapaxes(rows, 0, 1)
        finite = jnp.isfinite(history[..., 0])
        first = jnp.argmax(finite, axis=1)
        idx = jnp.maximum(jnp.arange(H)[None, :], first[:, None])
        filled = jnp.take_along_axis(history, idx[..., None], axis=1)
        present = finite[:, -1]
        count = jnp.where(present, finite.sum(axis=1), 0)
        filled = jnp.where(present[:, None, None], filled, 0.0)
        return cn.Measurements(params.ids, filled, count.astype(jnp.int32), k * p.dto)

    @staticmethod
    def _distance(points, others, present) -> jax.Array:
        """Min centre distance from points (n, 2) to the present pedestrians (inf: none), m."""
        diff = points[:, None, :] - others[None]
        d2 = jnp.where(present, (diff * diff).sum(axis=-1), jnp.inf)
        return jnp.sqrt(d2.min())

    def _pedestrian_crossed(self, crossed, rows, time, params):
        return crossed

    # -- gymnax ------------------------------------------------------------------------------------
    def initial(self, key, params):
        p = params.scenario
        kg, kc = jax.random.split(key) if self._random_crowd(params) else (key, None)
        start = jnp.asarray(p.spec.start, float)
        goal = jnp.asarray(p.spec.goal, float) + p.goal_std * jax.random.normal(kg, (2,))
        d = goal - start
        distance = jnp.sqrt(d @ d)
        x = jnp.concatenate([start, p.spec.speed * d / jnp.maximum(distance, 1e-9)])
        crowd = self._new_crowd(kc, params)
        time = jnp.asarray(0, jnp.int32)
        rows = self._rows(crowd, time, params, 2)
        others, previous, present = self._measurement(rows)
        crossed = self._pedestrian_crossed(jnp.full(2, jnp.inf), rows, time, params)
        state = CrowdState(time=time, x=x, goal=goal, reference=jnp.append(start, 0.0), crowd=crowd,
                           min_distance=self._distance(x[None, :2], others, present),
                           path_length=jnp.zeros(()), initial_goal_distance=distance, crossed=crossed,
                           goal_time=jnp.full((), jnp.inf, x.dtype))
        return self._obs(state, others, previous, present, p), state

    def sample_noise(self, key, state, params):
        return ()

    def step_env(self, key, state, action, params):
        """As the class env: the action is projected onto the disc ``‖u‖ ≤ control_limit`` in ``apply``, not
        clipped into the box first (clipping would turn its direction)."""
        return self.apply(state, jnp.asarray(action, float).reshape(2), self.sample_noise(key, state, params),
                          params)

    def apply(self, state, action, noise, params):
        p = params.scenario
        n = int(round(p.dt / p.dtc))
        u = cn.project_control(action, p.control_limit)
        xs = cn.rollout(state.x, u, n, p.dtc, jnp)                                      # (n + 1, 4)
        start, start_time = state.reference[:2], state.reference[2]
        refs = cn.reference(state.time * p.dt + p.dtc * jnp.arange(n), start, start_time, state.goal,
                            p.spec.speed, jnp)
        others, _, present = self._measurement(self._rows(state.crowd, state.time, params, 1))
        mask = present.astype(xs.dtype)
        cost = p.dtc * (cn.tracking_cost(xs[:-1, :2], refs, p).sum() + n * cn.control_cost(u, p)
                        + cn.proximity_cost(xs[:-1, :2], others, mask, p).sum())
        steps = xs[1:, :2] - xs[:-1, :2]
        path_length = state.path_length + jnp.sqrt((steps * steps).sum(axis=1)).sum()
        crossing = (xs[0, 0] < 0.0) & (xs[-1, 0] >= 0.0) & jnp.isinf(state.crossed[0])
        robot_crossed = (state.time * n + jnp.argmax(xs[1:, 0] >= 0.0) + 1) * p.dtc
        crossed = state.crossed.at[0].set(jnp.where(crossing, robot_crossed, state.crossed[0]))
        distance = self._distance(xs[1:, :2], others, present)
        x, time = xs[-1], state.time + 1
        t = time * p.dt
        crowd = self._advance_crowd(state.crowd, time, noise, params)
        rows = self._rows(crowd, time, params)
        others, previous, present = self._measurement(rows)  # the held one if not new
        measured = time % int(round(p.dto / p.dt)) == 0
        distance = jnp.where(measured, jnp.minimum(distance, self._distance(x[None, :2], others, present)),
                             distance)
        crossed = self._pedestrian_crossed(crossed, rows, time, params)
        min_distance = jnp.minimum(state.min_distance, distance)
        truncated = time >= p.episode_steps
        r = cn.reference(t, start, start_time, state.goal, p.spec.speed, jnp)
        terminal = p.terminal_weight * (cn.tracking_cost(x[:2], r, p)
                                        + cn.proximity_cost(x[:2], others, present.astype(x.dtype), p))
        cost = cost + jnp.where(truncated, terminal, 0.0)
        g = x[:2] - state.goal
        goal_distance = jnp.sqrt(g @ g)
        goal_time = jnp.where(jnp.isinf(state.goal_time) & (goal_distance < p.goal_radius), t, state.goal_time)
        reward = -cost if p.reward == "thesis" else cn.crowdnav_reward(distance, goal_distance, p)
        terminated = cn.crowdnav_terminated(distance, goal_distance, p)
        e = x[:2] - r
        replan = jnp.sqrt(e @ e) > p.reference_replan_error
        reference = jnp.where(replan, jnp.append(x[:2], t), state.reference)
        nxt = CrowdState(time=time, x=x, goal=state.goal, reference=reference, crowd=crowd,
                         min_distance=min_distance, path_length=path_length,
                         initial_goal_distance=state.initial_goal_distance, crossed=crossed, goal_time=goal_time)
        collision = (distance < p.collision_distance).astype(jnp.float32)
        info = {"pedestrians": self._measurements(rows, time, params),
                "reference": {"start": reference[:2], "start_time": reference[2], "goal": state.goal,
                              "speed": jnp.asarray(p.spec.speed, x.dtype)},
                "distance": distance, "min_distance": min_distance, "collision": collision, "cost": collision,
                "intrusion": (distance < p.intrusion_distance).astype(jnp.float32), "goal_distance": goal_distance,
                "normalized_goal_distance": goal_distance / jnp.maximum(state.initial_goal_distance, 1e-9),
                "path_length": path_length, "state": x,
                "success": jnp.isfinite(goal_time).astype(jnp.float32), "time_to_goal": goal_time,
                "discomfort": (distance < p.collision_distance + p.discomfort_distance).astype(jnp.float32),
                "is_success": (goal_distance <= p.success_radius) & (min_distance >= p.collision_distance)}
        info.update(self._extra_info(nxt))
        return self._obs(nxt, others, previous, present, p), nxt, reward, jnp.asarray(terminated), info

    def _extra_info(self, state: CrowdState) -> dict[str, jax.Array]:
        return {}

    @staticmethod
    def _obs(state: CrowdState, others, previous, present, p) -> jax.Array:
        k = p.num_observed
        last = others - state.x[:2]
        d2 = jnp.where(present, (last * last).sum(axis=1), jnp.inf)
        _, order = jax.lax.top_k(-d2, min(k, d2.shape[0]))   # nearest first, ties by column (as a stable sort)
        near = jnp.concatenate([last[order], previous[order] - state.x[:2]], axis=1)
        seen = present[order]
        near = jnp.where(seen[:, None], near, 0.0).reshape(-1)
        pad = k - order.shape[0]
        return jnp.concatenate([state.x, state.goal, jnp.reshape(state.time * p.dt, (1,)).astype(state.x.dtype),
                                jnp.pad(near, (0, 4 * pad)), jnp.pad(seen.astype(state.x.dtype), (0, pad))]
                               ).astype(jnp.float32)

    def action_space(self, params):
        limit = params.scenario.control_limit
        return box(jnp.full(2, -limit), jnp.full(2, limit))

    def observation_space(self, params):
        p = params.scenario
        k = p.num_observed
        low = np.full(7 + 5 * k, -np.inf, np.float32)
        high = np.full(7 + 5 * k, np.inf, np.float32)
        low[6], high[6] = 0.0, p.episode_steps * p.dt
        low[7 + 4 * k:], high[7 + 4 * k:] = 0.0, 1.0
        return box(low, high)


class CrowdIntersection(CrowdNavigation):
    """One pedestrian crossing the robot's path, a new position drawn at each measurement (noise: 2 standard
    normals per step); ``info["yielded"]``."""

    pomdp_id = "cagefree/CrowdIntersection-v0"
    scenes = ("intersection",)

    def _crowds(self, p):
        return None, jnp.zeros(1)

    def _random_crowd(self, params):
        return False

    def _new_crowd(self, key, params):
        """(H, 1, 2), the last H rows of the path: NaN but the last, ``crossing_start`` (measured at t = 0)."""
        path = jnp.full((H, 1, 2), jnp.nan, jnp.result_type(float))  # not weak-typed: as apply returns it
        return path.at[-1, 0].set(jnp.asarray(params.scenario.crossing_start, path.dtype))

    def _rows(self, crowd, time, params, n=H):
        return crowd[H - n:]

    def sample_noise(self, key, state, params):
        return jax.random.normal(key, (2,))

    def _advance_crowd(self, crowd, time, noise, params):
        """The window shifted by a row from ``cn.crossing_step`` when a measurement begins at ``time``."""
        p = params.scenario
        new = cn.crossing_step(crowd[-1], noise, p)                                      # (1, 2)
        measured = time % int(round(p.dto / p.dt)) == 0
        return jnp.where(measured, jnp.concatenate([crowd[1:], new[None]]), crowd)

    def _pedestrian_crossed(self, crossed, rows, time, params):
        """The measurement time when the pedestrian was first measured at y >= 0."""
        p = params.scenario
        k = time // int(round(p.dto / p.dt))
        now = rows[-1, 0]
        first = jnp.isfinite(now[0]) & (now[1] >= 0.0) & jnp.isinf(crossed[1])
        return crossed.at[1].set(jnp.where(first, k * p.dto, crossed[1]))

    def _extra_info(self, state):
        return {"yielded": (state.crossed[1] < state.crossed[0]).astype(jnp.float32)}
