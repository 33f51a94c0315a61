"""Motion-communication model (thesis chapter 2): params, codebook, SO(3), receiver motion, camera."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cagefree.geometry import rotation_angle, so3_exp, so3_log
from cagefree.models import motion_communication as mc

P = mc.MotionCommunicationParams()


def nominal_pose(psi=0.0, err=0.0, d=4.2):
    return np.array([0.0, 0.0, math.pi / 2 + psi + err, d * math.sin(psi), -d * math.cos(psi), 0.0])


def test_params_defaults_and_validation():
    assert P.num_classes == 3 and P.num_actions == 35
    assert P.fx == pytest.approx(381, abs=1.0) and P.fy == pytest.approx(381, abs=1.0)
    assert P.principal_point == (320.0, 240.0)
    np.testing.assert_allclose(P.measurement_noise_cov, np.diag([10.0, 10.0]))
    np.testing.assert_allclose(P.process_noise_diag, [1e-3, 1e-3, 1e-2, 5e-2, 5e-2, 1e-3, 1e-4, 1e-3, 1e-3])
    np.testing.assert_allclose(P.prior_cov_diag, [0.05**2] * 3 + [0.3**2] * 3 + [0.1**2] * 3)
    assert P.weight_sigma == 100.0 and P.max_steps == 30 and P.initial_distance == 4.2
    with pytest.raises(ValueError, match="codebook_semi_axes"):
        mc.MotionCommunicationParams(codebook_semi_axes=((1.0, -1.0), (0.5, 1.0)))
    with pytest.raises(ValueError, match="hfov_deg"):
        mc.MotionCommunicationParams(hfov_deg=180.0)


def test_codebook_shape_start_and_ellipse():
    wp = mc.codebook_waypoints(P)
    assert wp.shape == (3, 6, 3)
    np.testing.assert_allclose(wp[:, 0], [[0, 0, 1.0]] * 3, atol=1e-12)
    np.testing.assert_allclose(wp[..., 1], 0.0)
    axes = np.array(P.codebook_semi_axes)
    ellipse = (wp[..., 0] / axes[:, :1]) ** 2 + (wp[..., 2] / axes[:, 1:]) ** 2
    np.testing.assert_allclose(ellipse, 1.0)
    np.testing.assert_allclose(wp.mean(axis=1), 0.0, atol=1e-12)   # centred
    assert np.all(wp[:, 1, 0] > 0)                                   # the second waypoint is at +x


@pytest.mark.parametrize("psi_deg", [-60.0, 0.0, 45.0])
def test_codebook_is_clockwise_as_the_receiver_sees_it(psi_deg):
    r = nominal_pose(math.radians(psi_deg))
    for traj in mc.codebook_waypoints(P):
        pix = np.array([mc.project(r, p, P, np)[0] for p in traj])
        x, y = pix[:, 0], -pix[:, 1]                                 # image y up
        signed_area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
        assert signed_area < 0                                       # clockwise
        assert pix[0, 1] == pix[:, 1].min()                          # starts at the top


def test_sender_step_cycles_and_jits():
    wp = mc.codebook_waypoints(P)
    x = np.zeros(3)
    for m in range(3):
        for k in range(7):
            np.testing.assert_allclose(mc.sender_step(x, k, m, P, np), wp[m, (k + 1) % 6])
    f = jax.jit(lambda x, k, m: mc.sender_step(x, k, m, P, jnp))
    np.testing.assert_allclose(f(jnp.zeros(3), 5, 2), wp[2, 0], atol=1e-6)
    np.testing.assert_allclose(f(jnp.zeros(3), 1, 1), wp[1, 2], atol=1e-6)


def _random_rotvecs(rng, n, max_angle=math.pi):
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0, max_angle, (n, 1))


def test_so3_exp_matches_scipy_and_is_safe_at_zero():
    rng = np.random.default_rng(0)
    for w in _random_rotvecs(rng, 50):
        np.testing.assert_allclose(so3_exp(w, np), Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(so3_exp(np.zeros(3), np), np.eye(3))
    w = np.array([1e-9, -2e-9, 3e-9])
    np.testing.assert_allclose(so3_exp(w, np), Rotation.from_rotvec(w).as_matrix(), atol=1e-15)
    g = jax.jacfwd(lambda w: so3_exp(w, jnp))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))


def test_so3_log_matches_scipy_and_inverts_exp():
    rng = np.random.default_rng(1)
    ws = np.concatenate([_random_rotvecs(rng, 50, math.pi * 0.999),
                         _random_rotvecs(rng, 10, 1e-6),
                         _random_rotvecs(rng, 10, 1e-3),
                         np.array([[0, 0, math.pi - 1e-7], [2.0, 1.0, 0.5]]),
                         np.zeros((1, 3))])
    ws = ws[np.linalg.norm(ws, axis=1) < math.pi]
    for w in ws:                                                      # log ∘ exp = id for |w| < π
        np.testing.assert_allclose(so3_log(so3_exp(w, np), np), w, atol=1e-9)
    for R in Rotation.random(100, random_state=2).as_matrix():        # exp ∘ log = id, and = scipy's log
        w = so3_log(R, np)
        assert np.linalg.norm(w) <= math.pi + 1e-12
        np.testing.assert_allclose(so3_exp(w, np), R, atol=1e-10)
        np.testing.assert_allclose(w, Rotation.from_matrix(R).as_rotvec(), atol=1e-8)


def test_so3_log_at_pi_and_in_jax():
    for axis in np.eye(3).tolist() + [[1.0, 1.0, 0.0], [1.0, -2.0, 3.0]]:
        n = np.array(axis) / np.linalg.norm(axis)
        R = so3_exp(math.pi * n, np)
        w = so3_log(R, np)
        assert np.linalg.norm(w) == pytest.approx(math.pi)
        np.testing.assert_allclose(so3_exp(w, np), R, atol=1e-12)
    log = jax.jit(lambda R: so3_log(R, jnp))
    for w in [np.zeros(3), np.array([0.3, -0.2, 0.1]), np.array([0.0, 0.0, 3.1])]:
        R = jnp.asarray(so3_exp(w, np), dtype=jnp.float32)
        np.testing.assert_allclose(np.asarray(log(R)), w, atol=1e-4)


def test_rotation_angle():
    rng = np.random.default_rng(3)
    for w1, w2 in zip(_random_rotvecs(rng, 20), _random_rotvecs(rng, 20)):
        R1, R2 = so3_exp(w1, np), so3_exp(w2, np)
        expected = (Rotation.from_rotvec(w1).inv() * Rotation.from_rotvec(w2)).magnitude()
        assert rotation_angle(R1, R2, np) == pytest.approx(expected, abs=1e-10)
    assert rotation_angle(np.eye(3), np.eye(3), np) == 0.0


def test_action_to_controls_index_layout():
    seen = set()
    for a in range(35):
        u_t, u_r = mc.action_to_controls(a, P, np)
        i_y, i_yaw = divmod(a, 7)
        np.testing.assert_allclose(u_t, [0.0, P.lateral_actions[i_y], 0.0])
        np.testing.assert_allclose(u_r, [0.0, 0.0, math.radians(P.yaw_actions_deg[i_yaw])])
        seen.add((u_t[1], u_r[2]))
    assert len(seen) == 35
    f = jax.jit(lambda a: mc.action_to_controls(a, P, jnp))
    u_t, u_r = f(jnp.int32(3 * 7 + 6))
    np.testing.assert_allclose(u_t, [0, 0.5, 0], atol=1e-7)
    np.testing.assert_allclose(u_r, [0, 0, math.radians(45)], atol=1e-6)


def test_receiver_step_translates_in_body_frame_then_rotates():
    r = nominal_pose()                                                # facing +y; body left = world −x
    r1 = mc.receiver_step(r, np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, math.radians(10)]), np)
    np.testing.assert_allclose(r1[3:], [-1.0, -4.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(r1[:3], [0, 0, math.pi / 2 + math.radians(10)], atol=1e-12)
    forward = np.array([0.0, 2.0, 0.0])                               # rotation about ω's axis then body x
    r2 = mc.receiver_step(r1, forward, np.zeros(3), np)
    np.testing.assert_allclose(r2[3:] - r1[3:], so3_exp(r1[:3], np) @ forward, atol=1e-12)
    # composition against scipy for a generic pose
    rng = np.random.default_rng(4)
    w, u = _random_rotvecs(rng, 2, 2.0)
    r = np.concatenate([w, rng.standard_normal(3)])
    r3 = mc.receiver_step(r, np.zeros(3), u, np)
    expected = (Rotation.from_rotvec(w) * Rotation.from_rotvec(u)).as_matrix()
    np.testing.assert_allclose(so3_exp(r3[:3], np), expected, atol=1e-12)
    step = jax.jit(lambda r, a: mc.receiver_step(r, *mc.action_to_controls(a, P, jnp), jnp))
    np.testing.assert_allclose(np.asarray(step(jnp.asarray(nominal_pose(), jnp.float32), 4 * 7 + 3)),
                               [0, 0, math.pi / 2, -1.0, -4.2, 0.0], atol=1e-5)


def test_project_centre_edges_and_behind():
    r = nominal_pose()
    pix, vis = mc.project(r, np.zeros(3), P, np)
    np.testing.assert_allclose(pix, [320, 240], atol=1e-9)
    assert vis
    half_h, half_v = math.radians(P.hfov_deg / 2), math.radians(P.vfov_deg / 2)
    pix, vis = mc.project(r, np.array([4.2 * math.tan(half_h), 0.0, 0.0]), P, np)   # right edge
    np.testing.assert_allclose(pix, [640, 240], atol=1e-9)
    pix, _ = mc.project(r, np.array([-4.2 * math.tan(half_h), 0.0, 0.0]), P, np)     # left edge
    np.testing.assert_allclose(pix, [0, 240], atol=1e-9)
    pix, _ = mc.project(r, np.array([0.0, 0.0, 4.2 * math.tan(half_v)]), P, np)      # top edge (v = 0)
    np.testing.assert_allclose(pix, [320, 0], atol=1e-9)
    _, vis = mc.project(r, np.array([1.01 * 4.2 * math.tan(half_h), 0.0, 0.0]), P, np)
    assert not vis
    _, vis = mc.project(r, np.array([0.0, -8.4, 0.0]), P, np)                         # behind
    assert not vis
    _, vis = mc.project(r, np.array([0.0, -4.2, 0.0]), P, np)                         # at the camera
    assert not vis
    pix_j, vis_j = jax.jit(lambda r, p: mc.project(r, p, P, jnp))(jnp.asarray(r, jnp.float32),
                                                                  jnp.array([0.5, 0.0, 0.2]))
    pix_n, _ = mc.project(r, np.array([0.5, 0.0, 0.2]), P, np)
    np.testing.assert_allclose(np.asarray(pix_j), pix_n, atol=1e-3)
    assert bool(vis_j)


def test_initial_pose_faces_the_centre():
    rng = np.random.default_rng(5)
    psis = []
    for _ in range(200):
        r = mc.initial_pose(rng, P)
        t = r[3:]
        assert np.linalg.norm(t) == pytest.approx(4.2) and t[2] == 0.0 and t[1] < 0
        psi = math.atan2(t[0], -t[1])
        psis.append(psi)
        assert abs(psi) <= math.radians(60) + 1e-12
        err = r[2] - (math.pi / 2 + psi)
        assert abs(err) <= math.radians(10) + 1e-12
        np.testing.assert_allclose(r[:2], 0.0)
        pix, vis = mc.project(r, np.zeros(3), P, np)
        assert vis
        assert abs(pix[0] - 320) <= P.fx * math.tan(math.radians(10)) + 1e-9
        assert pix[1] == pytest.approx(240)
    assert min(psis) < -math.radians(50) and max(psis) > math.radians(50)
    # zero yaw error: the origin projects to the image centre, whatever the azimuth
    p0 = mc.MotionCommunicationParams(yaw_error_deg=0.0)
    for _ in range(10):
        pix, vis = mc.project(mc.initial_pose(rng, p0), np.zeros(3), p0, np)
        assert vis
        np.testing.assert_allclose(pix, [320, 240], atol=1e-9)
    a = mc.initial_pose(np.random.default_rng(7), P)
    b = mc.initial_pose(np.random.default_rng(7), P)
    np.testing.assert_array_equal(a, b)
