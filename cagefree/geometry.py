"""Geometry shared by the models, filters, envs and reports: covariance ellipses, SO(3) in angle-axis form,
and the pinhole camera with pose estimation from known 3-D points.

``pinhole`` is the one pinhole projection (any array namespace ``xp``, jit-able with ``jax.numpy``); the camera
pose functions (``project``, ``dlt_pose``, ``planar_pose``, ``refine_pose``) validate their inputs and use
NumPy + SciPy.

Conventions (all lengths in metres, angles in radians, pixels in continuous image coordinates):

* A pose is ``(omega, t)`` packed as a ``(6,)`` array: ``omega`` is the angle-axis vector of the body-to-world
  rotation ``R_wb = exp([omega]x)``, ``t`` the position of the camera centre in the world frame.
* A world point ``p`` has body coordinates ``R_wb.T @ (p - t)`` and camera coordinates
  ``x_c = C @ R_wb.T @ (p - t)``, where the camera frame is x right, y down, z forward (optical axis) and
  ``C`` is a fixed ``(3, 3)`` rotation from body to camera coordinates. ``C = I`` (the default) means the body
  frame *is* the camera frame; a body frame with x forward, y left, z up has
  ``C = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]``.
* Pixels ``u = K @ x_c / x_c[2]`` (first two entries), with ``K`` from ``intrinsics``: the principal point at
  the image centre ``(width / 2, height / 2)`` and no skew.

``dlt_pose`` gives a linear estimate (switching to ``planar_pose`` when the points are (nearly) coplanar);
``refine_pose`` then minimises the reprojection error with ``scipy.optimize.least_squares``.
"""
from __future__ import annotations

import math
from typing import Any

import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

CHI2_2DOF_99 = -2.0 * math.log(1.0 - 0.99)  # 9.21: 99% quantile of the chi-square distribution with 2 dof


def covariance_ellipse(mean: np.ndarray, cov: np.ndarray, chi2: float, n_points: int = 50) -> np.ndarray:
    """Points (n_points, 2) on the ellipse {x: (x − mean)ᵀ cov⁻¹ (x − mean) = chi2} (``CHI2_2DOF_99``: the
    99% region of a Gaussian)."""
    ev, V = np.linalg.eigh(np.asarray(cov, dtype=float))
    angles = np.linspace(0, 2 * np.pi, n_points)
    circle = np.stack([np.cos(angles), np.sin(angles)])
    return (np.asarray(mean, dtype=float)[:, None] + V @ (np.sqrt(np.maximum(ev, 0) * chi2)[:, None] * circle)).T


# ----------------------------------------------------------------------------------------------
# SO(3) in angle-axis form.
# ----------------------------------------------------------------------------------------------

_SMALL2 = 1e-8   # θ² below which Taylor series replace sin θ / θ and (1 - cos θ) / θ²


def hat(w, xp: Any = jnp):
    """Skew-symmetric matrix [w]× of w (3,), shape (3, 3), with [w]× v = w × v."""
    w = xp.asarray(w)
    z = xp.zeros_like(w[0])
    return xp.asarray([[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]])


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
    diagonal = xp.stack([S[0, 0], S[1, 1], S[2, 2]])
    col = S @ (xp.arange(3) == xp.argmax(diagonal)).astype(S.dtype)   # S[:, argmax]: a gather-free column pick
    n = col / xp.sqrt(xp.maximum(xp.sum(col * col), 1e-30))
    n = xp.where(xp.sum(n * v) < 0, -n, n)
    near_pi = th > 2.5                               # sin θ < 0.6: the generic formula loses accuracy
    return xp.where(near_pi, th * n, w_generic)


def _angle(w, xp: Any):
    """(θ², small, θ) of w (3,) exactly as ``so3_exp`` computes them (so that jit shares them), θ = 1 where
    θ² < ``_SMALL2``."""
    th2 = xp.sum(w * w)
    small = th2 < _SMALL2
    return th2, small, xp.sqrt(xp.where(small, 1.0, th2))


def _hat_squared(w, th2, xp: Any):
    """[w]×² = w wᵀ − |w|² I (3, 3), without a matrix product."""
    return w[:, None] * w[None, :] - th2 * xp.eye(3, dtype=w.dtype)


