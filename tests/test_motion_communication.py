"""Motion communication (thesis chapter 2): env, first-lap initialisation, MHEKF filter, generative model,
agents."""
import math

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cagefree  # noqa: F401  (registers the ids)
from cagefree import agents
from cagefree.agents.greedy import sampled_action_values
from cagefree.filters.mhekf import entropy, init_belief
from cagefree.geometry import rotation_angle, so3_exp
from cagefree.jax_setup import shared_jit
from cagefree.models import motion_communication as mc

RAW, BELIEF = "cagefree/MotionCommunication-v0", "cagefree/MotionCommunicationBelief-v0"
P = mc.MotionCommunicationParams()


def lap_pixels(pose, m, params=P):
    """Noiseless first-lap pixels of class m's waypoints from a stationary pose."""
    return np.array([mc.project(pose, w, params, np)[0] for w in mc.codebook_waypoints(params)[m]])


def test_reset_plays_the_first_lap_stationary_and_episodes_end_after_max_steps():
    env = gym.make(RAW, config={"max_steps": 5})
    obs, info = env.reset(seed=4)
    lap = obs[:-1].reshape(6, 3)
    assert np.all(lap[:, 2] == 1.0) and obs[-1] == 0.0  # every waypoint seen, no controlled step yet
    pose = info["state"][:6]
    expected = lap_pixels(pose, info["true_class"])
    assert np.sqrt(np.mean((lap[:, :2] - expected) ** 2)) < 4 * math.sqrt(10.0) + 2.0  # σ = √10 px, sender noise
    assert np.linalg.norm(pose[3:]) == pytest.approx(4.2)
    for k in range(5):
        obs, reward, terminated, truncated, info = env.step(17)  # no lateral move, no yaw
        assert reward == 0.0 and not terminated and truncated == (k == 4) and obs[-1] == k + 1
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)


def test_true_class_from_the_seed_or_the_reset_option():
    env = gym.make(RAW, config={"class_sampling": "seed"})
    assert [env.reset(seed=s)[1]["true_class"] for s in range(6)] == [0, 1, 2, 0, 1, 2]
    assert env.reset(seed=0, options={"true_class": 2})[1]["true_class"] == 2
    for bad in ({"true_class": 3}, {"true_class": 1.0}, {"colour": 1}):
        with pytest.raises(ValueError, match="true_class"):
            env.reset(seed=0, options=bad)
    with pytest.raises(ValueError, match="class_sampling"):
        gym.make(RAW, config={"class_sampling": "cycle"})


def test_env_step_is_the_model_step_plus_noise():
    """The compiled float32 env step equals joint_step (NumPy, float64) plus the drawn noise."""
    s = np.concatenate([mc.initial_pose(np.random.default_rng(1), P), mc.codebook_waypoints(P)[1, 2]])
    noise, pixel_noise = np.full(9, 0.01), np.array([1.0, -2.0])
    out = np.asarray(shared_jit(mc.true_step, P)(s.astype(np.float32), 23, 2, 1, noise.astype(np.float32),
                                                 pixel_noise.astype(np.float32)))  # what the env calls
    nxt = mc.joint_step(s, 23, 2, 1, P, np) + noise
    pixel, visible = mc.measure(nxt, P, np)
    np.testing.assert_allclose(out[:9], nxt, atol=1e-5)
    np.testing.assert_allclose(out[9:11], pixel + pixel_noise, atol=1e-2)
    assert out[11] == float(visible)
    np.testing.assert_allclose(nxt[6:], mc.codebook_waypoints(P)[1, 3] + 0.01)


def test_a_sender_behind_the_camera_gives_no_measurement_and_no_update():
    env = gym.make(BELIEF, config={"yaw_actions_deg": (180.0,), "lateral_actions": (0.0,)})
    obs, info = env.reset(seed=2)
    before = info["belief"]
    obs, reward, *_, info = env.step(0)  # turn around: the sender is behind the camera
    raw = env.unwrapped._obs()
    assert raw[-4:-1].tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(info["belief"].log_weights, before.log_weights, atol=1e-6)  # weights unchanged
    assert reward == pytest.approx(0.0, abs=1e-5)


