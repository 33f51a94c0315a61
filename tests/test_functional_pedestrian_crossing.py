"""The functional PedestrianCrossing is the class env's MDP: lockstep under injected noise, and the same return
and min-separation distribution under a fixed policy."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cagefree.functional as F
from functional_helpers import assert_same_mean, class_episodes, functional_episodes

ID = "cagefree/PedestrianCrossing-v0"


@pytest.mark.parametrize("x64, tol", [(True, 1e-9), (False, 1e-5)])
def test_lockstep_with_the_class_env(x64, tol):
    config = {"kl": 7.78, "max_steps": 50}
    with jax.enable_x64(x64):
        env, params = F.make(ID, config)
        key = jax.random.PRNGKey(3)
        obs, state = env.reset(key, params)
        cls = gym.make(ID, config=config).unwrapped
        cls.reset(seed=0)
        cls._state = np.asarray(state.x, np.float64)
        cls._min_separation = float(state.min_separation)
        rng = np.random.default_rng(1)
        for k in range(50):
            u = rng.uniform(-3.5, 3.5, 2)  # also outside the box: both clip
            key, kn = jax.random.split(key)
            noise = env.sample_noise(kn, state, params)
            cls._noise[k] = np.asarray(noise, np.float64)
            c_obs, c_reward, c_term, c_trunc, c_info = cls.step(u)
            action = F.prepare_action(jnp.asarray(u), env.action_space(params))
            obs, state, reward, terminated, info = env.apply(state, action, noise, params)
            np.testing.assert_allclose(np.asarray(info["state"]), c_info["state"], rtol=tol, atol=tol)
            np.testing.assert_allclose(float(reward), c_reward, rtol=tol, atol=tol)
            np.testing.assert_allclose(np.asarray(obs), c_obs, rtol=1e-5, atol=1e-5)
            assert bool(terminated) == c_term
            assert bool(state.time >= params.max_steps_in_episode) == c_trunc
            for name in ("cost", "min_separation", "tracking_error"):
                np.testing.assert_allclose(float(info[name]), c_info[name], rtol=tol, atol=tol)


def test_return_and_min_separation_distribution_match_the_class_env():
    config = {"kl": 32.02, "max_steps": 40}
    env, params = F.make(ID, config)
    straight = np.array([0.0, 0.0], np.float32)  # coast on the reference line: collisions vary with the noise
    f_ret, f_sep = functional_episodes(env, params, lambda k, o: jnp.asarray(straight), 256, seed=0,
                                       metric="min_separation")
    c_ret, c_sep = class_episodes(gym.make(ID, config=config), lambda r, o: straight, 32, seed=0,
                                  metric="min_separation")
    assert_same_mean(f_ret, c_ret, "return")
    assert_same_mean(f_sep, c_sep, "min_separation")
    assert f_sep.std() > 0.01  # the noise matters: the test could fail