def so3_right_jacobian(w, xp: Any = jnp):
    """Right Jacobian of SO(3) at w (3,), shape (3, 3): exp([w + δ]×) ≈ exp([w]×) exp([J_r(w) δ]×).

    ``J_r = I − (1 − cos θ)/θ² [w]× + (θ − sin θ)/θ³ [w]×²`` (Sola et al., "A micro Lie theory", 2018),
    with (1 − cos θ)/θ² = ½ (sin(θ/2) / (θ/2))² (no cancellation); Taylor series near θ = 0 (jit-able, finite
    derivatives)."""
    w = xp.asarray(w)
    th2, small, th = _angle(w, xp)
    half = 0.5 * th
    a = xp.where(small, 0.5 - th2 / 24.0, 0.5 * (xp.sin(half) / half) ** 2)
    b = xp.where(small, 1.0 / 6.0 - th2 / 120.0, (th - xp.sin(th)) / (th * th * th))
    return xp.eye(3, dtype=w.dtype) - a * hat(w, xp) + b * _hat_squared(w, th2, xp)


def so3_right_jacobian_inv(w, xp: Any = jnp):
    """Inverse right Jacobian of SO(3) at w (3,) with |w| < 2π, shape (3, 3): log(exp([w]×) exp([ε]×)) ≈
    w + J_r⁻¹(w) ε.  ``J_r⁻¹ = I + ½ [w]× + (1/θ² − cos(θ/2) / (2θ sin(θ/2))) [w]×²`` (Sola et al.
    2018); Taylor series near θ = 0."""
    w = xp.asarray(w)
    th2, small, th = _angle(w, xp)
    half = 0.5 * th
    c = xp.where(small, 1.0 / 12.0 + th2 / 720.0, 1.0 / (th * th) - xp.cos(half) / (2.0 * th * xp.sin(half)))
    return xp.eye(3, dtype=w.dtype) + 0.5 * hat(w, xp) + c * _hat_squared(w, th2, xp)


def rotation_angle(R1, R2, xp: Any = jnp):
    """Geodesic distance between two rotations (3, 3): the angle of R1ᵀ R2 (rad, in [0, π])."""
    R = xp.asarray(R1).T @ xp.asarray(R2)
    v = vee(R, xp)
    return xp.arctan2(xp.sqrt(xp.sum(v * v)), (xp.trace(R) - 1.0) / 2.0)


# ----------------------------------------------------------------------------------------------
# Pinhole camera and camera pose.
# ----------------------------------------------------------------------------------------------

MIN_DEPTH = 1e-9
"""m: ``pinhole`` divides by a depth of at least this magnitude (finite pixels for a point at the camera)."""
PLANAR_TOL = 1e-3
"""Points count as coplanar when the third singular value of their centred ``(N, 3)`` coordinates is below
``PLANAR_TOL`` times the first (a plane thickness of about 0.1 % of the points' extent)."""


