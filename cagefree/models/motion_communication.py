"""Motion-based communication with a monocular camera (thesis chapter 2): codebook, motion, camera.

Groundwork for the ``MotionCommunication`` scenario (spec ``motion_communication.md``); the env, the MHEKF
filter and the agents build on these pure functions. Every array function takes ``xp`` (``numpy`` for the env,
``jax.numpy`` for the planners, jit-able) and works on single states (no batch axes).

Frames and conventions (all lengths in m, angles in rad unless the name says ``_deg``):

* **Trajectory frame** (inertial): x right, y away from the receiver's nominal position, z up. The sender's
  codebook trajectories are ellipses in the x–z plane (y = 0) centred at the origin.
* **Receiver pose** ``r = (ω, t)`` ∈ R⁶: ``ω`` (3,) the angle-axis attitude, ``R = exp([ω]×)`` maps body
  coordinates to trajectory coordinates; ``t`` (3,) the body origin in the trajectory frame.
* **Body frame** (FLU): x_b **forward = the camera's optical axis**, y_b left, z_b up. The camera is mounted at
  the body origin. The nominal pose (ψ = 0, no yaw error) is ``t = (0, -d, 0)``, ``ω = (0, 0, π/2)``: x_b
  along +y, y_b along −x, z_b along +z, so the image's right is the trajectory frame's +x.
* **Image**: pixel ``(u, v)``, u to the right, v downwards, origin at the top-left corner, principal point at
  the image centre ``(W/2, H/2)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.stats import norm

from cagefree import geometry
from cagefree.config import Validated, param
from cagefree.filters import pose_fit
from cagefree.filters.gaussian import GaussianBelief, flat_size, flatten, unflatten
from cagefree.filters.mhekf import (MultiHypothesisBelief, class_probabilities, entropy, init_belief,
                                    mhekf_predict, mhekf_update)
from cagefree.geometry import MIN_DEPTH, hat, pinhole, rotation_angle, so3_exp, so3_log, so3_right_jacobian, \
    so3_right_jacobian_inv
from cagefree.jax_setup import shared_jit


@dataclass(frozen=True)
class MotionCommunicationParams(Validated):
    """Scenario settings; defaults are the thesis' values (Table 2.1, 2.6.1) or the spec's *chosen* ones."""

    renamed = {"step_duration": "dt"}  # old config key -> new one (merge_config names it)

    # Ranges: lengths <= 100 m, variances <= 1e4 (px² <= 1e6), at most 100 classes, 1000 waypoints per lap and
    # 10_000 actions, episodes <= 1e6 steps.
    codebook_semi_axes: tuple[tuple[float, float], ...] = param(
        ((1.0, 1.0), (0.7, 1.0), (0.5, 1.0)), gt=0, le=100, max_length=100)  # m, (a_x, a_z) per class
    waypoints_per_lap: int = param(6, ge=3, le=1000)      # waypoints per ellipse = sender steps per lap
    max_steps: int = param(30, ge=1, le=10**6)            # controlled steps: receiver actions after the first lap
    image_width: int = param(640, ge=1, le=100_000)       # px
    image_height: int = param(480, ge=1, le=100_000)      # px
    hfov_deg: float = param(80.1, gt=0, lt=180)           # horizontal field of view
    vfov_deg: float = param(64.5, gt=0, lt=180)           # vertical field of view
    measurement_noise_var: tuple[float, float] = param((10.0, 10.0), gt=0, le=1e6)      # px², R = diag
    process_noise_attitude: tuple[float, float, float] = param((1e-3, 1e-3, 1e-2), gt=0, le=1e4)  # Q_r, rad²
    process_noise_position: tuple[float, float, float] = param((5e-2, 5e-2, 1e-3), gt=0, le=1e4)  # Q_t, m²
    process_noise_sender: tuple[float, float, float] = param((1e-4, 1e-3, 1e-3), gt=0, le=1e4)    # Q_x, m²
    initial_distance: float = param(4.2, gt=0, le=1e3)    # m, receiver to trajectory centre
    azimuth_range_deg: float = param(60.0, ge=0, lt=90)   # ψ ~ U[-range, range]
    yaw_error_deg: float = param(10.0, ge=0, le=90)       # yaw error ~ U[-range, range]
    prior_std_attitude: float = param(0.05, gt=0, le=100)  # rad, per axis of ω
    prior_std_position: float = param(0.3, gt=0, le=100)   # m, per axis of t
    prior_std_sender: float = param(0.1, gt=0, le=100)     # m, per axis of x
    weight_sigma: float = param(100.0, gt=0, le=1e6)      # σ of φ_0 ∝ exp(-residual / (2σ²))
    lateral_actions: tuple[float, ...] = param((-1.0, -0.5, 0.0, 0.5, 1.0), ge=-100, le=100,
                                               max_length=10_000)  # m, along body y (left)
    yaw_actions_deg: tuple[float, ...] = param((-45.0, -25.0, -10.0, 0.0, 10.0, 25.0, 45.0), ge=-360, le=360,
                                               max_length=10_000)  # about body z
    dt: float = param(7.0, gt=0, le=1e4)                  # s per sender transition = env step (thesis)
    entropy_floor: float = param(1e-6, ge=1e-30, le=1)    # nats; H is floored here in the reward log H(b) - log H(b')
    class_sampling: str = param("random", choices=("random", "seed"))  # "seed": true class = reset seed mod M
    # The truth's process noise is true_process_noise_scale × Q (every block: receiver attitude and position, sender);
    # the MHEKF always models Q. 1.0 (default): Table 2.1's Q is also the truth; the thesis' truth was a Gazebo
    # simulation whose disturbances are not given, so 0.1 or 0 test how much Fig 2.8 depends on that choice.
    true_process_noise_scale: float = param(1.0, ge=0, le=1e4)

    def check(self) -> None:
        if len(self.codebook_semi_axes) < 2:
            raise ValueError(f"codebook_semi_axes needs at least 2 classes, got {self.codebook_semi_axes}")
        if not self.lateral_actions or not self.yaw_actions_deg:
            raise ValueError("lateral_actions and yaw_actions_deg must not be empty")
        if self.num_actions > 10_000:
            raise ValueError(f"len(lateral_actions)={len(self.lateral_actions)} × len(yaw_actions_deg)="
                             f"{len(self.yaw_actions_deg)} = {self.num_actions} actions exceeds the limit 10000")

    @property
    def num_classes(self) -> int:
        """M, the number of codebook trajectories."""
        return len(self.codebook_semi_axes)

    @property
    def num_actions(self) -> int:
        """Size of the Discrete action space (35 by default)."""
        return len(self.lateral_actions) * len(self.yaw_actions_deg)

    @property
    def fx(self) -> float:
        """Horizontal focal length (px): (W/2) / tan(hfov/2)."""
        return (self.image_width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def fy(self) -> float:
        """Vertical focal length (px): (H/2) / tan(vfov/2)."""
        return (self.image_height / 2) / math.tan(math.radians(self.vfov_deg) / 2)

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy) = image centre (px)."""
        return self.image_width / 2, self.image_height / 2

    @property
    def measurement_noise_cov(self) -> np.ndarray:
        """R (px²), shape (2, 2)."""
        return np.diag(np.asarray(self.measurement_noise_var, dtype=np.float64))

    @property
    def process_noise_diag(self) -> np.ndarray:
        """Diagonal of Q = diag(Q_r, Q_t, Q_x) over s = (ω, t, x), shape (9,)."""
        return np.asarray(self.process_noise_attitude + self.process_noise_position + self.process_noise_sender,
                          dtype=np.float64)

    @property
    def true_process_noise_diag(self) -> np.ndarray:
        """Diagonal of the truth's process noise, ``true_process_noise_scale`` × Q, shape (9,)."""
        return self.true_process_noise_scale * self.process_noise_diag

    @property
    def prior_cov_diag(self) -> np.ndarray:
        """Diagonal of the MHEKF's initial covariance over s = (ω, t, x), shape (9,) (rad², m², m²)."""
        return np.repeat(np.array([self.prior_std_attitude, self.prior_std_position, self.prior_std_sender]) ** 2, 3)


