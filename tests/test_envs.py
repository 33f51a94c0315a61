"""Every registered cagefree id: checkers, determinism, bad input, config, rendering."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

from conftest import PC

IDS = sorted(i for i in gym.registry if i.startswith("cagefree/"))


def test_ids_registered():
    assert PC in IDS
    env = gym.make("cagefree:" + PC)  # the form subprocess vector envs use
    env.close()


def _checked(env_id, **kwargs):
    """The env as users get it (belief ids keep their BeliefWrapper), minus gymnasium's own checker."""
    env = gym.make(env_id, disable_env_checker=True, **kwargs)
    return env.env if isinstance(env, gym.wrappers.OrderEnforcing) else env


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    env = _checked(env_id, render_mode="rgb_array")
    gym_check_env(env)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = _checked(env_id)
    check_env(env, warn=False)
    env.close()


def _rollout(env_id, seed, actions):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(np.append(obs, r))
        if term or trunc:
            break
    env.close()
    return np.concatenate(out)


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_determinism(env_id):
    space = gym.make(env_id).action_space
    space.seed(3)
    actions = [space.sample() for _ in range(30)]
    a, b = _rollout(env_id, 7, actions), _rollout(env_id, 7, actions)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, _rollout(env_id, 8, actions))


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_raise_and_env_stays_usable(env_id):
    env = gym.make(env_id)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(env.action_space.sample())
    env.reset(seed=0)
    if isinstance(env.action_space, gym.spaces.Discrete):
        n = env.action_space.n
        for bad in (np.zeros(2), np.nan, np.inf, 1.5, -1, n, "3"):
            with pytest.raises(ValueError, match="integer|must be in"):
                env.step(bad)
        obs, *_ = env.step(np.int64(n - 1))
        assert env.observation_space.contains(obs)
        return
    shape = env.action_space.shape
    with pytest.raises(ValueError, match=r"shape"):
        env.step(np.zeros(shape[0] + 1))
    bad = np.zeros(shape)
    bad[0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        env.step(bad)
    bad[0] = np.inf
    with pytest.raises(ValueError, match="finite"):
        env.step(bad)
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    env.close()


def test_out_of_box_actions_are_clipped():
    env = gym.make(PC)
    env.reset(seed=1)
    o1, r1, *_ = env.step(np.array([100.0, -100.0]))
    env.reset(seed=1)
    o2, r2, *_ = env.step(env.action_space.high * np.array([1, -1], np.float32))
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2


def test_config_and_unknown_keys():
    env = gym.make(PC, config={"kl": 7.78, "max_steps": 5})
    assert env.unwrapped.params.kl == 7.78
    assert env.unwrapped.model.params is env.unwrapped.params
    with pytest.raises(ValueError, match="allowed keys.*kl"):
        gym.make(PC, config={"kll": 1.0})
    with pytest.raises(ValueError, match="kl"):
        gym.make(PC, config={"kl": -1.0})


def test_info_and_episode_end():
    env = gym.make(PC, config={"max_steps": 5})
    env.reset(seed=0)
    for k in range(5):
        obs, r, term, trunc, info = env.step(np.zeros(2))
        for key in ("cost", "min_separation", "separation", "tracking_error", "state"):
            assert key in info
        assert info["cost"] in (0.0, 1.0)
        assert r <= 0.0
    assert trunc and not term and "is_success" in info
    assert obs[6] == pytest.approx(0.5)


def test_terminate_on_collision():
    env = gym.make(PC, config={"terminate_on_collision": True, "pedestrian_start_low": [0.3, 0.0],
                               "pedestrian_start_high": [0.31, 0.01], "kl": 0.0})
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.zeros(2))
    assert term and info["cost"] == 1.0 and info["is_success"] is False


@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_render(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something was drawn
    env.close()
