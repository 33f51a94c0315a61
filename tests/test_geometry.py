"""Camera geometry: the pinhole projection, DLT, planar homography, Levenberg–Marquardt refinement."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cagefree.geometry import dlt_pose, intrinsics, is_planar, planar_pose, project, refine_pose

K = intrinsics(640, 480, np.deg2rad(60.0), np.deg2rad(45.0))
C_FLU = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])  # body x forward, y left, z up -> camera x right, y down, z fwd


def look_at(position, target, C=None):
    """(6,) pose of a camera at ``position`` whose optical axis points at ``target`` (world z up)."""
    C = np.eye(3) if C is None else C
    forward = (target - position) / np.linalg.norm(target - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    R_cw = np.stack([right, np.cross(forward, right), forward])  # rows: camera x, y, z in world coordinates
    return np.concatenate([Rotation.from_matrix(R_cw.T @ C).as_rotvec(), position])


def pose_errors(a, b):
    """(rotation angle between the attitudes (rad), position distance (m))."""
    dR = Rotation.from_rotvec(a[:3]) * Rotation.from_rotvec(b[:3]).inv()
    return dR.magnitude(), np.linalg.norm(a[3:] - b[3:])


def planar_points():
    """12 points on one ellipse and 6 on another, both in the x-z plane."""
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    b = np.linspace(0, 2 * np.pi, 6, endpoint=False) + 0.3
    first = np.stack([1.0 * np.cos(a), np.zeros_like(a), 0.6 * np.sin(a)], axis=1)
    second = np.stack([0.4 * np.cos(b) + 0.2, np.zeros_like(b), 0.8 * np.sin(b)], axis=1)
    return np.vstack([first, second])


def random_scene(seed, C=None, n=10):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (n, 3))
    position = np.array([0.0, -4.2, 0.0]) + rng.uniform(-0.5, 0.5, 3)
    pose = look_at(position, rng.uniform(-0.2, 0.2, 3), C)
    return points, pose


def test_intrinsics_and_projection_conventions():
    assert K[0, 2] == 320 and K[1, 2] == 240
    assert np.isclose(K[0, 0], 320 / np.tan(np.deg2rad(30)))
    pose = look_at(np.array([0.0, -4.2, 0.0]), np.zeros(3))
    pixels, front = project(np.array([[0.0, 0, 0], [0.5, 0, 0], [0, 0, 0.5], [0, -5, 0]]), pose, K)
    assert np.allclose(pixels[0], [320, 240])
    assert pixels[1, 0] > 320 and np.isclose(pixels[1, 1], 240)  # world +x is image right
    assert pixels[2, 1] < 240  # world up is image up
    assert front.tolist() == [True, True, True, False]
    # the same camera described with a forward-left-up body frame projects identically
    assert np.allclose(project(np.eye(3), look_at(pose[3:], np.zeros(3), C_FLU), K, C_FLU)[0],
                       project(np.eye(3), pose, K)[0])


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("C", [None, C_FLU], ids=["camera_body", "flu_body"])
def test_dlt_recovers_exact_pose_from_noiseless_points(seed, C):
    points, pose = random_scene(seed, C)
    pixels, front = project(points, pose, K, C)
    assert front.all() and not is_planar(points)
    angle, distance = pose_errors(dlt_pose(points, pixels, K, C), pose)
    assert angle < 1e-6 and distance < 1e-6


@pytest.mark.parametrize("azimuth_deg", [-60, -35, -10, 0, 20, 45, 60])
def test_planar_points_recover_exact_pose(azimuth_deg):
    points = planar_points()
    az = np.deg2rad(azimuth_deg)
    pose = look_at(4.2 * np.array([np.sin(az), -np.cos(az), 0.1]), np.array([0.05, 0.0, -0.05]))
    pixels, front = project(points, pose, K)
    assert front.all() and is_planar(points)
    for estimate in (dlt_pose(points, pixels, K), planar_pose(points, pixels, K)):  # dlt_pose switches itself
        angle, distance = pose_errors(estimate, pose)
        assert angle < 1e-6 and distance < 1e-6
    # a body frame other than the camera frame, and a plane not through the world origin
    shifted = points + [0.3, 1.0, -0.2]
    pose_flu = look_at(pose[3:] + [0.3, 1.0, -0.2], np.array([0.35, 1.0, -0.25]), C_FLU)
    pixels = project(shifted, pose_flu, K, C_FLU)[0]
    angle, distance = pose_errors(dlt_pose(shifted, pixels, K, C_FLU), pose_flu)
    assert angle < 1e-6 and distance < 1e-6


def perturbed(pose, rng, angle=0.1, distance=0.3):
    axis, step = rng.normal(size=3), rng.normal(size=3)
    rot = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)) * Rotation.from_rotvec(pose[:3])
    return np.concatenate([rot.as_rotvec(), pose[3:] + distance * step / np.linalg.norm(step)])


@pytest.mark.parametrize("scene", ["random", "planar"])
def test_lm_reaches_true_pose_from_perturbed_start(scene):
    rng = np.random.default_rng(7)
    if scene == "random":
        points, pose = random_scene(11, C_FLU)
    else:
        points, pose = planar_points(), look_at(np.array([2.1, -3.6, 0.2]), np.zeros(3), C_FLU)
    pixels = project(points, pose, K, C_FLU)[0]
    start = perturbed(pose, rng)
    assert np.isclose(pose_errors(start, pose)[0], 0.1) and np.isclose(pose_errors(start, pose)[1], 0.3)
    estimate, residual, success = refine_pose(points, pixels, start, K, C_FLU)
    angle, distance = pose_errors(estimate, pose)
    assert success and residual < 1e-8 and angle < 1e-6 and distance < 1e-6


def test_lm_improves_on_dlt_under_pixel_noise():
    """sigma = 3 px on the planar points from azimuths in +-60 deg: LM lowers every reprojection error to the
    optimum (the one reached from the true pose) and, over the draws, the pose error too. Single draws can keep
    an error near 0.15 rad: a small planar pattern seen nearly frontally couples tilt and shift."""
    dlt_errors, lm_errors = [], []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        points, az = planar_points(), rng.uniform(-np.pi / 3, np.pi / 3)
        pose = look_at(4.2 * np.array([np.sin(az), -np.cos(az), 0.0]), np.zeros(3))
        pixels = project(points, pose, K)[0] + rng.normal(0.0, 3.0, (len(points), 2))
        start = dlt_pose(points, pixels, K)
        start_residual = np.sum((project(points, start, K)[0] - pixels) ** 2)
        estimate, residual, success = refine_pose(points, pixels, start, K, sigma=3.0)
        optimum = refine_pose(points, pixels, pose, K, sigma=3.0)[1]
        assert success and residual < start_residual and np.isclose(residual, optimum, rtol=1e-6)
        assert residual < 9.0 * 2 * (2 * len(points) - 6)  # about sigma^2 chi-square(2N - 6); mean 270 px^2
        dlt_errors.append(pose_errors(start, pose))
        lm_errors.append(pose_errors(estimate, pose))
    dlt_errors, lm_errors = np.mean(dlt_errors, axis=0), np.mean(lm_errors, axis=0)
    assert np.all(lm_errors < 0.7 * dlt_errors), (dlt_errors, lm_errors)
    assert lm_errors[0] < 0.1 and lm_errors[1] < 0.4


def test_bad_inputs_raise_clear_errors():
    points, pose = random_scene(0)
    pixels = project(points, pose, K)[0]
    with pytest.raises(ValueError, match="at least 6 non-coplanar points, got N = 5"):
        dlt_pose(points[:5], pixels[:5], K)
    with pytest.raises(ValueError, match="at least 4 points, got N = 3"):
        dlt_pose(points[:3], pixels[:3], K)
    with pytest.raises(ValueError, match="at least 4 points, got N = 3"):
        planar_pose(points[:3], pixels[:3], K)
    with pytest.raises(ValueError, match="collinear"):
        line = np.outer(np.arange(8.0), [1.0, 0.5, 0.2])
        dlt_pose(line, np.zeros((8, 2)), K)
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\), got \(10, 2\)"):
        dlt_pose(points[:, :2], pixels, K)
    with pytest.raises(ValueError, match=r"pixels must have shape \(N, 2\), got \(20,\)"):
        dlt_pose(points, pixels.ravel(), K)
    with pytest.raises(ValueError, match="same length"):
        dlt_pose(points, pixels[:9], K)
    with pytest.raises(ValueError, match=r"pose must have shape \(6,\)"):
        project(points, pose[:3], K)
    with pytest.raises(ValueError, match=r"K must have shape \(3, 3\)"):
        project(points, pose, K[:2])
    bad = pixels.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="pixels must be finite"):
        dlt_pose(points, bad, K)
    with pytest.raises(ValueError, match="pose0 must be finite"):
        refine_pose(points, pixels, np.full(6, np.inf), K)
    with pytest.raises(ValueError, match="C must be a rotation"):
        dlt_pose(points, pixels, K, C=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="sigma"):
        refine_pose(points, pixels, pose, K, sigma=0.0)
    with pytest.raises(ValueError, match="hfov"):
        intrinsics(640, 480, np.pi, 0.5)


def test_the_receiver_camera_is_the_one_pinhole():
    """``motion_communication.project`` is ``pinhole`` (also under jit in float32, which keeps the dtype) and
    agrees with the validated ``project`` on the same camera."""
    import jax
    import jax.numpy as jnp

    from cagefree.geometry import pinhole, so3_exp
    from cagefree.models import motion_communication as mc

    P = mc.MotionCommunicationParams()
    rng = np.random.default_rng(5)
    pose = np.array([0.1, -0.05, np.pi / 2 + 0.2, 0.3, -4.0, 0.1])
    points = rng.uniform(-1.0, 1.0, (8, 3))
    pixels, front = project(points, pose, mc.camera_matrix(P), mc.BODY_TO_CAMERA)
    ours = np.array([mc.project(pose, p, P, np)[0] for p in points])
    np.testing.assert_allclose(ours, pixels, rtol=1e-12)
    assert front.all()
    K = mc.camera_matrix(P).tolist()
    f = jax.jit(lambda r, p: pinhole(p, so3_exp(r[:3], jnp), r[3:], K, mc.BODY_TO_CAMERA, jnp))
    pix32, depth32 = f(jnp.asarray(pose, jnp.float32), jnp.asarray(points, jnp.float32))
    assert pix32.dtype == jnp.float32 and depth32.shape == (8,)
    np.testing.assert_allclose(np.asarray(pix32), pixels, rtol=1e-5)