# ----------------------------------------------------------------------------------------------
# Sender: codebook and waypoint transitions.
# ----------------------------------------------------------------------------------------------

def codebook_waypoints(params: MotionCommunicationParams) -> np.ndarray:
    """Waypoints of every class in the trajectory frame, shape (M, n, 3) (m); (3, 6, 3) by default.

    Waypoint j of class m is ``(a_x sin θ_j, 0, a_z cos θ_j)`` with ``θ_j = 2πj/n``: it starts at the top
    ``(0, 0, a_z)`` and goes next towards +x, i.e. to the right of a receiver at −y looking along +y:
    clockwise as that receiver sees it.
    """
    axes = np.asarray(params.codebook_semi_axes, dtype=np.float64)             # (M, 2)
    theta = 2 * np.pi * np.arange(params.waypoints_per_lap) / params.waypoints_per_lap
    x = axes[:, :1] * np.sin(theta)
    z = axes[:, 1:] * np.cos(theta)
    return np.stack([x, np.zeros_like(x), z], axis=-1)


def sender_step(x, k, m, params: MotionCommunicationParams, xp: Any = jnp):
    """Deterministic part of the sender's motion, ``f_k(x_k, m)`` of ``x_{k+1} = f_k(x_k, m) + v_k``.

    Choice: the next waypoint itself, ``w_m[(k + 1) mod n]``, independent of ``x_k`` (so the noise v_k does not
    accumulate over laps: the sender re-aims at its codebook every step).

    Args:
        x: (3,) sender position at step k (m); only its dtype is used.
        k: step index (int, may be traced); the sender is at (or near) waypoint ``k mod n``.
        m: class index (int, may be traced).
    Returns:
        (3,) the position of waypoint k + 1 of class m (m).
    """
    wp = xp.asarray(codebook_waypoints(params), dtype=xp.asarray(x).dtype)
    return wp[m, (k + 1) % params.waypoints_per_lap]


# ----------------------------------------------------------------------------------------------
# Receiver motion (eqs. 2.1–2.5) and actions.
# ----------------------------------------------------------------------------------------------

