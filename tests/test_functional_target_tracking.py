"""The functional RangeOnlyTracking and RangeOnlyTrackingBelief are the class env's and BeliefWrapper's MDPs:
lockstep under injected draws, and the same return and final worst-entropy distribution under a fixed policy."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cagefree.functional as F
from cagefree.models import target_tracking as tt
from functional_helpers import assert_same_mean, class_episodes, functional_episodes

ID = "cagefree/RangeOnlyTracking-v0"
BELIEF_ID = "cagefree/RangeOnlyTrackingBelief-v0"


class _Injected:
    """Stands in for the class env's NumPy generators: ``standard_normal`` returns the injected draw."""

    def __init__(self):
        self.draw = None

    def standard_normal(self, shape):
        assert self.draw.shape == shape
        return self.draw


def _lockstep_pair(env_id: str, config: dict, key):
    """The functional env reset from ``key`` and the class env (or BeliefWrapper) set to the same truth, its
    motion and sensor generators replaced by injectors."""
    env, params = F.make(env_id, config)
    obs, state = env.reset(key, params)
    truth = state.pomdp if env_id == BELIEF_ID else state
    cls = gym.make(env_id, config=config)
    c_obs, _ = cls.reset(seed=0)
    raw = cls.unwrapped
    np.testing.assert_allclose(raw._targets, np.asarray(truth.targets, np.float64), rtol=1e-7)  # fixed layout
    raw._robot = np.asarray(truth.robot, np.float64)
    raw._targets = np.asarray(truth.targets, np.float64)
    raw._motion_rng, raw._sensor_rng = _Injected(), _Injected()
    np.testing.assert_array_equal(np.asarray(obs), c_obs)
    return env, params, state, cls


@pytest.mark.parametrize("env_id", [ID, BELIEF_ID])
@pytest.mark.parametrize("x64, tol", [(True, 1e-9), (False, 1e-5)])
def test_lockstep_with_the_class_env(env_id, x64, tol):
    config = {"max_steps": 50}
    with jax.enable_x64(x64):
        key = jax.random.PRNGKey(3)
        env, params, state, cls = _lockstep_pair(env_id, config, key)
        raw = cls.unwrapped
        apply = jax.jit(env.apply)
        rng = np.random.default_rng(1)
        h_before = float(tt.information_cost(state.belief)) if env_id == BELIEF_ID else 0.0
        for k in range(50):
            u = rng.uniform(-2.5, 2.5, 2)  # also outside the box: both clip
            key, kn = jax.random.split(key)
            noise = env.sample_noise(kn, state, params)
            raw._motion_rng.draw, raw._sensor_rng.draw = (np.asarray(n, np.float64) for n in noise)
            c_obs, c_reward, c_term, c_trunc, c_info = cls.step(u)
            action = F.prepare_action(jnp.asarray(u), env.action_space(params))
            obs, state, reward, terminated, info = apply(state, action, noise, params)
            np.testing.assert_allclose(np.asarray(info["state"]), c_info["state"], rtol=tol, atol=tol)
            np.testing.assert_allclose(np.asarray(obs), c_obs, rtol=1e-5, atol=1e-5)
            assert obs.dtype == jnp.float32 and obs.shape == c_obs.shape
            assert bool(terminated) == c_term
            assert bool(state.time >= params.max_steps_in_episode) == c_trunc
            assert float(info["cost"]) == c_info["cost"] == 0.0
            if env_id == BELIEF_ID:
                # reward = h(b) − h(b⁺) − control: rounding scales with h(b) (≈ 1e5 at the prior), and the
                # functional reward is float32 (BeliefFunctionalEnv)
                scale = abs(c_reward) + h_before
                assert abs(float(reward) - c_reward) <= max(tol, 1e-7) * scale, (float(reward), c_reward)
                h_before = float(tt.information_cost(state.belief))
                np.testing.assert_allclose(float(info["worst_entropy"]), c_info["worst_entropy"], rtol=tol,
                                           atol=tol)
                for mine, theirs in zip(jax.tree_util.tree_leaves(state.belief),
                                        jax.tree_util.tree_leaves(c_info["belief"])):
                    np.testing.assert_allclose(np.asarray(mine), theirs, rtol=tol, atol=tol)
            else:
                np.testing.assert_allclose(float(reward), c_reward, rtol=tol, atol=tol)
        assert c_trunc  # 50 steps = max_steps


def _circle(t):
    """A circling velocity (2,) m/s at time t (s): radius ≈ 1.6 m, one lap per 5 s."""
    w = 2 * np.pi / 5.0
    return 1.0 * np.array([np.cos(w * t), np.sin(w * t)])


def test_return_and_final_worst_entropy_distribution_match_the_class_env():
    config = {"max_steps": 30}
    env, params = F.make(BELIEF_ID, config)

    def f_policy(key, obs):
        w = 2 * jnp.pi / 5.0
        return jnp.stack([jnp.cos(w * obs[-1]), jnp.sin(w * obs[-1])])

    f_ret, f_h = functional_episodes(env, params, f_policy, 128, seed=0, metric="worst_entropy",
                                     reduce=lambda v: v[-1])
    c_ret, c_h = class_episodes(gym.make(BELIEF_ID, config=config), lambda r, o: _circle(float(o[-1])), 16,
                                seed=0, metric="worst_entropy", reduce=lambda v: v[-1])
    assert_same_mean(f_ret, c_ret, "return")
    assert_same_mean(f_h, c_h, "final worst_entropy")
    assert f_h.std() > 1e-4 and f_ret.std() > 10.0  # the draws matter (the worst target stays near its prior)


def test_randomized_layout_follows_the_groups():
    config = {"randomize_layout": True, "max_steps": 5}
    env, params = F.make(ID, config)
    p = params.scenario
    layouts = jax.vmap(lambda k: env.reset(k, params)[1].targets)(jax.random.split(jax.random.PRNGKey(0), 256))
    layouts = np.asarray(layouts)
    first, second = layouts[:, :10], layouts[:, 10:]  # 20 targets in two groups of width 10
    assert first.min() >= 0 and first.max() <= 10 and second.min() >= 20 and second.max() <= 30
    np.testing.assert_allclose(layouts.mean(axis=(0, 1)), [15.0, 15.0], atol=0.3)
    assert not np.allclose(layouts[0], layouts[1])
    env, fixed_params = F.make(ID, {"max_steps": 5})
    fixed = np.asarray(env.reset(jax.random.PRNGKey(0), fixed_params)[1].targets)
    np.testing.assert_allclose(fixed, p.layout(np.random.default_rng(p.layout_seed)), rtol=1e-6)


@pytest.mark.parametrize("env_id", [ID, BELIEF_ID])
def test_spaces_are_the_class_envs(env_id):
    env, params = F.make(env_id, {"max_steps": 5})
    cls = gym.make(env_id, config={"max_steps": 5})
    for mine, theirs in ((env.observation_space(params), cls.observation_space),
                         (env.action_space(params), cls.action_space)):
        assert mine.shape == theirs.shape and mine.dtype == theirs.dtype
        np.testing.assert_array_equal(np.asarray(mine.low), theirs.low)
        np.testing.assert_array_equal(np.asarray(mine.high), theirs.high)
