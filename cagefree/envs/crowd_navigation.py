"""``cagefree/CrowdNavigation-v0`` and ``cagefree/CrowdIntersection-v0``: a double-integrator robot among
pedestrians who do not react to it (thesis chapter 4; model in ``cagefree.models.crowd_navigation``).

``config["scene"]``: ``"synthetic"`` (default: a built-in social-force crowd, new each episode),
``"eth"``, ``"hotel"`` or ``"univ"`` (the thesis' windows of the ETH/UCY test files, replayed; needs
``config["data_dir"]`` (a str or os.PathLike; None: the environment variable ``CAGEFREE_DATA``), a folder with
the Trajectron++ ``raw/<scene>/test/*.txt`` layout). The intersection
id has one pedestrian crossing at y = 0 with Gaussian per-step velocities.

Observation (7 + 5K,) float32, K = ``num_observed`` (16): robot ``(px, py, vx, vy)`` (m, m/s), goal ``(gx, gy)``,
time (s); then for the K nearest pedestrians (by the last measurement) their last and previous measured
positions relative to the robot, ``(dx, dy, dx_prev, dy_prev)`` each (K·4, m, zeros where absent), and a
presence mask (K,). Pedestrians are measured every 0.4 s and held in between.
Action (2,) float32: acceleration (m/s²); outside ``‖u‖ ≤ 5`` it is scaled onto the disc.
Reward (``config["reward"]``): ``"thesis"`` (default) minus the cost of ``cagefree.models.crowd_navigation`` over
the step (plus the terminal cost at the end); episodes are truncated at the scene's horizon (10 s; UNIV 20 s) and
nothing terminates them. ``"crowdnav"``: CrowdNav's reward (``cn.crowdnav_reward``: +1 on reaching the goal,
−0.25 on a collision, a discomfort penalty within 0.2 m of a pedestrian's body); a collision or reaching the
goal (within ``goal_radius`` = 0.2 m) then terminates the episode, truncated at the horizon as before.

``info``: ``pedestrians``, a ``Measurements`` named tuple: ``.ids`` (P,), ``.history`` (P, 8, 2) the last 8
measurements, oldest first (the first one repeated before a pedestrian was seen), ``.num_measured`` (P,) how
many are real (1-8), ``.time`` of the last measurement (s); ``reference`` = {``start``,
``start_time``, ``goal``, ``speed``} (the line the cost tracks, re-planned from the robot when it is more
than 2 m off); ``distance`` (min centre distance over this step's 0.02-s sub-steps), ``min_distance`` (so
far), ``collision`` (distance < 0.4 m), ``cost`` (the constraint cost as in Safety-Gymnasium: ``collision``,
1.0 or 0.0), ``intrusion`` (distance < 0.8 m), ``goal_distance``,
``normalized_goal_distance``, ``path_length``, ``state`` (the robot); ``is_success`` at the end (within
0.5 m of the goal, no collision); CrowdNav's metrics in every reward mode: ``success`` (1.0 once the goal was
reached, within ``goal_radius``), ``time_to_goal`` (s when first reached, inf before: NaN-free, so that equal
steps give equal info; the episode metric is NaN when never reached), ``discomfort`` (1.0 when
this step's distance is below ``collision_distance + discomfort_distance`` = 0.6 m; its episode mean is
CrowdNav's discomfort frequency); intersection: ``yielded`` (the pedestrian crossed y = 0 before the robot
crossed x = 0).
"""
from __future__ import annotations

import math
from functools import cached_property
from typing import Any

import numpy as np
from gymnasium import spaces

from cagefree.actions import box_action
from cagefree.envs._base import CagefreeEnv
from cagefree.envs.rendering import OTHER_COLOUR, ROBOT_COLOUR, trail
from cagefree.models import crowd_navigation as cn
from cagefree.models.crowd_synthetic import SyntheticCrowdParams, synthetic_crowd


