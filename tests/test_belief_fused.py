"""The belief ids' fused step (``BeliefWrapper`` on a ``FunctionalTwin`` env: one compiled call per step) is the
functional belief env's ``apply`` under the class env's own draws, follows the two-call path
(``fused=False``: the class env's step, then the filter's) to float32 rounding over whole episodes, keeps the
bad-input errors, and the motion-communication filter's JAX first-lap fit reproduces the SciPy one."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cagefree
import cagefree.functional as F
from cagefree.functional import BeliefState
from cagefree.models import motion_communication as mc
from cagefree.wrappers.belief import BeliefWrapper

TRACKING, MANIPULATION, COMMUNICATION = ("cagefree/RangeOnlyTrackingBelief-v0", "cagefree/ObjectManipulationBelief-v0",
                                         "cagefree/MotionCommunicationBelief-v0")
CONFIG = {TRACKING: {"max_steps": 40}, MANIPULATION: {"max_steps": 30, "randomize_parameters": True},
          COMMUNICATION: {"max_steps": 12}}
# fused against two calls (float32 truth against the class env's float64 / pymunk truth), relative to 1 + |x|,
# measured over these episodes: tracking 2e-5, manipulation 2e-4, motion communication 2e-6 (x ~5)
TWO_CALL_TOL = {TRACKING: 2e-4, MANIPULATION: 2e-3, COMMUNICATION: 5e-5}
REWARD_TOL = {TRACKING: 1e-2}  # r = h(b) − h(b⁺) − control with h ≈ 1e5 in float32: rounding of ~1e-2


def belief_wrapper(env) -> BeliefWrapper:
    while not isinstance(env, BeliefWrapper):
        env = env.env
    return env


def actions(env_id: str, space, seed: int, n: int) -> list:
    rng = np.random.default_rng(seed)
    if isinstance(space, gym.spaces.Discrete):
        return [int(a) for a in rng.integers(space.n, size=n)]
    return [rng.uniform(1.2 * space.low, 1.2 * space.high).astype(np.float32) for _ in range(n)]  # some clipped


def close(a, b, tol, what):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape, what
    assert np.all(np.abs(a - b) <= tol * (1.0 + np.abs(b))), (what, np.max(np.abs(a - b) / (1.0 + np.abs(b))))


@pytest.mark.parametrize("env_id", list(cagefree.BELIEF_IDS))
def test_fused_step_is_the_functional_belief_env_under_the_class_envs_draws(env_id):
    config = CONFIG[env_id]
    env, twin = gym.make(env_id, config=config), gym.make(env_id, config=config)  # the twin: the same draws
    assert belief_wrapper(env).fused
    fenv, params = F.make(env_id, config)
    apply = jax.jit(fenv.apply)
    for seed in (0, 1):
        env.reset(seed=seed)
        twin.reset(seed=seed)
        raw = twin.unwrapped
        pomdp = raw.functional_state()
        state = BeliefState(time=pomdp.time, pomdp=pomdp, belief=belief_wrapper(env).belief)
        for a in actions(env_id, env.action_space, seed, config["max_steps"]):
            noise = raw.draw_noise()
            f_flat, state, f_reward, f_term, f_info = apply(state, F.prepare_action(jnp.asarray(a),
                                                                                   fenv.action_space(params)),
                                                            noise, params)
            flat, reward, term, trunc, info = env.step(a)
            close(flat, f_flat, 1e-6, "observation")
            close(reward, f_reward, REWARD_TOL.get(env_id, 1e-6), "reward")
            for mine, theirs in zip(jax.tree.leaves(info["belief"]), jax.tree.leaves(state.belief)):
                close(mine, theirs, 1e-6, "belief")
            assert set(f_info) - set(info) <= ({"is_success"} if not trunc else set())  # at the end only
            for key in set(f_info) & set(info):
                close(info[key], f_info[key], 1e-6, key)
            assert term == bool(f_term) and trunc == bool(state.time >= params.max_steps_in_episode)
        assert trunc


@pytest.mark.parametrize("env_id", list(cagefree.BELIEF_IDS))
def test_fused_step_follows_the_two_call_path(env_id):
    """Same seeds and actions: the same observations, rewards, beliefs, info keys and value types."""
    config = CONFIG[env_id]
    fused, two_calls = gym.make(env_id, config=config), gym.make(env_id, config=config)
    belief_wrapper(two_calls).fused = False
    tol = TWO_CALL_TOL[env_id]
    for seed in (0, 1):
        (obs, info), (c_obs, c_info) = fused.reset(seed=seed), two_calls.reset(seed=seed)
        np.testing.assert_array_equal(obs, c_obs)
        for a in actions(env_id, fused.action_space, seed, config["max_steps"]):
            obs, reward, term, trunc, info = fused.step(a)
            c_obs, c_reward, c_term, c_trunc, c_info = two_calls.step(a)
            assert obs.dtype == c_obs.dtype == np.float32 and fused.observation_space.contains(obs)
            close(obs, c_obs, tol, "observation")
            close(reward, c_reward, max(tol, REWARD_TOL.get(env_id, 0.0)), "reward")
            assert (term, trunc) == (c_term, c_trunc)
            assert set(info) == set(c_info)
            for key, value in c_info.items():
                if key == "belief":
                    assert type(info[key]) is type(value)
                    for mine, theirs in zip(jax.tree.leaves(info[key]), jax.tree.leaves(value)):
                        assert mine.dtype == theirs.dtype
                        close(mine, theirs, tol, "belief")
                else:
                    assert type(info[key]) is type(value), (key, type(info[key]), type(value))
                    close(info[key], value, tol if key != "attitude_error" else 10 * tol, key)
        assert trunc


@pytest.mark.parametrize("env_id", list(cagefree.BELIEF_IDS))
def test_bad_actions_change_nothing_on_the_fused_path(env_id):
    config = CONFIG[env_id]
    env, clean = gym.make(env_id, config=config), gym.make(env_id, config=config)
    with pytest.raises(RuntimeError, match="reset"):
        belief_wrapper(env).step(env.action_space.sample())  # (gymnasium's OrderEnforcing would raise first)
    env.reset(seed=4)
    clean.reset(seed=4)
    space = env.action_space
    bad = ([np.zeros(2), np.nan, 1.5, -1, space.n] if isinstance(space, gym.spaces.Discrete)
           else [np.zeros(space.shape[0] + 1), np.full(space.shape, np.nan), np.full(space.shape, np.inf)])
    for action in bad:
        with pytest.raises(ValueError, match="shape|finite|integer|must be in"):
            env.step(action)
    good = actions(env_id, space, 4, config["max_steps"])
    for a in good:  # nothing was drawn or changed by the bad actions
        obs, reward, _, trunc, _ = env.step(a)
        c_obs, c_reward, *_ = clean.step(a)
        np.testing.assert_array_equal(obs, c_obs)
        assert reward == c_reward
    assert trunc
    with pytest.raises(RuntimeError, match="ended"):
        env.step(good[0])
    assert env.observation_space.contains(env.reset(seed=5)[0])


# -- the motion-communication first-lap fit: JAX float64 (what the filter runs) against SciPy ----------------

P = mc.MotionCommunicationParams()


def test_jax_first_lap_fit_reproduces_scipy():
    """40 first laps of the class env, M = 3 fits each: the SciPy fit (``fit_class_poses``, least squares with
    finite differences) and the filter's initial belief (``fit_class_poses_jax`` in float64, one compiled
    call). Residuals agree to 1e-6 (relative) and poses to 5e-4 (rad, m: SciPy stops at ftol = 1e-8 of the
    cost, along the fit's flat directions; measured ≤ 2.2e-4) except where a wrong class' fit has two local
    minima and the solvers pick different ones (the planar pose ambiguity: 1 fit in 90 measured); the true
    class' fit always agrees, and so do the initial beliefs' class probabilities (to 1e-6; 1e-3 where a wrong
    class' fit found the other minimum)."""
    raw = gym.make("cagefree/MotionCommunication-v0").unwrapped
    filt = mc.make_filter(mc.MotionCommunicationModel(P))
    fit = jax.jit(lambda pixels, visible: mc.fit_class_poses_jax(pixels, visible, P))
    agree, total = 0, 0
    for seed in range(40):
        obs, info = raw.reset(seed=seed)
        pixels, visible, _ = mc.split_raw_observation(obs, P)
        poses, residuals = mc.fit_class_poses(pixels, visible, P)
        with jax.enable_x64(True):
            poses_j, residuals_j = (np.asarray(v) for v in fit(jnp.asarray(pixels), jnp.asarray(visible)))
        relative = np.abs(residuals_j - residuals) / np.maximum(residuals, 1e-9)
        same = (relative < 1e-6) & (np.abs(poses_j - poses).max(axis=1) < 5e-4)
        assert same[info["true_class"]], (seed, relative, poses_j - poses)
        agree, total = agree + same.sum(), total + same.size
        belief, flat, metrics = filt.initial(obs)
        scipy_belief = mc.initial_belief(pixels, visible, P)
        np.testing.assert_allclose(mc.class_probabilities_np(belief.log_weights),  # weight_sigma = 100 px:
                                   mc.class_probabilities_np(scipy_belief.log_weights),  # 20 px² of residual
                                   atol=1e-6 if same.all() else 1e-3)                     # move them by 3e-4
        m = info["true_class"]
        np.testing.assert_allclose(belief.mean[m], np.asarray(scipy_belief.mean)[m], atol=5e-4)
        assert flat.dtype == np.float32 and isinstance(metrics["entropy"], float)
    assert agree >= 0.97 * total, (agree, total)