@pytest.mark.parametrize("true_class", [0, 1, 2])
def test_noiseless_first_lap_fits_the_true_pose_and_weights_follow_the_residuals(true_class):
    rng = np.random.default_rng(true_class)
    pose = mc.initial_pose(rng, P)
    pixels = lap_pixels(pose, true_class)
    poses, residuals = mc.fit_class_poses(pixels, np.ones(6, bool), P)
    np.testing.assert_allclose(poses[true_class], pose, atol=1e-5)  # DLT + LM reach the true pose exactly
    assert residuals[true_class] < 1e-6 and np.all(residuals >= 0)
    belief = mc.initial_belief(pixels, np.ones(6, bool), P)
    expected = np.exp(-residuals / (2 * 100.0**2))
    np.testing.assert_allclose(np.exp(belief.log_weights), expected / expected.sum(), rtol=1e-5)
    np.testing.assert_allclose(belief.mean[:, 6:], mc.codebook_waypoints(P)[:, -1], atol=1e-6)
    np.testing.assert_allclose(belief.cov[0], np.diag(P.prior_cov_diag), rtol=1e-6)


def test_too_few_visible_points_fall_back_to_the_nominal_pose_with_equal_weights():
    visible = np.array([True, True, False, False, False, False])
    poses, residuals = mc.fit_class_poses(np.full((6, 2), 300.0), visible, P)
    np.testing.assert_allclose(poses, np.broadcast_to(mc.nominal_pose(P), (3, 6)))
    assert np.all(residuals == 0.0)


def test_belief_observation_round_trips_and_bad_shapes_raise():
    env = gym.make(BELIEF)
    obs, info = env.reset(seed=5)
    obs, *_ , info = env.step(3)
    k, belief, t = env.unwrapped.model.split_belief_observation(obs)
    assert int(k) == 0 and t == 7.0  # the first lap ended at waypoint 5: one step later the sender is at 0
    np.testing.assert_allclose(np.exp(belief.log_weights), np.exp(info["belief"].log_weights), atol=1e-6)
    np.testing.assert_allclose(belief.mean, info["belief"].mean, atol=1e-5)
    np.testing.assert_allclose(belief.cov, info["belief"].cov, atol=1e-6)
    assert obs.shape == (3 * 55 + 1,) and env.observation_space.contains(obs)
    with pytest.raises(ValueError, match="shape"):
        env.unwrapped.model.split_belief_observation(obs[:-1])


def test_filter_metrics_and_reward_follow_their_definitions():
    env = gym.make(BELIEF)
    obs, info = env.reset(seed=7)
    before = info["belief"]
    obs, reward, *_, info = env.step(10)
    after = info["belief"]
    H0, H1 = float(entropy(before)), float(entropy(after))
    assert reward == pytest.approx(math.log(H0) - math.log(H1), rel=1e-3, abs=1e-5)
    assert info["entropy"] == pytest.approx(H1, rel=1e-5)
    m, state = info["true_class"], info["state"]
    p = np.exp(after.log_weights) / np.exp(after.log_weights).sum()
    assert info["classification_error"] == pytest.approx(1 - p[m], abs=1e-6)
    assert info["is_success"] == (np.argmax(p) == m)
    R_true, R_est = so3_exp(state[:3], np), so3_exp(np.asarray(after.mean[m], float)[:3], np)
    assert info["attitude_error"] == pytest.approx(rotation_angle(R_true, R_est, np), abs=1e-6)
    assert info["position_error"] == pytest.approx(
        np.linalg.norm(state[3:6] - np.asarray(after.mean[m], float)[3:6]) / 4.2, abs=1e-6)


def test_generative_step_samples_the_class_by_its_weight_and_rewards_entropy_reduction():
    model = mc.MotionCommunicationModel(P)
    pose = mc.initial_pose(np.random.default_rng(0), P)
    mean = np.stack([np.concatenate([pose, w]) for w in mc.codebook_waypoints(P)[:, -1]]).astype(np.float32)
    cov = np.broadcast_to(np.diag(P.prior_cov_diag), (3, 9, 9)).astype(np.float32)
    certain = init_belief(mean, cov, np.log(np.array([1.0, 1e-30, 1e-30])))
    predicted = jax.jit(lambda b: mc.belief_predict(b, 17, 5, P))(certain)
    sample = jax.jit(lambda b, z: mc.sample_measurement(b, z, P))
    z = np.zeros(12, np.float32)
    for z0 in (-3.0, 0.0, 3.0):  # whatever the class draw, the weight-1 class is sampled
        pixel, visible = sample(predicted, jnp.asarray(z).at[0].set(z0))
        expected, _ = mc.measure(np.asarray(predicted.mean[0], float), P, np)
        np.testing.assert_allclose(pixel, expected, atol=1e-2)
    uniform = init_belief(mean, cov)
    k, nxt, reward = shared_jit(type(model).belief_transition, model)(np.int32(5), uniform, 17, z)
    assert int(k) == 0
    assert float(reward) == pytest.approx(math.log(float(entropy(uniform))) - math.log(float(entropy(nxt))), rel=1e-4)