class CrowdNavigationEnv(CagefreeEnv):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    config_name = "crowd_navigation"
    episode_metrics = {"min_distance": ("min_distance", "min"),
                       "normalized_goal_distance": ("normalized_goal_distance", "final"),
                       "collision": ("collision", "any"), "intrusion": ("intrusion", "mean"),
                       "path_length": ("path_length", "final"), "success": ("success", "final"),
                       "time_to_goal": ("time_to_goal", "final_finite"), "discomfort": ("discomfort", "mean")}
    scenes = ("synthetic", "eth", "hotel", "univ")

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        p = self._setup(cn.CrowdNavigationParams(scene=self.scenes[0]), config, render_mode)
        if p.scene not in self.scenes:
            raise ValueError(f"scene={p.scene!r} is invalid for {type(self).__name__}: expected one of "
                             f"{list(self.scenes)}")
        self._replay = None
        if p.scene in cn.DATA_SCENES:
            self.params = p = cn.resolve_data_dir(p)
            self._replay = cn.load_replay(p.data_dir, p.scene)
        self.model = cn.CrowdNavigationModel(p)
        self._crowd = SyntheticCrowdParams(num_pedestrians=p.synthetic_pedestrians)
        k = p.num_observed
        self.action_space = spaces.Box(-p.control_limit, p.control_limit, (2,), np.float32)
        low = np.full(7 + 5 * k, -np.inf, np.float32)
        high = np.full(7 + 5 * k, np.inf, np.float32)
        low[6], high[6] = 0.0, p.episode_steps * p.dt
        low[7 + 4 * k:], high[7 + 4 * k:] = 0.0, 1.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._substeps = int(round(p.dt / p.dtc))
        self._substep_times = p.dtc * np.arange(self._substeps)
        self._per_measurement = int(round(p.dto / p.dt))
        start, goal = np.asarray(p.spec.start), np.asarray(p.spec.goal)
        span = np.abs(goal - start).max() / 2 + 4.0
        mid = (start + goal) / 2
        self.world = (mid[0] - span, mid[0] + span, mid[1] - span, mid[1] + span)
        self._predictions = None

    @property
    def dt(self) -> float:
        return self.params.dt

    @cached_property
    def data_fingerprint(self) -> str | None:
        """sha256 of the replayed file (None for generated scenes); the benchmark puts it in its cache key."""
        p = self.params
        return cn.replay_fingerprint(p.data_dir, p.scene) if p.scene in cn.DATA_SCENES else None

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        p = self.params
        goal_rng, crowd_rng = self._streams(2)
        if self._replay is not None:
            self._positions, self._ids = self._replay
        elif p.scene == "intersection":
            self._positions, self._ids = cn.crossing_pedestrian(crowd_rng, p), np.zeros(1)
        else:
            self._positions = synthetic_crowd(crowd_rng, self._crowd, p.spec.steps, p.dto, cn.HISTORY - 1)
            self._ids = np.arange(self._positions.shape[1], dtype=np.float64)
        start = np.asarray(p.spec.start, np.float64)
        self._goal = np.asarray(p.spec.goal, np.float64) + p.goal_std * goal_rng.standard_normal(2)
        heading = (self._goal - start) / max(np.linalg.norm(self._goal - start), 1e-9)
        self._x = np.concatenate([start, p.spec.speed * heading])
        self._ref = {"start": start.copy(), "start_time": 0.0, "goal": self._goal.copy(), "speed": p.spec.speed}
        self._step = 0
        self._initial_goal_distance = float(np.linalg.norm(start - self._goal))
        self._path_length = 0.0
        self._goal_time = math.inf  # s when the goal was first reached (inf: not yet)
        self._crossed = {"robot": np.inf, "pedestrian": np.inf}
        self._trajectory = trail(self.render_mode)  # robot states, for rendering only
        self._trajectory.append(self._x.copy())
        self._truth_rng, self._planner_next = crowd_rng, None
        self._from_planner = 0.0
        self._measure()
        self._min_distance = self._distance(self._x[:2])
        self._predictions = None
        self._begin_episode()
        return self._obs(), self._info(self._min_distance)

    def step(self, action):
        self._check_step()
        u = cn.project_control(box_action(action, self.action_space), self.params.control_limit, np)
        p = self.params
        n, ref = self._substeps, self._ref
        xs = cn.rollout(self._x, u, n, p.dtc, np)                                   # (n + 1, 4)
        ts = self._step * p.dt + self._substep_times
        refs = cn.reference(ts, ref["start"], ref["start_time"], self._goal, p.spec.speed, np)
        d2 = self._squared_distances(xs[:, :2])                                     # (n + 1, P present)
        cost = p.dtc * float(cn.tracking_cost(xs[:-1, :2], refs, p, np).sum() + n * cn.control_cost(u, p, np)
                             + cn.proximity_cost(xs[:-1, :2], self._others, 1.0, p, np).sum())
        steps = xs[1:, :2] - xs[:-1, :2]
        self._path_length += float(np.sqrt((steps * steps).sum(axis=1)).sum())
        if self._crossed["robot"] == np.inf and xs[0, 0] < 0.0 <= xs[-1, 0]:
            self._crossed["robot"] = (self._step * n + int(np.argmax(xs[1:, 0] >= 0.0)) + 1) * p.dtc
        distance = math.sqrt(d2[1:].min()) if d2.size else math.inf
        self._x = x = xs[-1]
        self._step += 1
        self._trajectory.append(x)
        t = self._step * p.dt
        if self._step % self._per_measurement == 0:
            self._measure()
            distance = min(distance, self._distance(x[:2]))
        self._min_distance = min(self._min_distance, distance)
        truncated = self._step >= p.episode_steps
        goal_distance = math.dist(x[:2], self._goal)
        if goal_distance < p.goal_radius and math.isinf(self._goal_time):
            self._goal_time = t
        terminated = bool(cn.crowdnav_terminated(distance, goal_distance, p, np))
        r = cn.reference(t, ref["start"], ref["start_time"], self._goal, p.spec.speed, np)
        if truncated:
            cost += p.terminal_weight * float(cn.tracking_cost(x[:2], r, p, np)
                                              + cn.proximity_cost(x[:2], self._others, 1.0, p, np))
        reward = -float(cost) if p.reward == "thesis" else float(cn.crowdnav_reward(distance, goal_distance, p, np))
        if terminated or truncated:
            self._end_episode()
        if math.dist(x[:2], r) > p.reference_replan_error:  # re-plan the reference from the robot
            self._ref = {**ref, "start": x[:2].copy(), "start_time": t}
        info = self._info(distance)
        if terminated or truncated:
            info["is_success"] = bool(info["goal_distance"] <= p.success_radius and self._min_distance >= p.collision_distance)
        if self.render_mode == "human":
            self.render()
        return self._obs(), reward, terminated, truncated, info

    # -- pedestrians ----------------------------------------------------------------------------
    @property
    def wants_planner_samples(self) -> bool:
        """``protocols.PlannerSampleSink``: true with ``pedestrian_truth="planner_samples"``."""
        return self.params.pedestrian_truth == "planner_samples"

    def take_planner_samples(self, samples) -> None:
        """The planner's world samples (M, HORIZON + 1, 2, P) (``model.sample_world``; None: none drawn): the
        pedestrian's next measured position is drawn uniformly from their step-1 positions (the authors'
        coupling, ``reference_code_facts`` §4.7); without finite samples it is drawn independently."""
        self._planner_next = None
        if samples is not None:
            samples = np.asarray(samples, np.float64)
            if samples.ndim != 4 or samples.shape[1] < 2 or samples.shape[2] != 2:
                raise ValueError(f"planner samples must have shape (M, HORIZON + 1, 2, P), got {samples.shape}")
            step1 = samples[:, 1, :, 0]                                                  # (M, 2), pedestrian 0
            if np.all(np.isfinite(step1)):
                self._planner_next = step1

    def _measure(self) -> None:
        """Take the measurement of the current 0.4-s step: the present pedestrians' held positions
        (``_others``), their previous ones and histories."""
        row = cn.HISTORY - 1 + self._step // self._per_measurement
        if self._planner_next is not None and self._step > 0:  # the coupled truth: shift the rest of the path
            drawn = self._planner_next[self._truth_rng.integers(len(self._planner_next))]
            self._positions = self._positions.copy()
            self._positions[row:, 0] += drawn - self._positions[row, 0]
            self._from_planner += 1.0
            self._planner_next = None
        current = self._positions[row]
        present = np.isfinite(current[:, 0])
        self._others = current[present]
        history = self._positions[row - cn.HISTORY + 1:row + 1, present].transpose(1, 0, 2)
        self._pedestrians = cn.Measurements(self._ids[present], cn.fill_histories(history),
                                            cn.measurement_counts(history),
                                            self._step // self._per_measurement * self.params.dto)
        self._previous = self._pedestrians.history[:, -2]
        if self.params.scene == "intersection" and present.any() and current[0, 1] >= 0.0 \
                and self._crossed["pedestrian"] == np.inf:
            self._crossed["pedestrian"] = self._pedestrians.time

    def _squared_distances(self, points) -> np.ndarray:
        """(n, P) squared distances from points (n, 2) to the present pedestrians, m²."""
        diff = points[:, None, :] - self._others[None]
        return (diff * diff).sum(axis=-1)

    def _distance(self, point) -> float:
        """Min centre distance from a point (2,) to the present pedestrians' measured positions, m."""
        d2 = self._squared_distances(point[None])
        return math.sqrt(d2.min()) if d2.size else math.inf

    # -- observation and info ---------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        k = self.params.num_observed
        obs = np.zeros(7 + 5 * k, np.float32)
        obs[:4], obs[4:6], obs[6] = self._x, self._goal, self._step * self.params.dt
        last = self._others - self._x[:2]
        if len(last):
            order = np.argsort((last * last).sum(axis=1), kind="stable")[:k]
            near = np.concatenate([last[order], self._previous[order] - self._x[:2]], axis=1)
            obs[7:7 + 4 * len(order)] = near.reshape(-1)
            obs[7 + 4 * k:7 + 4 * k + len(order)] = 1.0
        return obs

    def _info(self, distance: float) -> dict[str, Any]:
        p = self.params
        goal_distance = math.dist(self._x[:2], self._goal)
        peds = cn.Measurements(*(v.copy() if isinstance(v, np.ndarray) else v for v in self._pedestrians))
        ref = {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in self._ref.items()}
        collision = float(distance < p.collision_distance)
        info = {"pedestrians": peds, "reference": ref, "distance": distance,
                "min_distance": self._min_distance, "collision": collision, "cost": collision,
                "intrusion": float(distance < p.intrusion_distance), "goal_distance": goal_distance,
                "normalized_goal_distance": goal_distance / max(self._initial_goal_distance, 1e-9),
                "path_length": self._path_length, "state": self._x.copy(),
                "success": float(math.isfinite(self._goal_time)), "time_to_goal": self._goal_time,
                "discomfort": float(distance < p.collision_distance + p.discomfort_distance)}
        if p.scene == "intersection":
            info["yielded"] = float(self._crossed["pedestrian"] < self._crossed["robot"])
            info["truth_from_planner"] = self._from_planner  # measurements drawn from the planner's samples
        return info

    # -- rendering -------------------------------------------------------------------------------
    def show_predictions(self, samples) -> None:
        """Draw sampled futures on the next frames: (M, K, 2, P) positions (x row, y row) as
        ``model.sample_world`` makes them and RSSAC's ``last_info["predictions"]`` holds, or None to stop."""
        if samples is not None:
            samples = np.asarray(samples, np.float64)
            if samples.ndim != 4 or samples.shape[2] != 2:
                raise ValueError(f"predictions must have shape (M, K, 2, P), got {samples.shape}")
        self._predictions = samples

    def _draw(self, r, belief) -> None:
        r.line(self._ref["start"], self._goal, (170, 170, 170), 1)
        r.disc(self._goal, 0.15, (40, 160, 60))
        if self._predictions is not None:
            for sample in self._predictions:
                for j in range(sample.shape[2]):
                    path = sample[:, :, j]
                    if np.all(np.abs(path) < cn.PADDING / 10):  # padding slots sit far away
                        r.polyline(path, (250, 190, 150), 1)
        for track in self._pedestrians.history:
            r.polyline(track[np.isfinite(track[:, 0])], OTHER_COLOUR, 1)
        for q in self._others:
            r.disc(q, 0.2, OTHER_COLOUR)
        r.polyline(np.asarray(self._trajectory)[:, :2], ROBOT_COLOUR, 2)
        r.disc(self._x[:2], 0.2, ROBOT_COLOUR)


class CrowdIntersectionEnv(CrowdNavigationEnv):
    """One pedestrian crossing the robot's path (thesis Fig 4.5); ``yielded`` is an episode metric."""

    episode_metrics = {**CrowdNavigationEnv.episode_metrics, "yielded": ("yielded", "final"),
                       "truth_from_planner": ("truth_from_planner", "final")}
    scenes = ("intersection",)
