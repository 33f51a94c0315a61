"""``cagefree/ObjectManipulation-v0``: a robot attached to a plate of unknown mass pushes it to a goal pose.

The truth is a pymunk 7 rigid body (top-down, no gravity, no collisions): one dynamic body with the plate's
mass m and moment J set explicitly and a ``plate_width`` × ``plate_height`` box shape (1.0 × 0.5 m). Each env
step holds u = (fx, fy, τ) for dt/dtc = 20 sub-steps of dtc = 0.01 s; before every sub-step the body gets the
world-frame force f at the attachment point R(θ) r (torque (R(θ) r) × f), the torque τ and the viscous
friction −µ v at the centre of mass (pymunk resets forces after each ``space.step``). Chipmunk moves the
position with the old velocity before it integrates the velocity, so with the forces computed from the state at
the start of each sub-step the body follows exactly the explicit Euler of ``manipulation.dynamics`` at dtc (the
authors' discretisation; ``tests/test_manipulation.py``). The truth has no process noise; the space is rebuilt on
every reset. With ``physics="euler"`` the env steps that explicit Euler itself (``manipulation.euler_step``, no
pymunk): the truth of the functional env ``cagefree.functional.manipulation``, for lockstep tests against it. With ``randomize_parameters`` the plate's (m, J, rx, ry, µ) are drawn from the prior, truncated
to physical values (``ManipulationParams.draw_parameters``), with the reset seed.

Observation (10,) float32: the 9-D sensor reading at the attachment point (pxr, pyr, θ, vxr, vyr, ω, axr, ayr,
α) in m, rad, m/s, rad/s, m/s², rad/s², plus ``t`` (s); additive noise N(0, R) from its own seeded stream;
θ is the true heading in [0, 2π) plus noise (not re-wrapped). Positions and velocities are pymunk's; the
accelerations are estimated from pymunk's velocities, not from the model: the centre-of-mass velocity and ω
after the last three sub-steps k = n−2, n−1, n give two finite differences, linearly extrapolated to the step's
end, a = (2 v_n − 3 v_{n−1} + v_{n−2})/dtc and the same for α (second order: the plain one-sided difference lags
by a sub-step), then carried to the attachment point by rigid-body kinematics a_r = a + α × r_w − ω² r_w
(``manipulation.attachment_reading``); with ``physics="euler"`` the same extrapolation of the Euler sub-steps'
accelerations, 2a_{n−1} − a_{n−2}, computed without the differences' cancellation.
The reset observation is the reading of the start state with u = 0 (friction-only accelerations); a filter
following the authors starts from the prior and makes its first update at t = dt.

Action (3,) float32: (fx, fy, τ) in [−3, 3] N, N, N·m; actions outside the box are clipped, non-finite or
wrongly shaped ones raise ``ValueError``. Reward: −c(x, u)·dt with c = ``belief_cost`` of the true state
before the step (covariance zero) and the applied u, so that RL on this id has a signal (the belief id's reward
uses the belief cost instead). No terminal cost. Episodes are truncated after ``max_steps`` (100 = 20 s);
stepping after that raises until ``reset``.

``info``: ``state`` (the true 11-D state (px, py, θ ∈ [0, 2π), vx, vy, ω, m, J, rx, ry, µ), for evaluation
only), ``residual_norm`` (‖x[0:6] − x*‖, θ in [0, 2π)), ``cost`` (the step's constraint cost as in
Safety-Gymnasium: always 0.0, this scenario has no safety constraint); ``is_success`` at the end (final
residual norm below ``success_residual``).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import pymunk
from gymnasium import spaces

from cagefree.actions import check_action
from cagefree.envs._base import CagefreeEnv, functional_float
from cagefree.envs.rendering import OTHER_COLOUR, ROBOT_COLOUR, trail
from cagefree.models import manipulation as mp

_ZERO_COV = np.zeros((mp.STATE_DIM, mp.STATE_DIM))
_ANGLE, _VELOCITY, _ANGULAR_VELOCITY = pymunk.Body.angle, pymunk.Body.velocity, pymunk.Body.angular_velocity
_FORCE, _TORQUE = pymunk.Body.force, pymunk.Body.torque


class ObjectManipulationEnv(CagefreeEnv):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 5}
    config_name = "manipulation"
    episode_metrics = {"residual_norm_final": ("residual_norm", "final"),
                       "residual_norm_t5": ("residual_norm", "at:5s"),
                       "residual_norm_t10": ("residual_norm", "at:10s"),
                       "residual_norm_t15": ("residual_norm", "at:15s"),
                       "residual_norm_curve": ("residual_norm", "curve")}
    world = (-3.0, 5.0, -3.0, 5.0)
    filter_factory = "cagefree.models.manipulation:make_filter"  # BeliefWrapper's default filter

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        p = self._setup(mp.ManipulationParams(), config, render_mode)
        self.model = mp.ManipulationModel(p)
        self.action_space = spaces.Box(-p.u_max, p.u_max, (mp.ACTION_DIM,), np.float32)
        high = np.full(mp.SENSOR_DIM + 1, np.inf, np.float32)
        low = -high
        low[-1], high[-1] = 0.0, p.max_steps * p.dt
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._sensor_sd = np.sqrt(np.asarray(p.sensor_noise))

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        return self.params.dt

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        plate_rng, self._sensor_rng = self._streams(2)
        p = self.params
        plate = p.draw_parameters(plate_rng) if p.randomize_parameters else None
        x0 = mp.initial_state(p, plate)
        self._plate = x0[6:].copy()                 # true (m, J, rx, ry, µ)
        if p.physics == "pymunk":
            self._build_space(x0)
        self._step = 0
        self._u = np.zeros(mp.ACTION_DIM)
        self._state = x0
        self._accel = np.array([-x0[10] * x0[3] / x0[6], -x0[10] * x0[4] / x0[6], 0.0])  # u = 0: friction only
        self._path = trail(self.render_mode)  # plate poses, for rendering only
        self._path.append(x0[:3].copy())
        self._begin_episode()
        return self._obs(), self._info()

    def _build_space(self, x0: np.ndarray) -> None:
        p = self.params
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        body = pymunk.Body(float(x0[6]), float(x0[7]))  # mass and moment explicit; the shape has no density
        shape = pymunk.Poly.create_box(body, (p.plate_width, p.plate_height))
        body.position = (float(x0[0]), float(x0[1]))
        body.angle = float(x0[2])
        body.velocity = (float(x0[3]), float(x0[4]))
        body.angular_velocity = float(x0[5])
        space.add(body, shape)
        self._space, self._body = space, body

    def step(self, action):
        self._check_step()
        u = check_action(action, self.action_space)
        p = self.params
        reward = -float(mp.belief_cost(self._state, _ZERO_COV, u, p, np)) * p.dt
        if p.physics == "pymunk":
            self._simulate(float(u[0]), float(u[1]), float(u[2]))
        else:
            self._state, self._accel = mp.euler_step(self._state, np.asarray(u, np.float64), p, np)
        self._u = u
        self._step += 1
        terminated, truncated, info = self._stepped()
        return self._obs(), reward, terminated, truncated, info

    def _stepped(self):
        """The end of ``step``: the path, the truncation (``is_success``), the human render; -> (terminated,
        truncated, info)."""
        p = self.params
        self._path.append(self._state[:3].copy())
        truncated = self._step >= p.max_steps
        info = self._info()
        if truncated:
            info["is_success"] = bool(info["residual_norm"] < p.success_residual)
            self._end_episode()
        if self.render_mode == "human":
            self.render()
        return False, truncated, info

    # -- the fused belief step (cagefree.protocols.FunctionalTwin, BeliefWrapper) -------------------
    def functional_twin(self):
        """``cagefree.functional.manipulation``: its truth is the explicit Euler that pymunk's equals (see there)."""
        from cagefree.functional._base import functional_twin
        from cagefree.functional.manipulation import ObjectManipulation

        return functional_twin(ObjectManipulation, self.params)

    def draw_noise(self) -> np.ndarray:
        """(9,) ``functional_float``: the sensor standard normals of the reading ``step`` draws."""
        self._check_step()
        return self._sensor_rng.standard_normal(mp.SENSOR_DIM).astype(functional_float())

    def functional_state(self):
        from cagefree.functional.manipulation import ObjectManipulationState

        return ObjectManipulationState(time=np.int32(self._step), x=self._state.astype(functional_float()))

    def load_functional_state(self, state, action):
        """The state after the step; the pymunk body (``physics="pymunk"``) is moved to it, so that the env's
        own ``step`` could go on from there. The acceleration estimate stays the reset's: the reading was
        taken inside the compiled step."""
        x = np.asarray(state.x, np.float64)
        self._state, self._u, self._step = x, action, int(state.time)
        if self.params.physics == "pymunk":
            body = self._body
            body.position, body.angle = (float(x[0]), float(x[1])), float(x[2])
            body.velocity, body.angular_velocity = (float(x[3]), float(x[4])), float(x[5])
        return self._stepped()

    def _simulate(self, fx: float, fy: float, tau: float) -> None:
        """Hold (fx, fy, τ) for one env step of pymunk sub-steps; update the true state and the
        acceleration estimate (see the module docstring)."""
        p = self.params
        body, space_step, dtc, n = self._body, self._space.step, p.dtc, p.substeps
        _, _, rx, ry, mu = self._plate.tolist()
        cos, sin = math.cos, math.sin
        # the public properties' accessors, called directly: Body.__setattr__ costs more than the physics
        get_angle, get_velocity, get_w = _ANGLE.fget, _VELOCITY.fget, _ANGULAR_VELOCITY.fget
        set_force, set_torque = _FORCE.fset, _TORQUE.fset
        hist = []  # (vx, vy, ω) after sub-steps n−2, n−1, n
        for k in range(n + 1):
            th = get_angle(body)
            vx, vy = get_velocity(body)
            if k >= n - 2:
                w = get_w(body)
                hist.append((vx, vy, w))
                if k == n:
                    break
            c, s = cos(th), sin(th)
            set_force(body, (fx - mu * vx, fy - mu * vy))
            set_torque(body, (rx * c - ry * s) * fy - (rx * s + ry * c) * fx + tau)
            space_step(dtc)
        px, py = body.position
        h = np.asarray(hist)
        self._accel = (2.0 * h[2] - 3.0 * h[1] + h[0]) / dtc  # (ax, ay, α) of the centre of mass at the end
        self._state = np.array([px, py, th % mp.TWO_PI, vx, vy, w, *self._plate])

    def _reading(self) -> np.ndarray:
        """The noise-free 9-D reading of the simulated body (accelerations from pymunk's velocities)."""
        return mp.attachment_reading(self._state, self._accel, np)

    def _obs(self) -> np.ndarray:
        obs = np.empty(mp.SENSOR_DIM + 1, np.float32)
        obs[:-1] = self._reading() + self._sensor_sd * self._sensor_rng.standard_normal(mp.SENSOR_DIM)
        obs[-1] = self._step * self.params.dt
        return obs

    def _info(self) -> dict[str, Any]:
        return {"state": self._state.copy(), "residual_norm": float(mp.residual_norm(self._state, self.params, np)),
                "cost": 0.0}

    # -- pickling: pymunk objects are rebuilt from the state -------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state.pop("_space", None)
        state.pop("_body", None)
        if "_body" in self.__dict__:
            b = self._body
            state["_pymunk_state"] = (tuple(b.position), b.angle, tuple(b.velocity), b.angular_velocity)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        pm = state.pop("_pymunk_state", None)
        self.__dict__.update(state)
        if pm is not None:
            self._build_space(self._state)
            (px, py), angle, (vx, vy), w = pm
            self._body.position, self._body.angle = (px, py), angle  # exact, θ unwrapped as pymunk had it
            self._body.velocity, self._body.angular_velocity = (vx, vy), w

    # -- rendering -------------------------------------------------------------------------------
    def _draw(self, r, belief) -> None:
        """Goal pose (grey), plate path and outline (blue), force arrow at the attachment point (red, 0.3 m
        per N) and, given a belief over the 11-D state, its plate pose (green) and 95% position ellipse."""
        p = self.params
        gx, gy, gth = p.goal[:3]
        r.polyline(mp.plate_outline(p, gx, gy, gth), (160, 160, 160), 2)
        r.heading((gx, gy), gth, p.plate_width / 2, (160, 160, 160))
        path = np.asarray(self._path)
        r.polyline(path[:, :2], ROBOT_COLOUR, 2)
        px, py, th = self._state[:3]
        r.polyline(mp.plate_outline(p, px, py, th), ROBOT_COLOUR, 3)
        r.heading((px, py), th, p.plate_width / 2, (10, 30, 90))
        rx, ry = self._state[8:10]
        c, s = math.cos(th), math.sin(th)
        attach = np.array([px + rx * c - ry * s, py + rx * s + ry * c])
        r.disc(attach, 0.06, OTHER_COLOUR)
        r.line(attach, attach + 0.3 * self._u[:2], OTHER_COLOUR, 3)
        if belief is not None:
            mean, cov = np.asarray(belief.mean, np.float64), np.asarray(belief.cov, np.float64)
            r.polyline(mp.plate_outline(p, mean[0], mean[1], mean[2]), (30, 150, 60), 2)
            r.ellipse(mean[:2], cov[:2, :2], 5.991, (30, 150, 60))
