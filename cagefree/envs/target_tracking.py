"""``cagefree/RangeOnlyTracking-v0``: a robot gathers range-only measurements of 20 Brownian targets.

Observation (2 + K + 1,) float32: robot position ``p`` (m), the ranges ``d_1 … d_K`` (m) measured at the end
of the step, and ``t`` (s). Action (2,) float32: velocity in [−2, 2]² m/s, held for one step of dt = 0.2 s;
actions outside the box are clipped, non-finite or wrongly shaped ones raise ``ValueError``.
Reward: −½uᵀCu u·dt only, the control part of the belief-space reward: the information part needs a
belief, so RL on this id learns nothing about tracking — use ``cagefree/RangeOnlyTrackingBelief-v0``, whose
reward is −(½uᵀCu u·dt + h(b⁺) − h(b)) (``cagefree.models.target_tracking.belief_reward``). Episodes are
truncated after ``max_steps`` (1000 = 200 s); stepping after that raises until ``reset``.

Targets start from a fixed layout (``layout_seed``, as in the authors' runs) unless ``randomize_layout``; the
reset seed drives the target motion and the sensor noise (separate streams). The Brownian increments over one
step are drawn as one N(0, Q·dt) per target, the exact sum of the 20 sub-steps of dtc.

``info``: ``state`` (robot and true target positions, for evaluation only) and ``cost``, the step's
constraint cost as in Safety-Gymnasium (always 0.0: this scenario has no safety constraint).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from cagefree.actions import check_action
from cagefree.envs._base import CagefreeEnv, functional_float
from cagefree.envs.rendering import OTHER_COLOUR, ROBOT_COLOUR, trail
from cagefree.geometry import CHI2_2DOF_99
from cagefree.models import target_tracking as tt


class RangeOnlyTrackingEnv(CagefreeEnv):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 25}
    config_name = "target_tracking"
    episode_metrics = {"worst_entropy_final": ("worst_entropy", "final"),  # the belief id reports worst_entropy
                       "worst_entropy_t50": ("worst_entropy", "at:50s"),
                       "worst_entropy_t100": ("worst_entropy", "at:100s"),
                       "worst_entropy_t150": ("worst_entropy", "at:150s"),
                       "worst_entropy_curve": ("worst_entropy", "curve")}
    world = (-5.0, 35.0, -5.0, 35.0)
    filter_factory = "cagefree.models.target_tracking:make_filter"  # BeliefWrapper's default filter

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        p = self._setup(tt.TargetTrackingParams(), config, render_mode)
        self.model = tt.TargetTrackingModel(p)
        K = p.num_targets
        self.action_space = spaces.Box(-p.u_max, p.u_max, (2,), np.float32)
        high = np.full(2 + K + 1, np.inf, np.float32)
        low = np.concatenate([np.full(2, -np.inf), np.zeros(K + 1)]).astype(np.float32)
        high[-1] = p.max_steps * p.dt
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._layout = p.layout(np.random.default_rng(p.layout_seed))

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        return self.params.dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        layout_rng, self._motion_rng, self._sensor_rng = self._streams(3)
        p = self.params
        self._targets = p.layout(layout_rng) if p.randomize_layout else self._layout.copy()
        self._robot = np.asarray(p.robot_start, np.float64)
        self._step = 0
        self._ranges = np.zeros(p.num_targets)  # no measurement at t = 0
        self._path = trail(self.render_mode)  # robot positions, for rendering only
        self._path.append(self._robot.copy())
        self._begin_episode()
        return self._obs(), {"state": self._state(), "cost": 0.0}

    def step(self, action):
        self._check_step()
        u = check_action(action, self.action_space)
        p = self.params
        self._robot = tt.robot_motion(self._robot, u, p.dt)
        self._targets = self._targets + np.sqrt(p.target_diffusion * p.dt) * self._motion_rng.standard_normal(
            self._targets.shape)
        r = tt.noise_variance(self._robot, self._targets, p, np)
        v = np.sqrt(r)[:, None] * self._sensor_rng.standard_normal(self._targets.shape)
        self._ranges = tt.measure(self._robot, self._targets, v, np)
        self._step += 1
        reward = -float(tt.control_cost(u, p, np)) * p.dt
        terminated, truncated, info = self._stepped()
        return self._obs(), reward, terminated, truncated, info

    # -- the fused belief step (cagefree.protocols.FunctionalTwin, BeliefWrapper) -------------------
    def functional_twin(self):
        from cagefree.functional._base import functional_twin
        from cagefree.functional.target_tracking import RangeOnlyTracking

        return functional_twin(RangeOnlyTracking, self.params)

    def draw_noise(self) -> np.ndarray:
        """(2, K, 2) ``functional_float``: the motion then the sensor standard normals that ``step`` draws."""
        self._check_step()
        shape = self._targets.shape
        return np.stack([self._motion_rng.standard_normal(shape), self._sensor_rng.standard_normal(shape)]
                        ).astype(functional_float())

    def functional_state(self):
        from cagefree.functional.target_tracking import RangeOnlyTrackingState

        f = functional_float()
        return RangeOnlyTrackingState(time=np.int32(self._step), robot=self._robot.astype(f),
                                      targets=self._targets.astype(f), ranges=self._ranges.astype(f))

    def load_functional_state(self, state, action):
        self._robot, self._targets = np.asarray(state.robot, np.float64), np.asarray(state.targets, np.float64)
        self._ranges = np.asarray(state.ranges, np.float64)
        self._step = int(state.time)
        return self._stepped()

    def _stepped(self):
        """The end of ``step``: the path, the truncation, the human render; -> (terminated, truncated, info)."""
        self._path.append(self._robot.copy())
        truncated = self._step >= self.params.max_steps
        if truncated:
            self._end_episode()
        if self.render_mode == "human":
            self.render()
        return False, truncated, {"state": self._state(), "cost": 0.0}

    def _state(self) -> np.ndarray:
        return np.concatenate([self._robot, self._targets.ravel()])

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._robot, self._ranges, [self._step * self.params.dt]]).astype(np.float32)

    def _draw(self, r, belief) -> None:
        """Robot path, true targets and, given a belief, the 99% error ellipses of its targets."""
        r.polyline(np.asarray(self._path), ROBOT_COLOUR, 2)
        for q in self._targets:
            r.disc(q, 0.3, OTHER_COLOUR)
        if belief is not None:
            for mean, cov in zip(np.asarray(belief.mean), np.asarray(belief.cov)):
                r.ellipse(mean, cov, CHI2_2DOF_99, (30, 150, 60))
        r.disc(self._robot, 0.5, ROBOT_COLOUR)
