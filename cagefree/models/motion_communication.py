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
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np

from cagefree.config import Validated, param


@dataclass(frozen=True)
class MotionCommunicationParams(Validated):
    """Scenario settings; defaults are the thesis' values (Table 2.1, 2.6.1) or the spec's *chosen* ones."""

    codebook_semi_axes: tuple[tuple[float, float], ...] = param(
        ((1.0, 1.0), (0.7, 1.0), (0.5, 1.0)), gt=0)      # m, (a_x, a_z) per class
    waypoints_per_lap: int = param(6, ge=3)               # waypoints per ellipse = sender steps per lap
    controlled_steps: int = param(30, ge=1)               # receiver actions after the first (stationary) lap
    image_width: int = param(640, ge=1)                   # px
    image_height: int = param(480, ge=1)                  # px
    hfov_deg: float = param(80.1, gt=0, lt=180)           # horizontal field of view
    vfov_deg: float = param(64.5, gt=0, lt=180)           # vertical field of view
    measurement_noise_var: tuple[float, float] = param((10.0, 10.0), gt=0)      # px², R = diag
    process_noise_attitude: tuple[float, float, float] = param((1e-3, 1e-3, 1e-2), gt=0)  # Q_r, rad²
    process_noise_position: tuple[float, float, float] = param((5e-2, 5e-2, 1e-3), gt=0)  # Q_t, m²
    process_noise_sender: tuple[float, float, float] = param((1e-4, 1e-3, 1e-3), gt=0)    # Q_x, m²
    initial_distance: float = param(4.2, gt=0)            # m, receiver to trajectory centre
    azimuth_range_deg: float = param(60.0, ge=0, lt=90)   # ψ ~ U[-range, range]
    yaw_error_deg: float = param(10.0, ge=0, le=90)       # yaw error ~ U[-range, range]
    prior_std_attitude: float = param(0.05, gt=0)         # rad, per axis of ω
    prior_std_position: float = param(0.3, gt=0)          # m, per axis of t
    prior_std_sender: float = param(0.1, gt=0)            # m, per axis of x
    weight_sigma: float = param(100.0, gt=0)              # σ of φ_0 ∝ exp(-residual / (2σ²))
    lateral_actions: tuple[float, ...] = param((-1.0, -0.5, 0.0, 0.5, 1.0))          # m, along body y (left)
    yaw_actions_deg: tuple[float, ...] = param((-45.0, -25.0, -10.0, 0.0, 10.0, 25.0, 45.0))  # about body z

    def check(self) -> None:
        if len(self.codebook_semi_axes) < 2:
            raise ValueError(f"codebook_semi_axes needs at least 2 classes, got {self.codebook_semi_axes}")
        if not self.lateral_actions or not self.yaw_actions_deg:
            raise ValueError("lateral_actions and yaw_actions_deg must not be empty")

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
# SO(3) in angle-axis form.
# ----------------------------------------------------------------------------------------------

_SMALL2 = 1e-8   # θ² below which Taylor series replace sin θ / θ and (1 - cos θ) / θ²


def hat(w, xp: Any = jnp):
    """Skew-symmetric matrix [w]× of w (3,), shape (3, 3), with [w]× v = w × v."""
    w = xp.asarray(w)
    z = xp.zeros_like(w[0])
    return xp.stack([xp.stack([z, -w[2], w[1]]),
                     xp.stack([w[2], z, -w[0]]),
                     xp.stack([-w[1], w[0], z])])