def test_greedy_takes_the_best_sampled_action_and_mcts_dpw_plans_on_the_belief_env():
    env = gym.make(BELIEF)
    obs, info = env.reset(seed=1)
    greedy = agents.make("greedy", env, samples_per_action=3)
    greedy.reset(seed=0)
    a = greedy.act(obs, info)
    assert env.action_space.contains(a)
    rng = np.random.default_rng(0)  # the agent's draws after reset(seed=0)
    z = rng.standard_normal((35, 3, 12)).astype(np.float32)
    k, belief, _ = env.unwrapped.model.split_belief_observation(obs)
    values = np.asarray(sampled_action_values(env.unwrapped.model, k, belief, np.arange(35), z))
    assert values[a] == pytest.approx(values.max(), abs=1e-5)
    mcts = agents.make("mcts_dpw", env, n_iterations=20)
    mcts.reset(seed=0)
    actions = []
    for _ in range(2):
        a = mcts.act(obs, info)
        actions.append(int(a))
        obs, reward, *_, info = env.step(a)
        assert np.isfinite(reward)
    mcts.reset(seed=0)
    obs, info = env.reset(seed=1)
    assert int(mcts.act(obs, info)) == actions[0]  # seeded: the same decision
    assert mcts.last_info["tree_size"] > 1


def test_report_figures_draw_from_episode_rows(tmp_path):
    import dataclasses

    import matplotlib.pyplot as plt

    from cagefree.reports import RunResult
    from cagefree.reports import motion_communication as report

    keys = ("classification_error", "entropy", "attitude_error", "position_error")
    rng = np.random.default_rng(0)
    rows = [{"seed": s, "classification_error_final": 0.1, "entropy_final": 0.2,
             **{f"{k}_curve": list(rng.uniform(0, 1, 4)) for k in keys}} for s in range(3)]
    params = dataclasses.asdict(mc.MotionCommunicationParams(max_steps=4))
    runs = {label: RunResult(label, "random", {}, BELIEF, params, 7.0, rows) for label in ("A", "B")}
    for name in ("fig2_5", "fig2_6", "fig2_7", "fig2_8"):
        fig = report.FIGURES[name](runs)
        fig.savefig(tmp_path / f"{name}.png")
        plt.close(fig)
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    ax = report.FIGURES["fig2_6"](runs).axes[0]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), np.mean([r["classification_error_curve"] for r in rows], 0))


def test_vector_envs_step_both_ids():
    for env_id in (RAW, BELIEF):
        envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="sync")
        obs, info = envs.reset(seed=[0, 1])
        obs, reward, terminated, truncated, info = envs.step(np.array([0, 34]))
        assert obs.shape == (2,) + envs.single_observation_space.shape and np.all(np.isfinite(obs))
        assert info["true_class"].shape == (2,)
        envs.close()


def test_true_process_noise_scale_scales_the_truth_not_the_filter():
    """At scale 0 the receiver moves exactly as joint_step says and the senders sit on their waypoints; the
    MHEKF's Q stays Table 2.1's; the functional env draws the same way."""
    env = gym.make(RAW, config={"true_process_noise_scale": 0.0, "class_sampling": "seed"})
    obs, info = env.reset(seed=1)
    s = info["state"]
    np.testing.assert_allclose(s[6:], mc.codebook_waypoints(P)[1, -1], atol=1e-6)
    _, _, _, _, info = env.step(23)
    np.testing.assert_allclose(info["state"], mc.joint_step(s, 23, 5, 1, P, np), atol=1e-5)
    scaled = mc.MotionCommunicationParams(true_process_noise_scale=0.1)
    np.testing.assert_allclose(scaled.true_process_noise_diag, 0.1 * P.process_noise_diag)
    np.testing.assert_array_equal(scaled.process_noise_diag, P.process_noise_diag)
    with pytest.raises(ValueError, match="true_process_noise_scale"):
        gym.make(RAW, config={"true_process_noise_scale": -1.0})
