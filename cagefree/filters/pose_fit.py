"""The pose fit of ``cagefree.geometry`` (``planar_pose``, ``refine_pose``) in JAX (jit- and vmap-able, fixed shapes): the planar
homography DLT and a Levenberg–Marquardt refinement of the reprojection error with a fixed number of iterations.

Same conventions as ``geometry`` (pose ``(omega, t)`` (6,), camera coordinates ``x_c = C R_wb^T (p - t)``,
pixels ``K x_c / x_c[2]``); the world points are static NumPy arrays (known at trace time), the pixels traced,
and a ``mask`` (N,) bool selects the points that count (the others are ignored, as ``geometry`` ignores the
rows it is not given). The results agree with ``geometry.planar_pose`` / ``refine_pose`` up to the float
precision of the dtype (see tests/test_functional_motion_communication.py for the oracle comparison).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.spatial.transform import Rotation

from cagefree.geometry import PLANAR_TOL, is_planar, pinhole
from cagefree.linalg import cho_factor, cho_solve

__all__ = ["project", "planar_pose", "refine_pose"]

LAM0 = 1e-3
LM_ITERATIONS = 30
"""Levenberg–Marquardt iterations of ``refine_pose`` (at most, with a ``step_tol``): from a DLT start the fit
converges in 3–6 (quadratic convergence near the optimum); the rest cover the nominal starts."""


def project(points, pose, K, C) -> tuple[jax.Array, jax.Array]:
    """``geometry.project`` in JAX (``geometry.pinhole``): points (N, 3) (m), pose (6,) -> pixels (N, 2) (px),
    in_front (N,) bool."""
    R_wb = Rotation.from_rotvec(pose[:3]).as_matrix()
    pixels, depth = pinhole(jnp.asarray(points, pose.dtype), R_wb, pose[3:], jnp.asarray(K, pose.dtype), C)
    return pixels, depth > 0


def _normaliser(x, w):
    """Hartley similarity (d+1, d+1) of the points x (N, d) with weights w (N,) (0 or 1), as ``geometry``."""
    d = x.shape[1]
    count = jnp.maximum(jnp.sum(w), 1.0)
    centre = w @ x / count
    spread = w @ jnp.sqrt(jnp.sum((x - centre) ** 2, axis=1)) / count
    scale = np.sqrt(d) / jnp.maximum(spread, 1e-30)
    return jnp.eye(d + 1, dtype=x.dtype).at[:d, :d].multiply(scale).at[:d, d].set(-scale * centre)


def _homogeneous(x):
    return jnp.concatenate([x, jnp.ones_like(x[:, :1])], axis=1)


def _nearest_rotation(M):
    U, _, Vt = jnp.linalg.svd(M)
    return U @ jnp.diag(jnp.array([1.0, 1.0, 1.0], M.dtype).at[2].set(jnp.sign(jnp.linalg.det(U @ Vt)))) @ Vt


def planar_pose(points: np.ndarray, pixels, mask, K, C) -> tuple[jax.Array, jax.Array]:
    """``geometry.planar_pose`` on the masked points: coplanar world points (N, 3) (static), pixels (N, 2),
    mask (N,) bool -> (pose (6,), ok): ``ok`` False where ``geometry`` raises (fewer than 4 points, or the
    masked points (nearly) collinear) or the estimate is not finite.

    The plane and its normal come from all N points (static; the masked ones lie on it); the in-plane axes
    are the masked points' principal axes, as ``geometry`` takes them.
    """
    points = np.asarray(points, np.float64)
    if not is_planar(points):
        raise ValueError("planar_pose needs coplanar points (geometry.is_planar)")
    dtype = pixels.dtype
    w = mask.astype(dtype)
    Vt = np.linalg.svd(points - points.mean(axis=0))[2]
    B0 = jnp.asarray(np.stack([Vt[0], Vt[1], np.cross(Vt[0], Vt[1])], axis=1), dtype)  # plane axes, normal
    count = jnp.sum(w)
    centre = w @ jnp.asarray(points, dtype) / jnp.maximum(count, 1.0)
    q0 = (jnp.asarray(points, dtype) - centre) @ B0[:, :2]                     # (N, 2) plane coordinates
    # the masked points' principal axes (geometry's e1, e2 from their SVD): the 2x2 scatter's eigenvectors,
    # its eigenvalues the squared singular values of geometry._check_spread
    S = (w[:, None] * q0).T @ q0
    half_trace, det = 0.5 * (S[0, 0] + S[1, 1]), S[0, 0] * S[1, 1] - S[0, 1] ** 2
    root = jnp.sqrt(jnp.maximum(half_trace ** 2 - det, 0.0))
    s0, s1 = jnp.sqrt(half_trace + root), jnp.sqrt(jnp.maximum(half_trace - root, 0.0))
    spread_ok = (s0 > 0) & (s1 > PLANAR_TOL * s0)
    angle = 0.5 * jnp.arctan2(2 * S[0, 1], S[0, 0] - S[1, 1])
    c, s = jnp.cos(angle), jnp.sin(angle)
    in_plane = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])           # columns: e1, e2 in (b1, b2)
    q = q0 @ in_plane
    B = jnp.concatenate([B0[:, :2] @ in_plane, B0[:, 2:]], axis=1)
    # normalised image coordinates, then the Hartley-normalised homography DLT (geometry._normalised_dlt)
    Kinv = jnp.asarray(np.linalg.inv(np.asarray(K, np.float64)), dtype)
    m = (_homogeneous(pixels) @ Kinv.T)[:, :2]
    Ts, Tm = _normaliser(q, w), _normaliser(m, w)
    X, x = _homogeneous(q) @ Ts.T, _homogeneous(m) @ Tm.T
    zero = jnp.zeros_like(X)
    A = jnp.concatenate([jnp.concatenate([X, zero, -x[:, :1] * X], axis=1),
                         jnp.concatenate([zero, X, -x[:, 1:2] * X], axis=1)], axis=0) * jnp.tile(w, 2)[:, None]
    H = jnp.linalg.solve(Tm, jnp.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 3) @ Ts)
    in_front = w @ (_homogeneous(q) @ H[2] > 0).astype(dtype)
    H = jnp.where(in_front < count / 2, -H, H)
    H = H / (0.5 * (jnp.linalg.norm(H[:, 0]) + jnp.linalg.norm(H[:, 1])))
    R_plane = _nearest_rotation(jnp.stack([H[:, 0], H[:, 1], jnp.cross(H[:, 0], H[:, 1])], axis=1))
    R_cw = R_plane @ B.T
    t_c = H[:, 2] - R_cw @ centre
    R_wb = R_cw.T @ jnp.asarray(C, dtype)
    pose = jnp.concatenate([Rotation.from_matrix(R_wb).as_rotvec(), -R_cw.T @ t_c]).astype(dtype)
    return pose, spread_ok & (count >= 4) & jnp.all(jnp.isfinite(pose))


def refine_pose(points: np.ndarray, pixels, mask, pose0, K, C, sigma: float = 1.0,
                iterations: int = LM_ITERATIONS, step_tol: float = 0.0) -> tuple[jax.Array, jax.Array]:
    """``geometry.refine_pose`` on the masked points: Levenberg–Marquardt (Marquardt's diagonal scaling,
    damping ×10 on a rejected step and ÷10 on an accepted one) on ``sum ||project(p_i) - u_i||² / sigma²``
    for ``iterations`` from pose0 (6,), or fewer: it stops once a step is at most ``step_tol`` (1 + max|pose|)
    in every entry (0: never; a step that small is rounding, near the optimum the steps shrink quadratically).
    Returns (pose (6,), the sum of squared pixel residuals (px²) of the masked points); the angle-axis part
    wrapped to norm <= pi."""
    w = mask.astype(pixels.dtype)

    def residuals(pose):
        return ((project(points, pose, K, C)[0] - pixels) * (w[:, None] / sigma)).ravel()

    def cost(pose):
        r = residuals(pose)
        return r @ r

    def body(carry):
        i, _, pose, f, lam, nu = carry
        r, J = residuals(pose), jax.jacfwd(residuals)(pose)
        A, g = J.T @ J, J.T @ r
        D = jnp.maximum(jnp.diagonal(A), 1e-12 * jnp.max(jnp.diagonal(A)))
        L, ok = cho_factor(A + lam * jnp.diag(D))  # SPD (ok False only for non-finite J): unrolled, no LAPACK
        step = jnp.where(ok, cho_solve(L, -g), 0.0)   # call (the M class fits run batched)
        trial = pose + step
        f_trial = cost(trial)
        predicted = step @ (lam * D * step - g)       # the model's decrease of r·r, > 0
        rho = (f - f_trial) / jnp.maximum(predicted, 1e-30)
        better = jnp.isfinite(f_trial) & (f_trial < f)
        lam = jnp.where(better, lam * jnp.maximum(1 / 3, 1 - (2 * rho - 1) ** 3), lam * nu)   # Nielsen (1999)
        small = jnp.max(jnp.abs(step)) <= step_tol * (1 + jnp.max(jnp.abs(pose)))
        return (i + 1, small, jnp.where(better, trial, pose), jnp.where(better, f_trial, f), lam,
                jnp.where(better, 2.0, 2 * nu))

    one = jnp.ones((), pose0.dtype)
    _, _, pose, _, _, _ = jax.lax.while_loop(lambda c: (c[0] < iterations) & ~c[1], body,
                                             (0, False, pose0, cost(pose0), LAM0 * one, 2 * one))
    pose = jnp.concatenate([Rotation.from_rotvec(pose[:3]).as_rotvec(), pose[3:]])
    error = project(points, pose, K, C)[0] - pixels
    return pose, jnp.sum(w[:, None] * error ** 2)
