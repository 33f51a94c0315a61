"""Bad input loses nothing: a reset or step that raises leaves every env usable; seeds are checked (NumPy
integers accepted); actions must be real numbers."""
import gymnasium as gym
import numpy as np
import pytest

import cagefree

ALL_IDS = sorted([*cagefree.ENV_IDS, *cagefree.BELIEF_IDS])
FAST = {"max_steps": 3}


def _make(env_id):
    config = {} if "Highway" in env_id else FAST
    return gym.make(env_id, config=config)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_failed_first_reset_leaves_env_usable(env_id):
    env = _make(env_id)
    for bad in (-1, 2.5, True, "0", 2**64):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=bad)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())
    obs, _ = env.reset(seed=np.int64(0))
    obs_int, _ = _make(env_id).reset(seed=0)
    np.testing.assert_array_equal(obs, obs_int)  # a NumPy integer seed is the same seed
    for _ in range(2):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.isfinite(reward)
        if terminated or truncated:
            break
    env.close()


@pytest.mark.parametrize("env_id", ["cagefree/PedestrianCrossing-v0", "cagefree/RangeOnlyTrackingBelief-v0"])
def test_failed_reset_mid_run_refuses_step_until_next_reset(env_id):
    env = _make(env_id)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=1, options={"bogus": 1})
    with pytest.raises(RuntimeError, match="reset"):  # not a step of a half-reset episode
        env.step(env.action_space.sample())
    with pytest.raises(ValueError, match="reset options must be a dict"):
        env.reset(seed=1, options=[1])
    env.reset(seed=1, options={})  # what vector envs pass
    env.step(env.action_space.sample())


def test_bad_action_loses_nothing():
    env = _make("cagefree/PedestrianCrossing-v0")
    env.reset(seed=0)
    ref = _make("cagefree/PedestrianCrossing-v0")
    ref.reset(seed=0)
    for bad in (np.full(2, np.nan), np.zeros(3), "ab"):
        with pytest.raises(ValueError):
            env.step(bad)
    a = np.array([0.5, -0.1], np.float32)
    np.testing.assert_array_equal(env.step(a)[0], ref.step(a)[0])


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_actions_must_be_real_numbers(env_id):
    """Complex, bool, string and object arrays are refused, not cast (imaginary parts dropped, "1" read as 1)."""
    env = _make(env_id)
    env.reset(seed=0)
    good = np.asarray(env.action_space.sample())
    for bad in (good.astype(np.complex128) + 1j, np.ones(good.shape, bool), good.astype(str), good.astype(object)):
        with pytest.raises(ValueError, match="real numbers|integer"):
            env.step(bad)
    env.step(good)  # the refused actions changed nothing
    env.close()