# -- validation ---------------------------------------------------------------------------------------
def _array(name: str, value, shape: tuple) -> np.ndarray:
    """``value`` as a finite float array matching ``shape`` (``None`` entries are free)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got non-finite values")
    return arr


def _camera(K, C) -> tuple[np.ndarray, np.ndarray]:
    K = _array("K", K, (3, 3))
    if not (np.allclose(K[2], [0.0, 0.0, 1.0]) and K[1, 0] == 0.0 and K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K must be upper triangular with K[2] = (0, 0, 1) and positive focal lengths, got {K}")
    C = np.eye(3) if C is None else _array("C", C, (3, 3))
    if not (np.allclose(C @ C.T, np.eye(3), atol=1e-9) and np.linalg.det(C) > 0):
        raise ValueError(f"C must be a rotation matrix (orthonormal, det +1), got {C}")
    return K, C


def _correspondences(points, pixels, minimum: int) -> tuple[np.ndarray, np.ndarray]:
    points = _array("points", points, (None, 3))
    pixels = _array("pixels", pixels, (None, 2))
    if len(points) != len(pixels):
        raise ValueError(f"points and pixels must have the same length, got N = {len(points)} and {len(pixels)}")
    if len(points) < minimum:
        raise ValueError(f"need at least {minimum} points, got N = {len(points)}")
    return points, pixels


# -- camera model -------------------------------------------------------------------------------------
def intrinsics(width: float, height: float, hfov: float, vfov: float) -> np.ndarray:
    """``(3, 3)`` pinhole intrinsics for an image of ``width`` x ``height`` px with full horizontal and vertical
    fields of view ``hfov``, ``vfov`` (rad, in (0, pi)): ``fx = width / (2 tan(hfov / 2))``, likewise ``fy``,
    principal point ``(width / 2, height / 2)``, no skew."""
    values = np.array([width, height, hfov, vfov], dtype=float)
    if not np.all(np.isfinite(values)) or width <= 0 or height <= 0:
        raise ValueError(f"width and height must be finite and positive, got {width}, {height}")
    if not (0 < hfov < np.pi and 0 < vfov < np.pi):
        raise ValueError(f"hfov and vfov must lie in (0, pi) rad, got {hfov}, {vfov}")
    fx, fy = width / (2 * np.tan(hfov / 2)), height / (2 * np.tan(vfov / 2))
    return np.array([[fx, 0.0, width / 2], [0.0, fy, height / 2], [0.0, 0.0, 1.0]])


def _body_from_world(pose) -> tuple[np.ndarray, np.ndarray]:
    """``(6,)`` pose -> ``(R_bw (3, 3), t (3,))`` with body coordinates ``R_bw @ (p - t)``."""
    pose = _array("pose", pose, (6,))
    return Rotation.from_rotvec(pose[:3]).as_matrix().T, pose[3:]


def _pose_from_extrinsics(R_cw: np.ndarray, t_c: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Camera extrinsics ``x_c = R_cw @ p + t_c`` -> ``(6,)`` pose: ``R_wb = R_cw.T @ C``, ``t = -R_cw.T t_c``."""
    R_wb = R_cw.T @ C
    return np.concatenate([Rotation.from_matrix(R_wb).as_rotvec(), -R_cw.T @ t_c])


def pinhole(points, R, t, K, C, xp: Any = jnp):
    """Pinhole projection of world points (..., 3) (m) by a camera whose body has rotation R (3, 3) (body to
    world) and origin t (3,) (m): body coordinates ``p_b = Rᵀ(p − t)``, camera coordinates ``x_c = C p_b``
    (C (3, 3) body to camera, camera axes x right, y down, z forward), depth ``d = x_c[2]`` and pixels
    ``u = K[0,2] + (K[0,0] x_c[0] + K[0,1] x_c[1]) / d``, ``v = K[1,2] + K[1,1] x_c[1] / d``, with |d| raised to
    ``MIN_DEPTH`` where it is smaller. K (3, 3) upper triangular, an array or nested lists (Python floats keep
    the points' dtype under jit).

    Returns:
        (pixels (..., 2) px, depth (...,) m). At or behind the camera (depth <= 0) the pixels are finite but
        meaningless.
    """
    points = xp.asarray(points)
    x_c = ((points - t) @ R) @ xp.asarray(C, dtype=points.dtype).T
    d = x_c[..., 2]
    d_safe = xp.where(xp.abs(d) < MIN_DEPTH, MIN_DEPTH, d)
    u = K[0][2] + K[0][0] * x_c[..., 0] / d_safe + K[0][1] * x_c[..., 1] / d_safe
    v = K[1][2] + K[1][1] * x_c[..., 1] / d_safe
    return xp.stack([u, v], axis=-1), d