def receiver_step(r, u_trans, u_rot, xp: Any = jnp):
    """Receiver pose update: ``t⁺ = t + exp([ω]×) u_trans``, ``exp([ω⁺]×) = exp([ω]×) exp([u_rot]×)``.

    Args:
        r: (6,) pose (ω rad, t m).
        u_trans: (3,) translation in the body frame (m), applied with the attitude before the rotation.
        u_rot: (3,) angle-axis rotation in the body frame (rad).
    Returns:
        (6,) the next pose, ω⁺ with |ω⁺| ≤ π.
    """
    r = xp.asarray(r)
    R = so3_exp(r[:3], xp)
    t_next = r[3:] + R @ xp.asarray(u_trans, dtype=r.dtype)
    w_next = so3_log(R @ so3_exp(xp.asarray(u_rot, dtype=r.dtype), xp), xp)
    return xp.concatenate([w_next, t_next])


def action_to_controls(a, params: MotionCommunicationParams, xp: Any = jnp):
    """Discrete action -> body-frame controls.

    ``a = i_y · n_yaw + i_yaw`` (n_yaw = 7 by default, so a ∈ 0..34): ``u_trans = (0, lateral_actions[i_y], 0)``
    (m, along body y = left; positive moves left), ``u_rot = (0, 0, yaw_actions[i_yaw])`` (rad, about body z =
    up; positive turns left, counter-clockwise seen from above). ``a`` may be a traced int.

    Returns:
        (u_trans (3,), u_rot (3,)).
    """
    n_yaw = len(params.yaw_actions_deg)
    lat = xp.asarray(params.lateral_actions)
    yaw = xp.asarray(np.radians(params.yaw_actions_deg))
    zero = xp.zeros_like(lat[0])
    return (xp.stack([zero, lat[a // n_yaw], zero]),
            xp.stack([zero, zero, yaw[a % n_yaw]]))


# ----------------------------------------------------------------------------------------------
# Camera and initial pose.
# ----------------------------------------------------------------------------------------------

def project(r, p, params: MotionCommunicationParams, xp: Any = jnp):
    """Pinhole projection of a point p (3,) (trajectory frame, m), or points (..., 3), seen from the receiver pose
    r (6,).

    ``geometry.pinhole`` with ``R = exp([ω]×)``, ``camera_matrix`` and ``BODY_TO_CAMERA``: body coordinates
    ``p_b = Rᵀ (p − t)``, depth ``d = p_b[0]`` (forward); pixel ``u = cx − fx p_b[1] / d`` (body y is left,
    image u is right), ``v = cy − fy p_b[2] / d`` (image v is down).

    Returns:
        (pixel (2,) in px, visible bool): visible iff d > 0 and 0 ≤ u ≤ W, 0 ≤ v ≤ H. Behind the camera the
        pixel is finite but meaningless.
    """
    r = xp.asarray(r)
    pixel, d = pinhole(xp.asarray(p, dtype=r.dtype), so3_exp(r[:3], xp), r[3:], camera_matrix(params).tolist(),
                       BODY_TO_CAMERA, xp)
    u, v = pixel[..., 0], pixel[..., 1]
    visible = (d > 0) & (u >= 0) & (u <= params.image_width) & (v >= 0) & (v <= params.image_height)
    return pixel, visible


def initial_pose(rng: np.random.Generator, params: MotionCommunicationParams) -> np.ndarray:
    """Draw the receiver's true initial pose r (6,) (NumPy, float64): ``pose_from_unit_draws`` of two
    U[−1, 1] draws (azimuth first)."""
    return pose_from_unit_draws(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), params, np)


def pose_from_unit_draws(azimuth_unit, yaw_unit, params: MotionCommunicationParams, xp: Any = jnp):
    """The receiver's initial pose r (6,) from azimuth_unit, yaw_unit ∈ [−1, 1].

    Azimuth ψ = azimuth_unit · range, measured from the −y axis (the plane's normal on the receiver's side),
    positive towards +x: ``t = d (sin ψ, −cos ψ, 0)`` at the trajectory's height z = 0, d =
    ``initial_distance``. It faces the centre up to a yaw error e = yaw_unit · range (positive = turned left):
    ``ω = (0, 0, π/2 + ψ + e)``.
    """
    psi = azimuth_unit * math.radians(params.azimuth_range_deg)
    err = yaw_unit * math.radians(params.yaw_error_deg)
    d = params.initial_distance
    zero = 0.0 * psi
    return xp.stack([zero, zero, math.pi / 2 + psi + err, d * xp.sin(psi), -d * xp.cos(psi), zero])


def measurement_row(noisy_pixel, visible, params: MotionCommunicationParams, xp: Any = jnp):
    """One row (3,) of the raw observation: (u, v, 1) with the noisy pixel (2,) clipped to the image, or
    (0, 0, 0) where the sender is not ``visible``."""
    size = xp.asarray([params.image_width, params.image_height], dtype=noisy_pixel.dtype)
    row = xp.concatenate([xp.clip(noisy_pixel, 0.0, size), xp.ones_like(noisy_pixel[:1])])
    return xp.where(visible, row, 0.0 * row)


# ----------------------------------------------------------------------------------------------
# Joint state s = (ω, t, x) ∈ R⁹ (receiver attitude, receiver position, sender position).
# ----------------------------------------------------------------------------------------------

STATE_DIM = 9
BODY_TO_CAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""C of ``cagefree.geometry``: forward-left-up body axes -> camera axes (x right, y down, z forward)."""


def joint_step(s, a, k, m, params: MotionCommunicationParams, xp: Any = jnp):
    """Noiseless joint transition: the receiver applies action ``a`` (eqs. 2.1–2.5) while the sender of class
    ``m`` moves from waypoint ``k`` to ``k + 1``. s (9,), a and k ints (may be traced) -> s⁺ (9,)."""
    s = xp.asarray(s)
    u_trans, u_rot = action_to_controls(a, params, xp)
    return xp.concatenate([receiver_step(s[:6], u_trans, u_rot, xp), sender_step(s[6:], k, m, params, xp)])


def measure(s, params: MotionCommunicationParams, xp: Any = jnp):
    """h(s): the sender's pixel seen by the receiver, (pixel (2,) px, visible bool); see ``project``."""
    s = xp.asarray(s)
    return project(s[:6], s[6:], params, xp)


def joint_step_jacobian(s, a, k, m, params: MotionCommunicationParams, xp: Any = jnp):
    """∂ joint_step / ∂s at s (9,), shape (9, 9), in closed form (rows and columns ordered (ω, t, x)).

    ``∂ω⁺/∂ω = J_r⁻¹(ω⁺) exp([u_rot]×)ᵀ J_r(ω)`` and ``∂t⁺/∂ω = −R(ω) [u_trans]× J_r(ω)``, ``∂t⁺/∂t = I``; the
    receiver does not depend on x and the sender's step (a waypoint) on nothing, so the other blocks are zero.
    ``k`` and ``m`` are unused (kept for the signature of ``joint_step``)."""
    s = xp.asarray(s)
    u_trans, u_rot = action_to_controls(a, params, xp)
    u_trans, U = xp.asarray(u_trans, dtype=s.dtype), so3_exp(xp.asarray(u_rot, dtype=s.dtype), xp)
    R, Jr = so3_exp(s[:3], xp), so3_right_jacobian(s[:3], xp)
    w_next = so3_log(R @ U, xp)
    Z, I = xp.zeros((3, 3), dtype=s.dtype), xp.eye(3, dtype=s.dtype)
    return xp.block([[so3_right_jacobian_inv(w_next, xp) @ U.T @ Jr, Z, Z],
                     [-R @ hat(u_trans, xp) @ Jr, I, Z],
                     [Z, Z, Z]])


def measure_jacobian(s, params: MotionCommunicationParams, xp: Any = jnp):
    """∂ pixel / ∂s of ``measure`` at s (9,), shape (2, 9), in closed form.

    With p_b = Rᵀ(x − t): ``∂p_b/∂ω = [p_b]× J_r(ω)``, ``∂p_b/∂t = −Rᵀ``, ``∂p_b/∂x = Rᵀ``, then the pinhole's
    ``∂(u, v)/∂p_b``; like ``project`` the depth is clamped to ``MIN_DEPTH`` (with zero derivative) below it."""
    s = xp.asarray(s)
    R = so3_exp(s[:3], xp)
    pb = R.T @ (s[6:] - s[3:6])
    d = pb[0]
    tiny = xp.abs(d) < MIN_DEPTH
    d_safe = xp.where(tiny, MIN_DEPTH, d)
    fx, fy = params.fx, params.fy
    z = xp.zeros_like(d)
    dd = xp.where(tiny, 0.0, 1.0 / (d_safe * d_safe))
    dpix = xp.stack([xp.stack([fx * pb[1] * dd, -fx / d_safe, z]),
                     xp.stack([fy * pb[2] * dd, z, -fy / d_safe])])
    return dpix @ xp.concatenate([hat(pb, xp) @ so3_right_jacobian(s[:3], xp), -R.T, R.T], axis=1)


def true_step(params: MotionCommunicationParams, s, a, k, m, noise, pixel_noise):
    """The env's step in one compiled call (float32): s⁺ = ``joint_step`` + noise (9,), then its measurement.
    Returns (12,): s⁺ (9,), the pixel plus ``pixel_noise`` (2,) (unclipped), and visibility (1.0 or 0.0)."""
    s_next = joint_step(s, a, k, m, params) + noise
    pixel, visible = measure(s_next, params)
    return jnp.concatenate([s_next, pixel + pixel_noise, visible[None].astype(s_next.dtype)])


# ----------------------------------------------------------------------------------------------
# Belief initialisation (§2.4): per class, DLT then Levenberg–Marquardt on the first lap.
# ----------------------------------------------------------------------------------------------

def camera_matrix(params: MotionCommunicationParams) -> np.ndarray:
    """Pinhole intrinsics K (3, 3) of the receiver's camera."""
    return geometry.intrinsics(params.image_width, params.image_height, math.radians(params.hfov_deg),
                               math.radians(params.vfov_deg))


def nominal_pose(params: MotionCommunicationParams) -> np.ndarray:
    """The receiver pose at azimuth 0 facing the centre, (6,): the fallback start of the pose fit."""
    return np.array([0.0, 0.0, math.pi / 2, 0.0, -params.initial_distance, 0.0])


def fit_class_poses(pixels, visible, params: MotionCommunicationParams) -> tuple[np.ndarray, np.ndarray]:
    """Receiver pose per class from the first lap, seen from a stationary receiver (NumPy + SciPy).

    Args:
        pixels: (n, 2) measured pixels of waypoints 0 … n−1 (px); rows where ``visible`` is False are ignored.
        visible: (n,) bool.
    Returns:
        poses (M, 6) and residuals (M,): the sum of squared reprojection errors (px²). For each class the
        waypoints' DLT (a homography: the codebook is planar) starts ``scipy.optimize.least_squares``
        (Levenberg–Marquardt, at most 200 evaluations). With fewer than 4 visible points the fit starts from
        ``nominal_pose``; with fewer than 3 there is no fit: the nominal pose and residual 0 for every class.
    """
    pixels, seen = np.asarray(pixels, np.float64), np.asarray(visible, bool)
    K, waypoints = camera_matrix(params), codebook_waypoints(params)
    sigma = math.sqrt(float(np.mean(params.measurement_noise_var)))
    poses, residuals = [], []
    for points in waypoints:
        start = nominal_pose(params)
        if seen.sum() >= 4:
            try:
                start = geometry.dlt_pose(points[seen], pixels[seen], K, BODY_TO_CAMERA)
            except ValueError:  # degenerate view: keep the nominal start
                pass
        pose, residual = start, 0.0
        if seen.sum() >= 3:
            fitted, residual, _ = geometry.refine_pose(points[seen], pixels[seen], start, K, BODY_TO_CAMERA,
                                                       sigma=sigma)
            pose = fitted if np.all(np.isfinite(fitted)) and np.isfinite(residual) else start
            residual = residual if np.isfinite(residual) else 0.0
        poses.append(pose)
        residuals.append(residual)
    return np.asarray(poses), np.asarray(residuals)


_NUDGE = jnp.asarray([1e-4, 1e-4, 0.0, 0.0, 0.0, 0.0])
"""Added to the LM start of ``fit_class_poses_jax`` (rad of roll and pitch): with exact derivatives a level
camera's DLT start can sit on the saddle between the two tilted (planar-ambiguity) minima of a wrong class and
stay there; SciPy's forward differences push it off, and so does this."""


FIT_STEP_TOL = 1e-10
"""``fit_class_poses_jax`` in float64 stops once every class' LM step is below this (relative, see
``pose_fit.refine_pose``): converged to rounding, typically after 5–8 of the ``LM_ITERATIONS``."""


def fit_class_poses_jax(pixels, visible, params: MotionCommunicationParams,
                        iterations: int = pose_fit.LM_ITERATIONS) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``fit_class_poses`` in JAX (jit- and vmap-able, the dtype of ``pixels``), with the same rules: per
    class the planar DLT (``pose_fit.planar_pose``) starts a Levenberg–Marquardt fit of ``iterations``
    steps (``pose_fit.refine_pose``); the nominal start below 4 visible points or for a degenerate view; no
    fit (the nominal pose, residual 0) below 3. pixels (n, 2), visible (n,) bool -> poses (M, 6), residuals
    (M,) (px²). In float64 the fits stop at convergence (``FIT_STEP_TOL``), in float32 they take all
    ``iterations``."""
    pixels = jnp.asarray(pixels)
    seen = jnp.asarray(visible, bool)
    count = jnp.sum(seen)
    K, sigma = camera_matrix(params), math.sqrt(float(np.mean(params.measurement_noise_var)))
    nominal = jnp.asarray(nominal_pose(params), pixels.dtype)
    waypoints = codebook_waypoints(params)
    starts = []
    for points in waypoints:  # the DLT needs each class' points at trace time (its plane)
        start, ok = pose_fit.planar_pose(points, pixels, seen, K, BODY_TO_CAMERA)
        starts.append(jnp.where(ok, start, nominal))
    starts = jnp.stack(starts)

    step_tol = FIT_STEP_TOL if pixels.dtype == jnp.float64 else 0.0  # float32: all ``iterations``

    def refine(points, start):  # the M fits in one loop of batched iterations
        return pose_fit.refine_pose(points, pixels, seen, start + _NUDGE.astype(start.dtype), K, BODY_TO_CAMERA,
                                    sigma, iterations, step_tol)

    fitted, residuals = jax.vmap(refine)(jnp.asarray(waypoints, pixels.dtype), starts)
    good = jnp.all(jnp.isfinite(fitted), axis=1) & jnp.isfinite(residuals)
    fit = count >= 3
    return (jnp.where((fit & good)[:, None], fitted, starts),
            jnp.where(fit & jnp.isfinite(residuals), residuals, 0.0))


def belief_from_fit(poses, residuals, params: MotionCommunicationParams, xp: Any = jnp) -> MultiHypothesisBelief:
    """The MHEKF prior after the first lap from the per-class fit (poses (M, 6), residuals (M,) px²): per
    class the fitted pose with the sender at its last waypoint, covariance ``diag(prior_cov_diag)``, weights
    φ_0 ∝ exp(−residual / (2σ²)), σ = ``weight_sigma``; float32 (as the MHEKF runs)."""
    waypoints = xp.asarray(codebook_waypoints(params)[:, -1], poses.dtype)
    mean = xp.concatenate([poses, waypoints], axis=1).astype(np.float32)
    cov = np.broadcast_to(np.diag(params.prior_cov_diag), (params.num_classes, STATE_DIM, STATE_DIM))
    return init_belief(mean, xp.asarray(cov, np.float32), -residuals / (2 * params.weight_sigma ** 2))


def initial_belief(pixels, visible, params: MotionCommunicationParams) -> MultiHypothesisBelief:
    """The MHEKF prior after the first lap (``belief_from_fit`` of the SciPy ``fit_class_poses``)."""
    poses, residuals = fit_class_poses(pixels, visible, params)
    return belief_from_fit(poses, residuals, params, np)


# ----------------------------------------------------------------------------------------------
# MHEKF steps, the entropy reward (2.27) and the generative model (Algorithm 2.2), pure JAX.
# ----------------------------------------------------------------------------------------------

def belief_predict(belief: MultiHypothesisBelief, a, k, params: MotionCommunicationParams) -> MultiHypothesisBelief:
    """MHEKF prediction over one step: action ``a``, the sender moving from waypoint ``k`` under each class."""
    Q = jnp.diag(jnp.asarray(params.process_noise_diag, belief.mean.dtype))
    return mhekf_predict(belief, lambda s, u, m: joint_step(s, u[0], u[1], m, params), Q, (a, k),
                         jacobian=lambda s, u, m: joint_step_jacobian(s, u[0], u[1], m, params))


def belief_update(belief: MultiHypothesisBelief, pixel, visible, params: MotionCommunicationParams
                  ) -> MultiHypothesisBelief:
    """MHEKF measurement update with a pixel (2,); skipped (nothing changes) where ``visible`` is False."""
    R = jnp.asarray(params.measurement_noise_cov, belief.mean.dtype)
    return mhekf_update(belief, lambda s: measure(s, params)[0], R, pixel, visible,
                        jacobian=lambda s: measure_jacobian(s, params))


def entropy_reward(before: MultiHypothesisBelief, after: MultiHypothesisBelief,
                   params: MotionCommunicationParams):
    """(2.27): log H(b) − log H(b′), the entropies of the class distributions floored at ``entropy_floor``."""
    floor = params.entropy_floor
    return jnp.log(jnp.maximum(entropy(before), floor)) - jnp.log(jnp.maximum(entropy(after), floor))


def sample_measurement(predicted: MultiHypothesisBelief, z, params: MotionCommunicationParams):
    """A measurement drawn from the predicted mixture (Algorithm 2.2): a class m ~ φ, a state s ~ N(μ_m, Σ_m),
    the pixel h(s) + n clipped to the image, and its visibility. z (12,) ~ N(0, I): z[0] picks the class
    (through the normal CDF), z[1:10] the state, z[10:12] the pixel noise."""
    p = class_probabilities(predicted)
    m = jnp.minimum(jnp.sum(jnp.cumsum(p) < norm.cdf(z[0])), params.num_classes - 1)
    cov = predicted.cov[m]
    L = jnp.linalg.cholesky(cov)
    L = jnp.where(jnp.all(jnp.isfinite(L)), L, jnp.diag(jnp.sqrt(jnp.maximum(jnp.diagonal(cov), 0.0))))
    pixel, visible = measure(predicted.mean[m] + L @ z[1:1 + STATE_DIM], params)
    noise = jnp.sqrt(jnp.asarray(params.measurement_noise_var, pixel.dtype)) * z[1 + STATE_DIM:]
    return jnp.clip(pixel + noise, 0.0, jnp.array([params.image_width, params.image_height], pixel.dtype)), visible


def flatten_belief(belief: MultiHypothesisBelief, controlled_step) -> jnp.ndarray:
    """The belief env's observation (M (1 + 54) + 1,): class probabilities (M), each hypothesis' mean and
    covariance upper triangle (M × 54), then the number of controlled steps taken."""
    parts = [class_probabilities(belief), flatten(GaussianBelief(belief.mean, belief.cov)).ravel()]
    return jnp.concatenate(parts + [jnp.reshape(jnp.asarray(controlled_step, belief.mean.dtype), (1,))])


def class_probabilities_np(log_weights) -> np.ndarray:
    """p(class) (M,) from (unnormalised) log weights, in NumPy float64 (for envs, metrics and figures)."""
    log_weights = np.asarray(log_weights, np.float64)
    p = np.exp(log_weights - log_weights.max())
    return p / p.sum()


def belief_observation_size(params: MotionCommunicationParams) -> int:
    return params.num_classes * (1 + flat_size(STATE_DIM)) + 1


def waypoint_index(controlled_step, params: MotionCommunicationParams):
    """The sender's waypoint index after ``controlled_step`` controlled steps (the first lap ends at n − 1)."""
    n = params.waypoints_per_lap
    return (n - 1 + controlled_step) % n


@dataclass(frozen=True)
class MotionCommunicationModel:
    """The ``cagefree.protocols.BeliefTransitionModel`` MCTS-DPW and the sampled greedy plan on. The known
    part of the state is the sender's waypoint index k (an int); the belief is the MHEKF's
    ``MultiHypothesisBelief`` over (receiver pose, sender position) per class."""

    params: MotionCommunicationParams = field(default_factory=MotionCommunicationParams)

    @property
    def observation_noise_shape(self) -> tuple[int]:
        return (1 + STATE_DIM + 2,)

    def split_belief_observation(self, observation) -> tuple[np.ndarray, MultiHypothesisBelief, float]:
        """Belief-env observation -> (waypoint index k, belief (NumPy leaves), time in s)."""
        p = self.params
        obs = np.asarray(observation, np.float32)
        size = belief_observation_size(p)
        if obs.shape != (size,):
            raise ValueError(f"belief observation must have shape ({size},), got {obs.shape}")
        M = p.num_classes
        gaussian = unflatten(obs[M:-1].reshape(M, flat_size(STATE_DIM)), STATE_DIM)
        with np.errstate(divide="ignore"):
            log_weights = np.log(np.maximum(obs[:M], 0.0)).astype(np.float32)
        log_weights = np.maximum(log_weights, np.float32(-1e30))
        step = int(round(float(obs[-1])))
        belief = MultiHypothesisBelief(log_weights - np.log(np.sum(np.exp(log_weights))), gaussian.mean, gaussian.cov)
        return np.int32(waypoint_index(step, p)), belief, step * p.dt

    def belief_transition(self, k, belief: MultiHypothesisBelief, a, z):
        """Algorithm 2.2: predict under action ``a``, update with a measurement sampled from z (12,);
        returns (k + 1 mod n, belief′, the entropy reward (2.27))."""
        predicted = belief_predict(belief, a, k, self.params)
        pixel, visible = sample_measurement(predicted, z, self.params)
        nxt = belief_update(predicted, pixel, visible, self.params)
        return (k + 1) % self.params.waypoints_per_lap, nxt, entropy_reward(belief, nxt, self.params)


# ----------------------------------------------------------------------------------------------
# The belief env's filter.
# ----------------------------------------------------------------------------------------------

def _filter_step(model: MotionCommunicationModel, belief, a, k, pixel, visible, controlled_step):
    predicted = belief_predict(belief, a, k, model.params)
    nxt = belief_update(predicted, pixel, visible, model.params)
    return nxt, flatten_belief(nxt, controlled_step), entropy_reward(belief, nxt, model.params), entropy(nxt)


def _filter_initial(model: MotionCommunicationModel, belief):
    return flatten_belief(belief, 0), entropy(belief)


def _fit_initial(model: MotionCommunicationModel, pixels, visible):
    """``MotionCommunicationFilter.initial``'s compiled call (traced with float64 enabled): the float64 fit,
    then the float32 belief, flat observation and entropy as ``_filter_initial`` makes them."""
    poses, residuals = fit_class_poses_jax(jnp.asarray(pixels, jnp.float64), visible, model.params)
    belief = belief_from_fit(poses, residuals, model.params)
    belief = MultiHypothesisBelief(*(leaf.astype(jnp.float32) for leaf in belief))
    return (belief, *_filter_initial(model, belief))


def split_raw_observation(observation, params: MotionCommunicationParams, xp: Any = np):
    """Raw env observation (3n + 1,) -> (pixels (n, 2), visible (n,) bool, controlled steps taken int)."""
    n = params.waypoints_per_lap
    if xp is np:
        obs = np.asarray(observation, np.float64)
        if obs.shape != (3 * n + 1,):
            raise ValueError(f"observation must have shape ({3 * n + 1},), got {obs.shape}")
    else:
        obs = xp.asarray(observation)
    rows = obs[:-1].reshape(n, 3)
    step = int(round(float(obs[-1]))) if xp is np else xp.round(obs[-1]).astype(xp.int32)
    return rows[:, :2], rows[:, 2] > 0.5, step


def _functional_initial(model: MotionCommunicationModel, observation):
    pixels, visible, _ = split_raw_observation(observation, model.params, jnp)
    poses, residuals = fit_class_poses_jax(jnp.asarray(pixels, float), visible, model.params)
    belief = belief_from_fit(poses, residuals, model.params)
    flat, H = _filter_initial(model, belief)
    return belief, flat, {"entropy": H}


def _functional_step(model: MotionCommunicationModel, belief, action, observation):
    p = model.params
    pixels, visible, step = split_raw_observation(observation, p, jnp)
    k = waypoint_index(step - 1, p)  # the sender moved from waypoint k to k + 1 during this step
    nxt, flat, reward, H = _filter_step(model, belief, jnp.asarray(action, jnp.int32), k,
                                        pixels[-1].astype(jnp.float32), visible[-1], step)
    return nxt, flat, reward, {"entropy": H}


def estimation_errors(log_weights, mean, state, true_class, params: MotionCommunicationParams, xp: Any = jnp
                      ) -> dict[str, Any]:
    """The belief's errors against the truth: ``classification_error`` = 1 − P(true class), ``attitude_error``
    (rad) and ``position_error`` (÷ the initial distance) of the true class' hypothesis, ``is_success`` (the
    most probable class is true). log_weights (M,), mean (M, 9), state (9,) the true (ω, t, x)."""
    p = xp.exp(log_weights - xp.max(log_weights))
    p = p / xp.sum(p)
    estimate = mean[true_class]
    attitude = rotation_angle(so3_exp(state[:3], xp), so3_exp(estimate[:3], xp), xp)
    return {"classification_error": 1.0 - p[true_class], "attitude_error": attitude,
            "position_error": xp.linalg.norm(state[3:6] - estimate[3:6]) / params.initial_distance,
            "is_success": xp.argmax(p) == true_class}


@dataclass(frozen=True)
class MotionCommunicationFilter:
    """The ``cagefree.protocols.BeliefFilter`` of ``MotionCommunication-v0``: the MHEKF (Algorithm 2.1)
    initialised from the first lap (§2.4). Metric ``entropy`` (nats); ``evaluate`` adds the
    ``estimation_errors`` (``classification_error``, ``attitude_error``, ``position_error``, ``is_success``).

    ``functional_initial`` / ``functional_step`` / ``functional_evaluate`` are the pure JAX functions the
    functional belief env composes; ``step`` jits ``functional_step`` and ``evaluate`` runs
    ``estimation_errors`` in NumPy float64. ``initial`` fits the first lap with ``fit_class_poses_jax`` in
    float64, ``functional_initial`` with the same function in the default float (float32); both then build
    the belief with ``belief_from_fit``. The JAX fit agrees with the SciPy ``fit_class_poses`` (the oracle,
    kept for tests) to the solvers' tolerance except where a wrong class' fit has two local minima (the planar
    pose ambiguity) and the solvers' paths pick different ones (the JAX fit then has the lower residual)."""

    model: MotionCommunicationModel
    costly_initial: ClassVar[bool] = True  # the first-lap fit: ~10 steps' work (functional.batch)

    @property
    def observation_low(self) -> np.ndarray:
        p = self.model.params
        low = np.full(belief_observation_size(p), -np.inf, np.float32)
        low[:p.num_classes] = 0.0
        low[-1] = 0.0
        return low

    @property
    def observation_high(self) -> np.ndarray:
        p = self.model.params
        high = np.full(belief_observation_size(p), np.inf, np.float32)
        high[:p.num_classes] = 1.0
        high[-1] = p.max_steps
        return high

    # -- pure JAX (the functional belief env) ----------------------------------------------------
    def functional_initial(self, observation):
        """Raw observation after the first lap (3n + 1,) -> (belief, flat (M·55 + 1,), {"entropy"})."""
        return _functional_initial(self.model, observation)

    def functional_step(self, belief, action, observation):
        """(belief, action int, raw observation) -> (belief′, flat, reward log H(b) − log H(b′), {"entropy"})."""
        return _functional_step(self.model, belief, action, observation)

    def functional_evaluate(self, belief, info) -> dict[str, jnp.ndarray]:
        """``estimation_errors`` against ``info["state"]`` and ``info["true_class"]`` (arrays)."""
        return estimation_errors(belief.log_weights, belief.mean, jnp.asarray(info["state"], belief.mean.dtype),
                                 info["true_class"], self.model.params)

    # -- what BeliefWrapper calls ----------------------------------------------------------------
    def initial(self, observation):
        """The first-lap fit in JAX float64 (``fit_class_poses_jax``; it reproduces the SciPy
        ``fit_class_poses`` to 1e-6, tests/test_motion_communication_fit.py), the float32 belief, its flat
        observation and entropy: one compiled call, ~1 ms (SciPy's fit took 30-60 ms)."""
        pixels, visible, _ = split_raw_observation(observation, self.model.params)
        with jax.enable_x64(True):
            belief, flat, H = jax.device_get(shared_jit(_fit_initial, self.model)(pixels, visible))
        return belief, flat, {"entropy": float(H)}

    def step(self, belief, action, observation):
        split_raw_observation(observation, self.model.params)  # checks the shape
        nxt, flat, reward, metrics = shared_jit(_functional_step, self.model)(
            belief, np.int32(action), np.asarray(observation, np.float32))
        return nxt, np.asarray(flat), float(reward), {"entropy": float(metrics["entropy"])}

    def evaluate(self, belief, info) -> dict[str, float]:
        errors = estimation_errors(np.asarray(belief.log_weights, np.float64), np.asarray(belief.mean, np.float64),
                                   np.asarray(info["state"], np.float64), int(info["true_class"]),
                                   self.model.params, np)
        return {**{k: float(v) for k, v in errors.items() if k != "is_success"},
                "is_success": bool(errors["is_success"])}


def make_filter(model: MotionCommunicationModel) -> MotionCommunicationFilter:
    """The filter ``BeliefWrapper`` uses for this scenario (named in the belief id's registration)."""
    return MotionCommunicationFilter(model)
