"""``cagefree/PedestrianCrossing-v0``: a unicycle robot tracks a straight line while a pedestrian crosses.

Observation (7,) float32: ``(rx, ry, v, heading, px, py, t)`` in m, m, m/s, rad, m, m, s (fully observed).
Action (2,) float32: ``(a, b)``, acceleration in [−3, 3] m/s² and turn rate in [−2, 2] rad/s; actions outside
the box are clipped to it, non-finite or wrongly shaped actions raise ``ValueError``.
Reward: minus the stage cost of ``cagefree.models.pedestrian_crossing`` (the planners' objective), plus
minus the terminal cost on the last step. Episodes are truncated after ``max_steps`` (80 = 8 s); collisions
do not end them unless ``terminate_on_collision``. Stepping after the end raises until ``reset``.

The true pedestrian noise is the Gaussian mixture of ``config["kl"]`` (presets 0, 1.34, 7.78, 32.02);
planners see the Gaussian model via ``env.unwrapped.model``.

``info`` per step: ``cost`` (the constraint cost as in Safety-Gymnasium: 1.0 when the robot and the
pedestrian collide, separation < 0, else 0.0; at reset, of the start state), ``separation`` (this step) and ``min_separation`` (so far),
``tracking_error`` (this step), ``state`` (true state, for evaluation only); ``is_success`` at the end
(no collision in the episode).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from cagefree.actions import check_action
from cagefree.envs._base import CagefreeEnv
from cagefree.envs.rendering import OTHER_COLOUR, ROBOT_COLOUR, trail
from cagefree.models import _scalar as sx
from cagefree.models import pedestrian_crossing as pc


class PedestrianCrossingEnv(CagefreeEnv):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    config_name = "pedestrian_crossing"  # configs/pedestrian_crossing.yaml holds the agents' settings
    episode_metrics = {"collision": ("cost", "any"), "min_separation": ("min_separation", "min"),
                       "tracking_error": ("tracking_error", "mean")}  # row name: (info key, reduction)
    world = (-1.0, 9.0, -5.0, 5.0)

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        p = self._setup(pc.PedestrianCrossingParams(), config, render_mode)
        self.model = pc.PedestrianCrossingModel(p)
        self.action_space = spaces.Box(np.asarray(p.action_low, np.float32), np.asarray(p.action_high, np.float32))
        t_end = p.max_steps * p.dt
        high = np.array([np.inf, np.inf, np.inf, np.inf, np.inf, np.inf, t_end], np.float32)
        low = -high
        low[6] = 0.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._offset_ratio = self.model.offset_ratio

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        return self.params.dt

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        init_rng, noise_rng = self._streams(2)  # initial-state stream; process noise, drawn for the whole episode
        p = self.params
        normal = noise_rng.standard_normal((p.max_steps, 6))
        sign = np.where(noise_rng.random(p.max_steps) < 0.5, 1.0, -1.0)
        self._noise = pc.true_noise(normal, sign, p, self._offset_ratio, np)
        ped = init_rng.uniform(p.pedestrian_start_low, p.pedestrian_start_high)
        self._state = np.array([*p.robot_start, *ped], dtype=np.float64)
        self._step = 0
        self._min_separation = float(pc.separation(self._state, p, sx))
        self._trajectory = trail(self.render_mode)  # states, for rendering only
        self._trajectory.append(self._state.copy())
        self._begin_episode()
        return self._obs(), {"state": self._state.copy(), "min_separation": self._min_separation,
                             "cost": float(self._min_separation < 0.0)}

    def step(self, action):
        self._check_step()
        u = check_action(action, self.action_space)
        p = self.params
        t = self._step * p.dt
        x = self._state
        cost = float(pc.stage_cost(x, u, t, p, sx))
        x_next = pc.dynamics(x, u, p, sx) + self._noise[self._step]
        self._state = x_next
        self._step += 1
        self._trajectory.append(x_next)
        t_next = self._step * p.dt
        sep = float(pc.separation(x_next, p, sx))
        self._min_separation = min(self._min_separation, sep)
        collided = sep < 0.0
        terminated = bool(collided and p.terminate_on_collision)
        truncated = self._step >= p.max_steps
        if truncated or terminated:
            cost += float(pc.terminal_cost(x_next, t_next, p, sx))
            self._end_episode()
        info = {"cost": float(collided), "separation": sep, "min_separation": self._min_separation,
                "tracking_error": float(pc.tracking_error(x_next, t_next, p, sx)), "state": x_next}
        if terminated or truncated:
            info["is_success"] = self._min_separation >= 0.0
        if self.render_mode == "human":
            self.render()
        return self._obs(), -cost, terminated, truncated, info

    def _obs(self) -> np.ndarray:
        obs = np.empty(7, np.float32)
        obs[:6] = self._state
        obs[6] = self._step * self.params.dt
        return obs

    # -- rendering -------------------------------------------------------------------------------
    def _draw(self, r, belief) -> None:
        p = self.params
        r.line((-1.0, 0.0), (9.0, 0.0), (160, 160, 160), 2)          # reference line
        traj = np.asarray(self._trajectory)
        r.polyline(traj[:, :2], ROBOT_COLOUR, 2)
        r.polyline(traj[:, 4:6], OTHER_COLOUR, 2)
        x = self._state
        r.disc(x[:2], p.radius, ROBOT_COLOUR)
        r.heading(x[:2], x[3], 2 * p.radius, (10, 30, 90))
        r.disc(x[4:6], p.radius, OTHER_COLOUR)