def project(points, pose, K, C=None) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection (``pinhole``) with validated inputs.

    points: ``(N, 3)`` world points (m); pose: ``(6,)`` (rad, m), see the module docstring; K: ``(3, 3)``;
    C: ``(3, 3)`` body-to-camera rotation (default identity).
    Returns ``pixels (N, 2)`` (px) and ``in_front (N,)`` bool (depth ``x_c[2] > 0``). Points at or behind the
    camera plane still get (meaningless) pixels, so check ``in_front``.
    """
    points = _array("points", points, (None, 3))
    K, C = _camera(K, C)
    R_bw, t = _body_from_world(pose)
    pixels, depth = pinhole(points, R_bw.T, t, K, C, np)
    return pixels, depth > 0


# -- linear estimates ---------------------------------------------------------------------------------
def _normaliser(x: np.ndarray) -> np.ndarray:
    """Hartley similarity ``(d+1, d+1)`` moving ``x (N, d)`` to zero mean and mean distance sqrt(d)."""
    d = x.shape[1]
    centre = x.mean(axis=0)
    scale = np.sqrt(d) / max(np.mean(np.linalg.norm(x - centre, axis=1)), 1e-300)
    T = np.eye(d + 1)
    T[:d, :d] *= scale
    T[:d, d] = -scale * centre
    return T


def _homogeneous(x: np.ndarray) -> np.ndarray:
    return np.hstack([x, np.ones((len(x), 1))])


def _normalised_image(pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(N, 2)`` pixels -> ``(N, 2)`` normalised image coordinates ``(x_c / z_c, y_c / z_c)``."""
    return np.linalg.solve(K, _homogeneous(pixels).T).T[:, :2]


