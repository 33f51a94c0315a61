"""The functional MotionCommunication (raw and belief) is the class env's MDP: lockstep under injected noise (the
belief one from the same first-lap belief), the same return / final classification error / entropy distribution
under a fixed policy, and the JAX first-lap fit (``filters.pose_fit``) reproduces the SciPy one
(``cagefree.geometry``) on the oracle scenes of test_geometry and test_motion_communication."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cagefree.functional as F
from cagefree import geometry
from cagefree.filters import pose_fit
from cagefree.models import motion_communication as mc
from functional_helpers import assert_same_mean
from test_geometry import C_FLU, K, look_at, planar_points  # test_geometry's scenes

RAW, BELIEF = "cagefree/MotionCommunication-v0", "cagefree/MotionCommunicationBelief-v0"
P = mc.MotionCommunicationParams()
STRAIGHT = 17  # lateral 0 m, yaw 0°


class Draws:
    """Stands in for the class env's NumPy generators: ``standard_normal`` returns the injected draws."""

    def __init__(self):
        self.z = None

    def standard_normal(self, size=None):
        return np.asarray(self.z, np.float64).reshape(size)


def inject(raw_env, state) -> tuple[Draws, Draws]:
    """Overwrite the class env's episode with the functional state; its generators with injectable draws."""
    s = np.asarray(state.s, np.float64)
    raw_env._receiver, raw_env._sender = s[:6].copy(), s[6:].copy()
    raw_env._class, raw_env._k, raw_env._step = int(state.true_class), int(state.k), int(state.time)
    raw_env._window = np.asarray(state.window, np.float64).copy()
    raw_env._motion_rng, raw_env._sensor_rng = Draws(), Draws()
    return raw_env._motion_rng, raw_env._sensor_rng


@pytest.fixture(scope="module")
def compiled():
    """Jitted reset/apply of both ids per dtype mode (reused across tests)."""
    out = {}
    for x64, env_ids in ((True, (RAW,)), (False, (RAW, BELIEF))):
        with jax.enable_x64(x64):
            for env_id in env_ids:
                env, params = F.make(env_id, {"max_steps": 50})
                out[env_id, x64] = env, params, jax.jit(env.reset), jax.jit(env.apply)
    return out


