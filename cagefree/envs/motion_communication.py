"""``cagefree/MotionCommunication-v0``: a receiver with a monocular camera decodes which of the codebook's
trajectories a sender flies, while it is unsure of its own pose (thesis chapter 2).

One step is one sender transition to its next waypoint (``dt`` = 7 s). ``reset`` draws the true
class (uniformly, or the reset seed mod M with ``class_sampling: seed``, or ``options={"true_class": m}``) and
the receiver's pose (4.2 m from the centre, azimuth ψ ~ U[−60°, 60°], yaw error ~ U[−10°, 10°]), then plays
the first lap with the receiver stationary: its n = 6 measurements initialise the belief. ``max_steps``
(30) actions follow; the episode is then truncated.

Action ``Discrete(35)``: ``a = 7 i_y + i_yaw``, lateral translation ``lateral_actions[i_y]`` (m, positive to
the left) then yaw ``yaw_actions_deg[i_yaw]`` (positive to the left), with process noise
Q = diag(Q_r, Q_t, Q_x) on (ω, t, x); a step is one compiled JAX call (``models.motion_communication.true_step``,
float32).

Observation (3n + 1,) float32: the last n measurements, oldest first, each (u px, v px, visible), the pixel
clipped to the 640 × 480 image and (0, 0, 0) when the sender was outside the field of view or behind the
camera; then the number of controlled steps taken. Reward 0: the information reward needs a belief, use
``cagefree/MotionCommunicationBelief-v0`` (the MHEKF, reward log H(b) − log H(b′)).

``info``: ``state`` (9,) the true (ω, t, x), for evaluation only, ``true_class`` and ``cost`` (the step's
constraint cost as in Safety-Gymnasium: always 0.0, this scenario has no safety constraint); the belief id adds
``entropy``, ``classification_error``, ``attitude_error``, ``position_error``, ``is_success`` and ``belief``.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from cagefree.actions import check_action
from cagefree.envs._base import CagefreeEnv
from cagefree.envs.rendering import trail
from cagefree.geometry import so3_exp
from cagefree.jax_setup import ensure_jax_usable, shared_jit
from cagefree.models import motion_communication as mc

CLASS_COLOURS = [(200, 60, 40), (40, 120, 200), (40, 160, 60), (160, 60, 180), (200, 150, 30)]


class MotionCommunicationEnv(CagefreeEnv):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}
    config_name = "motion_communication"
    reset_options = ("true_class",)  # options={"true_class": m} picks the class
    episode_metrics = {f"{key}_{how}": (key, how) for key in
                       ("classification_error", "entropy", "attitude_error", "position_error")
                       for how in ("final", "curve")}  # reported by the belief id's filter
    world = (-6.0, 18.0, -6.0, 6.0)   # left half: top view of x ∈ [-6, 6] m; right half: the camera image
    render_size = (960, 480)
    filter_factory = "cagefree.models.motion_communication:make_filter"

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        p = self._setup(mc.MotionCommunicationParams(), config, render_mode)
        self.model = mc.MotionCommunicationModel(p)
        n = p.waypoints_per_lap
        self.action_space = spaces.Discrete(p.num_actions)
        high = np.append(np.tile([p.image_width, p.image_height, 1.0], n), p.max_steps)
        self.observation_space = spaces.Box(np.zeros_like(high, np.float32), high.astype(np.float32),
                                            dtype=np.float32)
        self._waypoints = mc.codebook_waypoints(p)
        self._true_step = shared_jit(mc.true_step, p)
        self._process_std = np.sqrt(p.true_process_noise_diag)
        self._pixel_std = np.sqrt(np.asarray(p.measurement_noise_var, np.float64))
        self._image_size = np.array([p.image_width, p.image_height], np.float64)

    @property
    def dt(self) -> float:
        """Seconds per env step (one sender transition)."""
        return self.params.dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        ensure_jax_usable(type(self).__name__)  # the step is one compiled JAX call
        p = self.params
        options = dict(options or {})
        pose_rng, self._motion_rng, self._sensor_rng = self._streams(3)
        if "true_class" in options:
            m = options["true_class"]
            if isinstance(m, bool) or not isinstance(m, int | np.integer) or not 0 <= m < p.num_classes:
                raise ValueError(f"options['true_class'] must be an int in [0, {p.num_classes - 1}], got {m!r}")
        elif p.class_sampling == "seed" and seed is not None:
            m = seed % p.num_classes
        else:
            m = self.np_random.integers(p.num_classes)
        self._class = int(m)
        self._receiver = mc.initial_pose(pose_rng, p)
        self._window = np.zeros((p.waypoints_per_lap, 3))
        # the first lap, receiver stationary: the n waypoints' draws at once (a generator's draws of (n, 3) are
        # its n draws of 3 in turn)
        n = p.waypoints_per_lap
        senders = self._waypoints[self._class] + self._process_std[6:] * self._motion_rng.standard_normal((n, 3))
        pixels, visible = mc.project(self._receiver, senders, p, np)
        pixels = pixels + self._pixel_std * self._sensor_rng.standard_normal((n, 2))
        for pixel, seen in zip(pixels, visible):
            self._record(pixel, bool(seen))
        self._sender = senders[-1]
        self._k, self._step = p.waypoints_per_lap - 1, 0
        self.first_lap = self._window.copy()  # (n, 3) what initialised the belief (for figures)
        self._path = trail(self.render_mode)  # receiver positions, for rendering only
        self._path.append(self._receiver[3:].copy())
        self._begin_episode()
        return self._obs(), self._info()

    def step(self, action):
        self._check_step()
        a = check_action(action, self.action_space)
        p = self.params
        noise = self._process_std * self._motion_rng.standard_normal(mc.STATE_DIM)
        pixel_noise = self._pixel_std * self._sensor_rng.standard_normal(2)
        out = np.asarray(self._true_step(self._state().astype(np.float32), a, self._k, self._class,
                                         noise.astype(np.float32), pixel_noise.astype(np.float32)), np.float64)
        self._receiver, self._sender = out[:6], out[6:9]
        self._k = (self._k + 1) % p.waypoints_per_lap
        self._step += 1
        self._record(out[9:11], out[11] > 0.5)
        terminated, truncated, info = self._stepped()
        return self._obs(), 0.0, terminated, truncated, info

    def _stepped(self):
        """The end of ``step``: the path, the truncation, the human render; -> (terminated, truncated, info)."""
        self._path.append(self._receiver[3:].copy())
        truncated = self._step >= self.params.max_steps
        if truncated:
            self._end_episode()
        if self.render_mode == "human":
            self.render()
        return False, truncated, self._info()

    # -- the fused belief step (cagefree.protocols.FunctionalTwin, BeliefWrapper) -------------------
    def functional_twin(self):
        from cagefree.functional._base import functional_twin
        from cagefree.functional.motion_communication import MotionCommunication

        return functional_twin(MotionCommunication, self.params)

    def draw_noise(self) -> dict[str, np.ndarray]:
        """The process (9,) and pixel (2,) standard normals ``step`` draws, float32."""
        self._check_step()
        return {"process": self._motion_rng.standard_normal(mc.STATE_DIM).astype(np.float32),
                "pixel": self._sensor_rng.standard_normal(2).astype(np.float32)}

    def functional_state(self):
        from cagefree.functional.motion_communication import MotionCommunicationState

        return MotionCommunicationState(time=np.int32(self._step), s=self._state().astype(np.float32),
                                        k=np.int32(self._k), true_class=np.int32(self._class),
                                        window=self._window.astype(np.float32))

    def load_functional_state(self, state, action):
        s = np.asarray(state.s, np.float64)
        self._receiver, self._sender = s[:6], s[6:9]
        self._k, self._step = int(state.k), int(state.time)
        self._window = np.asarray(state.window, np.float64)
        return self._stepped()

    def _record(self, noisy_pixel: np.ndarray, visible: bool) -> None:
        """Append a measurement (u, v, visible) to the window of the last n, the pixel clipped to the image."""
        self._window[:-1] = self._window[1:]
        self._window[-1] = (*np.clip(noisy_pixel, 0.0, self._image_size), 1.0) if visible else 0.0

    def _state(self) -> np.ndarray:
        return np.concatenate([self._receiver, self._sender])

    def _obs(self) -> np.ndarray:
        return np.append(self._window.ravel(), self._step).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        return {"state": self._state(), "true_class": self._class, "cost": 0.0}

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in super().__getstate__().items() if k != "_true_step"}  # compiled: rebuilt

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._true_step = shared_jit(mc.true_step, self.params)

    # -- rendering -------------------------------------------------------------------------------
    def _draw(self, r, belief) -> None:
        """Left: top view (x right, y away from the receiver's start) of the receiver, its path and field of
        view, the codebook (segments: the ellipses seen edge-on) and the sender; with a belief, each class'
        receiver estimate. Right: the camera image with the last lap's measurements (and, with a belief, each
        class' predicted pixel), and the class probabilities as bars."""
        p = self.params
        for m, axes in enumerate(p.codebook_semi_axes):
            r.line((-axes[0], 0.0), (axes[0], 0.0), CLASS_COLOURS[m % 5], 5 if m == self._class else 1)
        r.disc(self._sender[:2], 0.12, (0, 0, 0))
        r.polyline(np.asarray(self._path)[:, :2], (120, 120, 120), 1)
        R = so3_exp(self._receiver[:3], np)
        heading = math.atan2(R[1, 0], R[0, 0])
        half = math.radians(p.hfov_deg) / 2
        for side in (-half, half):
            r.line(self._receiver[3:5], self._receiver[3:5] + 8.0 * np.array([math.cos(heading + side),
                                                                              math.sin(heading + side)]), (250, 190, 60))
        r.disc(self._receiver[3:5], 0.2, (30, 30, 30))
        r.heading(self._receiver[3:5], heading, 0.6, (30, 30, 30))
        probabilities = None
        if belief is not None:
            probabilities = mc.class_probabilities_np(belief.log_weights)
            for m, mean in enumerate(np.asarray(belief.mean, np.float64)):
                r.disc(mean[3:5], 0.08 + 0.15 * probabilities[m], CLASS_COLOURS[m % 5])
        # camera panel: the image scaled by 0.75 at the top of the right half
        x0, scale = r.size[0] // 2 + 1, 0.75
        r.screen_rect((x0, 0, int(p.image_width * scale), int(p.image_height * scale)), (235, 235, 235))
        for u, v, seen in self._window:
            if seen:
                r.screen_disc((x0 + u * scale, v * scale), 4, (0, 0, 0))
        if belief is not None:
            for m, mean in enumerate(np.asarray(belief.mean, np.float64)):
                pixel, visible = mc.measure(mean, p, np)
                if visible:
                    r.screen_disc((x0 + pixel[0] * scale, pixel[1] * scale), 6, CLASS_COLOURS[m % 5], 2)
            width, area = (r.size[0] - x0) // len(probabilities), r.size[1] - int(p.image_height * scale) - 10
            for m, prob in enumerate(probabilities):
                height = int(round(prob * area))
                r.screen_rect((x0 + m * width + 10, r.size[1] - height, width - 20, height), CLASS_COLOURS[m % 5])
                if m == self._class:  # the true class is outlined
                    r.screen_rect((x0 + m * width + 6, r.size[1] - area, width - 12, area), (0, 0, 0), 2)
