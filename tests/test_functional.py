"""Every functional env: gymnax interface under jit/vmap/scan, seeded determinism, auto-reset, config validation,
and the Gymnasium / SB3 vector adapters with their action checks."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnax.environments.environment import Environment


import cagefree.functional as F

IDS = F.ids()
MAX_STEPS = 3


def test_every_thesis_id_has_a_functional_env():
    from cagefree import BELIEF_IDS, ENV_IDS

    thesis = [i for i in ENV_IDS if "Highway" not in i] + list(BELIEF_IDS)
    assert sorted(IDS) == sorted(thesis)


@pytest.fixture(scope="module", params=IDS)
def rollout(request):
    """(env, params, compiled rollout of 4 envs over 2·MAX_STEPS + 1 steps with random actions)."""
    env, params = F.make(request.param, {"max_steps": MAX_STEPS})

    def run(key):
        keys = jax.random.split(key, 4)
        obs, state = jax.vmap(env.reset, (0, None))(keys, params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            action = jax.vmap(env.action_space(params).sample)(jax.random.split(ka, 4))
            out = jax.vmap(env.step, (0, 0, 0, None))(jax.random.split(ks, 4), state, action, params)
            obs, state, reward, terminated, truncated, info = out
            return state, (obs, reward, terminated, truncated, state.time, info["final_observation"])

        return obs, jax.lax.scan(body, state, jax.random.split(key, 2 * MAX_STEPS + 1))[1]

    return request.param, env, params, jax.jit(run)


def test_gymnax_interface_jit_vmap_scan(rollout):
    env_id, env, params, run = rollout
    assert isinstance(env, Environment)
    first, (obs, reward, terminated, truncated, time, final) = run(jax.random.PRNGKey(0))
    space = env.observation_space(params)
    assert first.shape == (4, *space.shape) and obs.shape == (2 * MAX_STEPS + 1, 4, *space.shape)
    assert first.dtype == obs.dtype == jnp.float32 and reward.dtype == jnp.float32
    assert np.isfinite(np.asarray(obs)).all() and np.isfinite(np.asarray(reward)).all()
    # truncation at max_steps, then auto-reset: a fresh episode starts at time 0 with a new observation
    ended = np.asarray(terminated | truncated)
    assert ended[MAX_STEPS - 1].all() or np.asarray(terminated).any()
    assert (np.asarray(time)[ended] == 0).all()
    assert not np.allclose(np.asarray(final)[ended], np.asarray(obs)[ended])


def test_seeded_determinism(rollout):
    _, _, _, run = rollout
    a, b, c = run(jax.random.PRNGKey(1)), run(jax.random.PRNGKey(1)), run(jax.random.PRNGKey(2))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a[1][0]), np.asarray(c[1][0]))


def test_make_validates_ids_and_config():
    with pytest.raises(ValueError, match="no functional env"):
        F.make("cagefree/HighwayFast-v0")
    with pytest.raises(ValueError, match="unknown config key"):
        F.make(IDS[0], {"not_a_key": 1})
    with pytest.raises(ValueError, match="max_steps"):
        F.make(IDS[0], {"max_steps": -1})


@pytest.mark.parametrize("env_id", IDS)
def test_vector_entry_point_steps_numpy_and_checks_actions(env_id):
    venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point",
                        config={"max_steps": MAX_STEPS})
    assert isinstance(venv, F.FunctionalVectorEnv)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == venv.observation_space.shape and obs.dtype == np.float32
    again, _ = venv.reset(seed=0)
    np.testing.assert_array_equal(obs, again)
    venv.action_space.seed(0)
    for _ in range(MAX_STEPS):
        obs, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
    assert truncated.all() and info["_final_obs"].all() and info["final_obs"].shape == obs.shape
    assert reward.shape == (3,) and np.isfinite(reward).all()
    assert "cost" in info and info["cost"].shape[0] == 3
    good = venv.action_space.sample()
    bad_shape = good[:2]
    with pytest.raises(ValueError, match="shape"):
        venv.step(bad_shape)
    if isinstance(venv.single_action_space, gym.spaces.Discrete):
        with pytest.raises(ValueError, match="integers in"):
            venv.step(np.array([0, 1, venv.single_action_space.n]))
    else:
        with pytest.raises(ValueError, match="finite"):
            venv.step(np.where(np.arange(good.size).reshape(good.shape) == 1, np.nan, good))


def test_vector_env_refuses_bad_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        F.FunctionalVectorEnv(IDS[0], 0)
    with pytest.raises(ValueError, match="render"):
        gym.make_vec(IDS[0], num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array")
    venv = F.FunctionalVectorEnv(IDS[0], 2)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(venv.action_space.sample())
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=-1)
    with pytest.raises(ValueError, match="options"):
        venv.reset(options={"x": 1})


def _same_steps(env_id, config, n, max_resets, steps, x64, atol):
    """``step_batch`` with ``max_resets`` against gymnax's ``vmap(env.step)`` from the same keys and states."""
    with jax.enable_x64(x64):
        env, params = F.make(env_id, config)
        space = env.action_space(params)
        key = jax.random.PRNGKey(0)
        _, state = jax.vmap(env.reset, (0, None))(jax.random.split(key, n), params)
        gymnax_step = jax.jit(lambda k, s, a: jax.vmap(env.step, (0, 0, 0, None))(k, s, a, params))
        sparse_step = jax.jit(lambda k, s, a: F.step_batch(env, k, s, a, params, max_resets))
        ended = 0
        for _ in range(steps):
            key, ka, ks = jax.random.split(key, 3)
            action, keys = jax.vmap(space.sample)(jax.random.split(ka, n)), jax.random.split(ks, n)
            ref, out = gymnax_step(keys, state, action), sparse_step(keys, state, action)
            for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(out)):
                np.testing.assert_allclose(np.asarray(b, np.float64), np.asarray(a, np.float64), rtol=0, atol=atol)
            ended += int(np.sum(ref[3] | ref[4]))
            state = ref[1]
        assert ended >= n  # every env reset at least once, more than max_resets of them in one step


def test_step_batch_resets_only_the_ended_envs_and_equals_gymnax_step():
    # all 64 envs end together every 5 steps: 8 rounds of 8 resets
    _same_steps("cagefree/PedestrianCrossing-v0", {"max_steps": 5}, 64, 8, 11, x64=False, atol=0.0)
    # the costly first-lap fit (float64: the float32 fit's rounding depends on the batch it runs in)
    _same_steps("cagefree/MotionCommunicationBelief-v0", {"max_steps": 2}, 4, 3, 3, x64=True, atol=1e-6)
    with pytest.raises(ValueError, match="max_resets"):
        F.step_batch(None, None, None, None, None, 0)
    with pytest.raises(ValueError, match="max_resets"):
        F.FunctionalVectorEnv(IDS[0], 2, max_resets=1.5)
    assert F.FunctionalVectorEnv("cagefree/MotionCommunicationBelief-v0", 64).max_resets == 4
    assert F.FunctionalVectorEnv("cagefree/PedestrianCrossing-v0", 64).max_resets is None


def test_sb3_ppo_trains_on_the_functional_vec_env():
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    torch.set_num_threads(1)
    venv = VecMonitor(F.sb3_vec_env("cagefree/PedestrianCrossing-v0", 64, seed=0, config={"max_steps": 40}))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=512, n_epochs=2, seed=0).learn(20_480)
    assert model.num_timesteps >= 20_000
    assert len(model.ep_info_buffer) > 0  # episodes ended and were reported through terminal_observation