@pytest.mark.parametrize("x64", [True, False])
def test_raw_lockstep_with_the_class_env(compiled, x64):
    """The class env steps in float32 (``true_step``) and so does the functional env in both modes: 1e-5."""
    with jax.enable_x64(x64):
        env, params, reset, apply = compiled[RAW, x64]
        key = jax.random.PRNGKey(4)
        obs, state = reset(key, params)
        cls = gym.make(RAW, config={"max_steps": 50}).unwrapped
        cls.reset(seed=0)
        motion, sensor = inject(cls, state)
        np.testing.assert_allclose(cls._obs(), np.asarray(obs), atol=1e-6)
        rng = np.random.default_rng(1)
        for _ in range(50):
            a = int(rng.integers(P.num_actions))
            key, kn = jax.random.split(key)
            noise = env.sample_noise(kn, state, params)
            motion.z, sensor.z = noise["process"], noise["pixel"]
            c_obs, c_reward, c_term, c_trunc, c_info = cls.step(a)
            obs, state, reward, terminated, info = apply(state, jnp.int32(a), noise, params)
            np.testing.assert_allclose(np.asarray(info["state"]), c_info["state"], rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(np.asarray(obs), c_obs, rtol=1e-5, atol=1e-3)  # px up to 640
            assert float(reward) == c_reward == 0.0 and not bool(terminated) and not c_term
            assert bool(state.time >= params.max_steps_in_episode) == c_trunc
            assert int(info["true_class"]) == c_info["true_class"] and float(info["cost"]) == c_info["cost"]
        assert c_trunc


@pytest.mark.parametrize("x64", [False])  # float32, what users run; the float64 fit is checked below
def test_belief_lockstep_with_the_class_env(compiled, x64):
    """Same first lap: the JAX fit's initial belief matches the SciPy one; from the same belief the MHEKF steps,
    rewards and metrics agree over 50 steps (float32 filters on both sides)."""
    with jax.enable_x64(x64):
        env, params, reset, apply = compiled[BELIEF, x64]
        key = jax.random.PRNGKey(2)
        flat, state = reset(key, params)
        wrapper = gym.make(BELIEF, config={"max_steps": 50})
        wrapper.reset(seed=0)
        cls = wrapper.unwrapped
        motion, sensor = inject(cls, state.pomdp)
        belief_env = wrapper
        while not hasattr(belief_env, "filter"):
            belief_env = belief_env.env
        _, c_flat, c_metrics = belief_env.filter.initial(cls._obs())  # SciPy fit of the same first lap
        fit_tol = 1e-5 if x64 else 1e-3  # float32 fit: flat directions of the wrong classes' fits
        np.testing.assert_allclose(np.asarray(flat), c_flat, rtol=fit_tol, atol=fit_tol)
        belief_env.belief = jax.tree.map(np.asarray, state.belief)
        rng = np.random.default_rng(3)
        for _ in range(50):
            a = int(rng.integers(P.num_actions))
            key, kn = jax.random.split(key)
            noise = env.sample_noise(kn, state, params)
            motion.z, sensor.z = noise["process"], noise["pixel"]
            c_flat, c_reward, c_term, c_trunc, c_info = wrapper.step(a)
            flat, state, reward, terminated, info = apply(state, jnp.int32(a), noise, params)
            np.testing.assert_allclose(np.asarray(flat), c_flat, rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(float(reward), c_reward, rtol=1e-4, atol=1e-4)
            for name in ("entropy", "classification_error", "attitude_error", "position_error"):
                np.testing.assert_allclose(float(info[name]), c_info[name], rtol=1e-4, atol=1e-5, err_msg=name)
            assert bool(info["is_success"]) == c_info["is_success"]
            assert bool(state.time >= params.max_steps_in_episode) == c_trunc


def final_metrics(env, params, action: int, num: int, seed: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Returns and the last step's ``info`` of ``num`` functional episodes of exactly ``max_steps`` steps
    under a constant action (one compiled call)."""
    T = int(params.max_steps_in_episode)

    def episode(key):
        k0, key = jax.random.split(key)
        _, state = env.reset(k0, params)

        def body(state, k):
            _, state, reward, _, _, info = env.step(k, state, jnp.int32(action), params)
            return state, (reward, info)

        _, (rewards, info) = jax.lax.scan(body, state, jax.random.split(key, T))
        return jnp.sum(rewards), jax.tree.map(lambda v: v[-1], info)

    returns, info = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(seed), num))
    return np.asarray(returns, np.float64), {k: np.asarray(v, np.float64) for k, v in info.items()
                                             if k in ("classification_error", "entropy")}


def test_belief_distribution_matches_the_class_env():
    """Fixed policy (straight ahead), 4 steps past the first lap: the return (= log H_0 − log H_T), the final
    classification error and entropy agree with the class belief env's."""
    config = {"max_steps": 4}
    env, params = F.make(BELIEF, config)
    f_ret, f_final = final_metrics(env, params, STRAIGHT, 128, seed=0)
    cls = gym.make(BELIEF, config=config)
    c_ret, c_final = [], {"classification_error": [], "entropy": []}
    for seed in range(24):
        cls.reset(seed=seed)
        total = 0.0
        for _ in range(config["max_steps"]):
            _, reward, _, truncated, info = cls.step(STRAIGHT)
            total += reward
        assert truncated
        c_ret.append(total)
        for name in c_final:
            c_final[name].append(info[name])
    assert_same_mean(f_ret, np.asarray(c_ret), "return")
    for name in c_final:
        assert_same_mean(f_final[name], np.asarray(c_final[name]), name)
    assert f_final["classification_error"].std() > 0.01 and f_ret.std() > 0.01  # the draws matter


# -- the JAX fit against the SciPy oracle ----------------------------------------------------------------
EYE = np.eye(3)
FIT = jax.jit(lambda pixels, visible: mc.fit_class_poses_jax(pixels, visible, P))  # compiled once per dtype


def same_pose(a, b, tol):
    a, b = np.array(a, np.float64), np.array(b, np.float64)
    angle = (Rotation.from_rotvec(a[:3]) * Rotation.from_rotvec(b[:3]).inv()).magnitude()
    assert angle < tol and np.linalg.norm(a[3:] - b[3:]) < tol, (a, b)


@pytest.mark.parametrize("azimuth_deg", [-60, 20])
def test_planar_dlt_and_lm_match_geometry(azimuth_deg):
    with jax.enable_x64(True):
        points, az = planar_points(), np.deg2rad(azimuth_deg)
        pose = look_at(4.2 * np.array([np.sin(az), -np.cos(az), 0.1]), np.array([0.05, 0.0, -0.05]))
        pixels = geometry.project(points, pose, K)[0]
        mask = jnp.ones(len(points), bool)
        estimate, ok = pose_fit.planar_pose(points, jnp.asarray(pixels), mask, K, EYE)
        assert bool(ok)
        same_pose(estimate, pose, 1e-6)
        same_pose(estimate, geometry.planar_pose(points, pixels, K), 1e-9)
        # under noise, with a third of the points masked: the SciPy fit on the visible rows
        rng = np.random.default_rng(azimuth_deg + 100)
        noisy = pixels + rng.normal(0.0, 3.0, pixels.shape)
        seen = np.arange(len(points)) % 3 != 0
        start, ok = pose_fit.planar_pose(points, jnp.asarray(noisy), jnp.asarray(seen), K, EYE)
        start_np = geometry.planar_pose(points[seen], noisy[seen], K)
        same_pose(start, start_np, 1e-9)
        fitted, residual = pose_fit.refine_pose(points, jnp.asarray(noisy), jnp.asarray(seen), start, K, EYE, 3.0)
        fitted_np, residual_np, success = geometry.refine_pose(points[seen], noisy[seen], start_np, K, sigma=3.0)
        assert success
        same_pose(fitted, fitted_np, 2e-5)  # SciPy stops at ftol = 1e-8 (relative cost)
        np.testing.assert_allclose(float(residual), residual_np, rtol=1e-9)


def test_lm_reaches_the_true_pose_from_a_perturbed_start():
    """test_geometry's planar LM scene with the forward-left-up body frame."""
    with jax.enable_x64(True):
        points = planar_points()
        pose = look_at(np.array([2.1, -3.6, 0.2]), np.zeros(3), C_FLU)
        pixels = geometry.project(points, pose, K, C_FLU)[0]
        start = np.concatenate([(Rotation.from_rotvec([0.1, 0.0, 0.0]) * Rotation.from_rotvec(pose[:3])).as_rotvec(),
                                pose[3:] + [0.3, 0.0, 0.0]])
        estimate, residual = pose_fit.refine_pose(points, jnp.asarray(pixels), jnp.ones(len(points), bool),
                                                  jnp.asarray(start), K, C_FLU)
        same_pose(estimate, pose, 1e-6)
        assert float(residual) < 1e-8


@pytest.mark.parametrize("true_class", [0, 1, 2])
def test_noiseless_first_lap_fit_matches_scipy(true_class):
    """test_motion_communication's oracle: the JAX fit reaches the true pose exactly."""
    with jax.enable_x64(True):
        pose = mc.initial_pose(np.random.default_rng(true_class), P)
        pixels = np.stack([mc.measure(np.concatenate([pose, w]), P, np)[0]
                           for w in mc.codebook_waypoints(P)[true_class]])
        poses, residuals = mc.fit_class_poses(pixels, np.ones(6, bool), P)
        poses_j, residuals_j = FIT(jnp.asarray(pixels), jnp.ones(6, bool))
        np.testing.assert_allclose(np.asarray(poses_j)[true_class], pose, atol=1e-6)
        assert float(residuals_j[true_class]) < 1e-6
        # the wrong classes: at least as low as SciPy's (which can stop on the saddle between the two tilted
        # minima of a level camera's symmetric view, where the JAX fit is nudged off)
        assert np.all(np.asarray(residuals_j) <= residuals * (1 + 1e-6) + 1e-6), (residuals_j, residuals)


def test_too_few_visible_points_fall_back_like_scipy():
    for visible in ([True, True, False, False, False, False], [True, True, True, False, False, False]):
        with jax.enable_x64(True):
            visible = np.array(visible)
            pixels = np.tile([[300.0, 200.0], [340.0, 230.0], [310.0, 260.0]], (2, 1))
            poses, residuals = mc.fit_class_poses(pixels, visible, P)
            poses_j, residuals_j = FIT(jnp.asarray(pixels), jnp.asarray(visible))
            if visible.sum() < 3:
                np.testing.assert_allclose(np.asarray(poses_j), np.broadcast_to(mc.nominal_pose(P), (3, 6)))
            np.testing.assert_allclose(np.asarray(residuals_j), residuals, atol=1e-6)


@pytest.mark.parametrize("x64, tol", [(False, 1e-4)])  # float32, as the functional belief env fits
def test_fit_of_noisy_first_laps_matches_scipy(x64, tol):
    """40 first laps of the class env, M = 3 fits each: the residuals (what sets the class weights) agree to
    ``tol`` (relative) except where a (wrong) class' fit has two local minima and the solvers pick different
    ones (the planar pose ambiguity; < 2 % of the fits, measured 1 % over 900)."""
    env = gym.make(RAW).unwrapped
    laps = [mc.split_raw_observation(env.reset(seed=seed)[0], P)[:2] for seed in range(40)]
    scipy_fits = [mc.fit_class_poses(px, vis, P) for px, vis in laps]
    with jax.enable_x64(x64):
        poses_j, residuals_j = jax.vmap(FIT)(jnp.asarray(np.stack([px for px, _ in laps]), float),
                                   jnp.asarray(np.stack([vis for _, vis in laps])))
    residuals = np.stack([r for _, r in scipy_fits])
    relative = np.abs(np.asarray(residuals_j, np.float64) - residuals) / residuals
    assert np.mean(relative > tol) < 0.02, np.sort(relative.ravel())[-5:]
    assert np.median(relative) < tol / 10
