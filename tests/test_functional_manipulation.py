"""The functional ObjectManipulation is the class env's MDP: lockstep under injected sensor noise against the class
env on the same explicit-Euler truth (``physics="euler"``) and against its pymunk truth, the same return and
final residual-norm distribution under a fixed feedback policy (random plates), and the belief id through
``BeliefFunctionalEnv`` against ``BeliefWrapper``."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cagefree.functional as F
from cagefree.models import manipulation as mp
from functional_helpers import assert_same_mean, class_episodes, functional_episodes

ID = "cagefree/ObjectManipulation-v0"
BELIEF_ID = "cagefree/ObjectManipulationBelief-v0"
GOAL = np.asarray(mp.ManipulationParams().goal)


class _InjectedNoise:
    """Stands in for the class env's sensor generator: ``standard_normal`` returns the functional env's draw."""

    draw: np.ndarray

    def standard_normal(self, size):
        assert self.draw.shape == (size,)
        return self.draw


def _state_close(a, b, tol):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    e = a - b
    e[2] = mp.angle_error(a[2], b[2], np)  # θ ∈ [0, 2π) on both sides; near 0 ≡ 2π the wrap may differ
    assert np.all(np.abs(e) <= tol * (1.0 + np.abs(b))), (e, a, b)


def _class_env_at(state, noise, config):
    """The class env (reset, then its truth overwritten with the functional env's ``state`` and its reset
    reading's noise) and that reset observation."""
    cls = gym.make(ID, config=config).unwrapped
    cls.reset(seed=0)
    x0 = np.asarray(state.x, np.float64)
    cls._state, cls._plate = x0.copy(), x0[6:].copy()
    cls._accel = mp.com_acceleration(x0, np.zeros(3), np)  # u = 0 before the first step
    if cls.params.physics == "pymunk":
        cls._build_space(x0)
    cls._sensor_rng = _InjectedNoise()
    cls._sensor_rng.draw = np.asarray(noise, np.float64)
    return cls, cls._obs()


LOCKSTEP = {"max_steps": 50, "randomize_parameters": True}  # the functional env ignores ``physics``


@pytest.fixture(scope="module")
def lockstep_env():
    """The functional env, its params and its jitted reset and apply per x64 flag (compiled once per dtype;
    one jit object per flag: a jitted function traced under one flag fails to lower under the other)."""
    env, params = F.make(ID, LOCKSTEP)
    return env, params, {x64: (jax.jit(env.reset), jax.jit(env.apply)) for x64 in (False, True)}


def _lockstep(lockstep_env, physics: str, x64: bool, tol: float):
    env, params, jits = lockstep_env
    reset, apply = jits[x64]
    config = {**LOCKSTEP, "physics": physics}
    with jax.enable_x64(x64):
        key = jax.random.PRNGKey(3)
        obs, state = reset(key, params)
        noise0 = env.sample_noise(jax.random.split(key)[1], state, params)  # the reset reading's draw
        cls, c_obs = _class_env_at(state, noise0, config)
        np.testing.assert_allclose(np.asarray(obs), c_obs, rtol=1e-5, atol=1e-5)
        rng = np.random.default_rng(1)
        moved = 0.0
        keys = jax.random.split(key, params.max_steps_in_episode)
        for k in range(params.max_steps_in_episode):
            u = rng.uniform(-3.5, 3.5, 3).astype(np.float32)  # also outside the box: both clip
            noise = env.sample_noise(keys[k], state, params)
            cls._sensor_rng.draw = np.asarray(noise, np.float64)
            c_obs, c_reward, c_term, c_trunc, c_info = cls.step(u)
            obs, state, reward, terminated, info = apply(state, jnp.clip(jnp.asarray(u), -3.0, 3.0),
                                                         noise, params)
            _state_close(info["state"], c_info["state"], tol)
            np.testing.assert_allclose(float(reward), c_reward, rtol=tol, atol=tol)
            np.testing.assert_allclose(np.asarray(obs), c_obs, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(float(info["residual_norm"]), c_info["residual_norm"], rtol=tol, atol=tol)
            assert float(info["cost"]) == c_info["cost"] == 0.0
            assert bool(terminated) == c_term
            assert bool(state.time >= params.max_steps_in_episode) == c_trunc
            moved = max(moved, float(np.abs(c_info["state"][3:6]).max()))
        assert bool(info["is_success"]) == c_info["is_success"]
        assert moved > 0.5  # the plate did move and turn


@pytest.mark.parametrize("x64, tol", [(True, 1e-9), (False, 1e-5)])
def test_lockstep_with_the_class_env_on_the_euler_truth(lockstep_env, x64, tol):
    _lockstep(lockstep_env, "euler", x64, tol)


def test_lockstep_with_the_class_env_on_the_pymunk_truth(lockstep_env):
    """pymunk's body is the Euler ODE to the 1e-9 of ``test_manipulation.test_pymunk_matches_the_model``."""
    _lockstep(lockstep_env, "pymunk", True, 1e-9)


def test_random_plates_have_the_class_envs_distribution():
    p = mp.ManipulationParams(random_min_mass=5.5, prior_variance=(1.0,) * 6 + (4.0, 1.0, 1.0, 1.0, 25.0))
    f = np.asarray(jax.jit(jax.vmap(p.sample_parameters))(jax.random.split(jax.random.PRNGKey(0), 4096)))
    rng = np.random.default_rng(0)
    c = np.array([p.draw_parameters(rng) for _ in range(1024)])
    low, high = p._parameter_bounds()
    for draws in (f, c):
        assert np.all(draws[:, :4] >= low[:4]) and np.all(draws[:, :4] <= high[:4])
        assert np.all(draws[:, 4] >= 0.0) and np.all(draws[:, 4] <= draws[:, 0] / p.dtc)
    for i, name in enumerate(("mass", "moment", "rx", "ry", "friction")):
        assert_same_mean(f[:, i], c[:, i], name)
    assert f[:, 0].mean() > 6.5  # the truncation at 5.5 kg shifted the mass (prior mean 6): the test could fail


def _controller(xp):
    """The authors' position controller on the noisy reading (a feedback policy: the sensor noise matters)."""
    def policy(_, obs):
        f = -(obs[:2] - GOAL[:2])
        tau = -0.5 * mp.angle_error(obs[2], GOAL[2], xp)
        return xp.clip(xp.concatenate([f, xp.reshape(tau, (1,))]), -3.0, 3.0).astype(np.float32)
    return policy


def _final(values):
    return values[-1]


def test_return_and_final_residual_norm_distribution_match_the_class_env():
    config = {"max_steps": 20, "randomize_parameters": True}
    env, params = F.make(ID, config)
    f_ret, f_res = functional_episodes(env, params, _controller(jnp), 256, seed=0, metric="residual_norm",
                                       reduce=_final)
    c_ret, c_res = class_episodes(gym.make(ID, config=config), _controller(np), 32, seed=0,
                                  metric="residual_norm", reduce=_final)
    assert_same_mean(f_ret, c_ret, "return")
    assert_same_mean(f_res, c_res, "final residual_norm")
    assert f_res.std() > 0.05 and f_ret.std() > 1.0  # random plates and noise matter: the test could fail


def _belief_policy(_, obs):
    """The position controller on the belief mean, obs[:11]."""
    return mp.position_controller(jnp.asarray(obs[:mp.STATE_DIM]), mp.ManipulationParams())


def test_belief_id_distribution_matches_the_belief_wrapper():
    config = {"max_steps": 8, "randomize_parameters": True}
    env, params = F.make(BELIEF_ID, config)
    assert env.observation_space(params).shape == (mp.FLAT_DIM + 1,)
    f_ret, f_res = functional_episodes(env, params, _belief_policy, 64, seed=0, metric="residual_norm",
                                       reduce=_final)
    c_ret, c_res = class_episodes(gym.make(BELIEF_ID, config=config),
                                  lambda r, o: np.asarray(_belief_policy(r, o), np.float32), 16, seed=0,
                                  metric="residual_norm", reduce=_final)
    assert_same_mean(f_ret, c_ret, "belief return")
    assert_same_mean(f_res, c_res, "final residual_norm")
    assert f_res.std() > 0.01