def vee(S, xp: Any = jnp):
    """Axial vector of the skew part (S − Sᵀ)/2 of S (3, 3), shape (3,); the inverse of ``hat``."""
    return 0.5 * xp.stack([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def so3_exp(w, xp: Any = jnp):
    """Rodrigues' formula: angle-axis w (3,) (rad) -> rotation matrix (3, 3); safe (and smooth) at w = 0."""
    w = xp.asarray(w)
    th2 = xp.sum(w * w)
    small = th2 < _SMALL2
    th = xp.sqrt(xp.where(small, 1.0, th2))
    a = xp.where(small, 1.0 - th2 / 6.0, xp.sin(th) / th)
    b = xp.where(small, 0.5 - th2 / 24.0, (1.0 - xp.cos(th)) / xp.where(small, 1.0, th2))
    K = hat(w, xp)
    return xp.eye(3, dtype=K.dtype) + a * K + b * (K @ K)


def so3_log(R, xp: Any = jnp):
    """Rotation matrix (3, 3) -> angle-axis w (3,) with |w| = θ ∈ [0, π] (rad).

    Three regimes, chosen with ``where`` (jit-able): θ ≈ 0 (Taylor series of θ / sin θ), generic
    (``θ / sin θ · vee(R)``), and θ near π (the axis from the symmetric part
    ``(R + Rᵀ)/2 − cos θ I = (1 − cos θ) n nᵀ``, its sign from ``vee(R) = sin θ n``), with
    θ = atan2(sin θ, cos θ) (accurate at both ends, unlike arccos of the trace). At θ = π exactly
    either of ±π n may come back (both are the same rotation).
    """
    R = xp.asarray(R)
    c = (xp.trace(R) - 1.0) / 2.0                    # = cos θ
    v = vee(R, xp)                                   # = sin θ · n
    vv = xp.sum(v * v)
    s = xp.where(vv > 0, xp.sqrt(xp.where(vv > 0, vv, 1.0)), 0.0)   # = sin θ ≥ 0
    th = xp.arctan2(s, c)                            # well conditioned at 0 and π, unlike arccos
    small = th < 1e-4
    scale = xp.where(small, 1.0 + th * th / 6.0, th / xp.where(small, 1.0, s))
    w_generic = scale * v
    # near π: axis from the symmetric part, column of the largest diagonal entry
    S = 0.5 * (R + R.T) - c * xp.eye(3, dtype=R.dtype)   # (1 - c) n nᵀ
    k = xp.argmax(xp.stack([S[0, 0], S[1, 1], S[2, 2]]))
    col = S[:, k]
    n = col / xp.sqrt(xp.maximum(xp.sum(col * col), 1e-30))
    n = xp.where(xp.sum(n * v) < 0, -n, n)
    near_pi = th > 2.5                               # sin θ < 0.6: the generic formula loses accuracy
    return xp.where(near_pi, th * n, w_generic)


def rotation_angle(R1, R2, xp: Any = jnp):
    """Geodesic distance between two rotations (3, 3): the angle of R1ᵀ R2 (rad, in [0, π])."""
    R = xp.asarray(R1).T @ xp.asarray(R2)
    v = vee(R, xp)
    return xp.arctan2(xp.sqrt(xp.sum(v * v)), (xp.trace(R) - 1.0) / 2.0)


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
    """Pinhole projection of a point p (3,) (trajectory frame, m) seen from the receiver pose r (6,).

    Body coordinates ``p_b = Rᵀ (p − t)``, depth ``d = p_b[0]`` (forward); pixel
    ``u = cx − fx p_b[1] / d`` (body y is left, image u is right), ``v = cy − fy p_b[2] / d`` (image v is down).

    Returns:
        (pixel (2,) in px, visible bool): visible iff d > 0 and 0 ≤ u ≤ W, 0 ≤ v ≤ H. Behind the camera the
        pixel is finite but meaningless.
    """
    r = xp.asarray(r)
    R = so3_exp(r[:3], xp)
    pb = R.T @ (xp.asarray(p, dtype=r.dtype) - r[3:])
    d = pb[0]
    d_safe = xp.where(xp.abs(d) < 1e-9, 1e-9, d)
    cx, cy = params.principal_point
    u = cx - params.fx * pb[1] / d_safe
    v = cy - params.fy * pb[2] / d_safe
    visible = (d > 0) & (u >= 0) & (u <= params.image_width) & (v >= 0) & (v <= params.image_height)
    return xp.stack([u, v]), visible


def initial_pose(rng: np.random.Generator, params: MotionCommunicationParams) -> np.ndarray:
    """Draw the receiver's true initial pose r (6,) (NumPy, float64).

    Azimuth ψ ~ U[−range, range] measured from the −y axis (the plane's normal on the receiver's side), positive
    towards +x: ``t = d (sin ψ, −cos ψ, 0)`` at the trajectory's height z = 0, d = ``initial_distance``. It faces
    the centre up to a yaw error e ~ U[−range, range] (positive = turned left): ``ω = (0, 0, π/2 + ψ + e)``.
    """
    psi = rng.uniform(-1.0, 1.0) * math.radians(params.azimuth_range_deg)
    err = rng.uniform(-1.0, 1.0) * math.radians(params.yaw_error_deg)
    d = params.initial_distance
    return np.array([0.0, 0.0, math.pi / 2 + psi + err, d * math.sin(psi), -d * math.cos(psi), 0.0])