def _normalised_dlt(src: np.ndarray, m: np.ndarray) -> np.ndarray:
    """The (3, d + 1) matrix M with (m, 1) ~ M (src, 1) for source points src (N, d) and normalised image
    points m (N, 2): Hartley-normalised DLT (null vector of the stacked cross-product rows), its sign chosen
    so that most points lie in front (positive third row)."""
    Ts, Tm = _normaliser(src), _normaliser(m)
    X = _homogeneous(src) @ Ts.T
    x = _homogeneous(m) @ Tm.T
    w = X.shape[1]
    A = np.zeros((2 * len(X), 3 * w))
    A[0::2, 0:w], A[0::2, 2 * w:] = X, -x[:, :1] * X
    A[1::2, w:2 * w], A[1::2, 2 * w:] = X, -x[:, 1:2] * X
    M = np.linalg.solve(Tm, np.linalg.svd(A)[2][-1].reshape(3, w) @ Ts)
    return -M if np.sum(_homogeneous(src) @ M[2] > 0) < len(src) / 2 else M


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation (det +1) nearest ``M (3, 3)`` in the Frobenius norm."""
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def _singular_values(points: np.ndarray) -> np.ndarray:
    return np.linalg.svd(points - points.mean(axis=0), compute_uv=False)


def is_planar(points, tol: float = PLANAR_TOL) -> bool:
    """Whether ``points (N, 3)`` are coplanar to relative tolerance ``tol`` (see ``PLANAR_TOL``)."""
    s = _singular_values(_array("points", points, (None, 3)))
    return bool(s[2] <= tol * s[0])


def _check_spread(points: np.ndarray) -> np.ndarray:
    s = _singular_values(points)
    if s[0] <= 0 or s[1] <= PLANAR_TOL * s[0]:
        raise ValueError(f"the N = {len(points)} points are (nearly) collinear or coincident: "
                         f"singular values {s}; a pose needs points spanning a plane at least")
    return s


def dlt_pose(points, pixels, K, C=None, planar_tol: float = PLANAR_TOL) -> np.ndarray:
    """Direct Linear Transformation pose estimate.

    points: ``(N, 3)`` world points (m), pixels: ``(N, 2)`` their images (px), K: ``(3, 3)``, C: ``(3, 3)``.
    Returns the ``(6,)`` pose. Pixels are mapped to normalised image coordinates with ``K``, both point sets are
    Hartley-normalised, the ``(3, 4)`` matrix ``[R_cw | t_c]`` (up to scale) is the right singular vector of
    the ``(2N, 12)`` DLT system, its sign is chosen so that most points lie in front of the camera, and its
    left ``(3, 3)`` block is replaced by the nearest rotation (det +1), the mean singular value fixing the scale.
    Needs N >= 6 points not coplanar; when the points are coplanar (third singular value of the centred points
    below ``planar_tol`` times the first) it returns ``planar_pose`` instead, which needs N >= 4.
    Raises ValueError for too few points, collinear points, or bad shapes and values.
    """
    points, pixels = _correspondences(points, pixels, 4)
    K, C = _camera(K, C)
    s = _check_spread(points)
    if s[2] <= planar_tol * s[0]:
        return planar_pose(points, pixels, K, C)
    if len(points) < 6:
        raise ValueError(f"the DLT needs at least 6 non-coplanar points, got N = {len(points)}")
    P = _normalised_dlt(points, _normalised_image(pixels, K))
    R_cw = _nearest_rotation(P[:, :3])
    scale = np.mean(np.linalg.svd(P[:, :3], compute_uv=False))
    return _pose_from_extrinsics(R_cw, P[:, 3] / scale, C)


def planar_pose(points, pixels, K, C=None) -> np.ndarray:
    """Pose from N >= 4 coplanar points by a homography.

    points: ``(N, 3)`` world points (m) on one plane, pixels: ``(N, 2)`` (px), K: ``(3, 3)``, C: ``(3, 3)``.
    The plane is the points' best-fit plane (centroid ``c``, in-plane axes ``e1``, ``e2`` from the SVD, normal
    ``n = e1 x e2``); each point gets plane coordinates ``q = ((p - c) . e1, (p - c) . e2)``. The normalised
    image coordinates satisfy ``m ~ H (q, 1)`` with ``H ~ [R_cw e1, R_cw e2, R_cw c + t_c]``; ``H`` is found
    by the Hartley-normalised homography DLT, its sign chosen so that most points lie in front of the camera,
    scaled by the mean norm of its first two columns, and ``[h1, h2, h1 x h2]`` projected onto the nearest
    rotation. Off-plane components of the points are ignored. Returns the ``(6,)`` pose.
    """
    points, pixels = _correspondences(points, pixels, 4)
    K, C = _camera(K, C)
    _check_spread(points)
    centre = points.mean(axis=0)
    Vt = np.linalg.svd(points - centre)[2]
    B = np.stack([Vt[0], Vt[1], np.cross(Vt[0], Vt[1])], axis=1)  # (3, 3) plane axes e1, e2, n as columns
    q = (points - centre) @ B[:, :2]
    H = _normalised_dlt(q, _normalised_image(pixels, K))
    H = H / (0.5 * (np.linalg.norm(H[:, 0]) + np.linalg.norm(H[:, 1])))
    R_plane = _nearest_rotation(np.stack([H[:, 0], H[:, 1], np.cross(H[:, 0], H[:, 1])], axis=1))
    R_cw = R_plane @ B.T
    return _pose_from_extrinsics(R_cw, H[:, 2] - R_cw @ centre, C)


# -- refinement ---------------------------------------------------------------------------------------
def refine_pose(points, pixels, pose0, K, C=None, sigma: float = 1.0,
                max_nfev: int = 200) -> tuple[np.ndarray, float, bool]:
    """Levenberg–Marquardt refinement of a pose on the reprojection error.

    points: ``(N, 3)`` (m), pixels: ``(N, 2)`` (px), pose0: ``(6,)`` start, K: ``(3, 3)``, C: ``(3, 3)``,
    sigma: pixel noise standard deviation (px) dividing the residuals, max_nfev: bound on function evaluations.
    Minimises ``sum ||project(p_i) - u_i||^2 / sigma^2`` with ``scipy.optimize.least_squares(method="lm")``
    (N >= 3). Returns ``(pose (6,), residual, success)``: ``residual`` is the sum of squared pixel residuals
    (px^2, not divided by sigma^2), ``success`` that the solver converged to a finite pose with every point in
    front of the camera. The angle-axis part is wrapped to norm <= pi.
    """
    points, pixels = _correspondences(points, pixels, 3)
    pose0 = _array("pose0", pose0, (6,))
    K, C = _camera(K, C)
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be finite and positive, got {sigma}")
    if int(max_nfev) < 1:
        raise ValueError(f"max_nfev must be a positive integer, got {max_nfev}")

    def residuals(pose: np.ndarray) -> np.ndarray:
        return ((project(points, pose, K, C)[0] - pixels) / sigma).ravel()

    result = least_squares(residuals, pose0, method="lm", max_nfev=int(max_nfev))
    pose = np.concatenate([Rotation.from_rotvec(result.x[:3]).as_rotvec(), result.x[3:]])
    pixels_hat, in_front = project(points, pose, K, C)
    residual = float(np.sum((pixels_hat - pixels) ** 2))
    success = bool(result.success and np.isfinite(residual) and np.all(in_front))
    return pose, residual, success
