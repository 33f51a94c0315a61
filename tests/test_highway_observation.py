"""The highway adapter's options for learned policies: highway-env's own (relative, normalised) observation
and its DiscreteMetaAction; info from the true scene in every mode; the planners refuse them."""
import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("highway_env")

import cagefree  # noqa: E402,F401
from cagefree.agents import make  # noqa: E402

FAST, CROSSING = "cagefree/HighwayFast-v0", "cagefree/HighwayIntersection-v0"
MODES = [{}, {"observation": "relative"}, {"action": "discrete_meta"},
         {"observation": "relative", "action": "discrete_meta"}]


@pytest.mark.parametrize("config", MODES, ids=str)
def test_check_env_passes_in_every_mode(config):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(FAST, config={**config, "duration": 4})
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("env_id", [FAST, CROSSING])
def test_relative_observation_is_highway_envs_and_inside_its_space(env_id):
    env = gym.make(env_id, config={"observation": "relative", "vehicles": 4})
    space = env.observation_space
    observation_type = env.unwrapped.highway.unwrapped.observation_type.observation_types[0]  # (relative, absolute)
    features = len(observation_type.features)
    assert space.shape == (4 * features,) and np.all(space.low == -1) and np.all(space.high == 1)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(8):
        assert obs in space
        if env_id == FAST:  # (intersection-v2 spawns vehicles after it observes)
            np.testing.assert_array_equal(obs, observation_type.observe().ravel())  # highway-env's own, flattened
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2))
        if terminated or truncated:
            break
    assert obs in space
    assert not observation_type.absolute and observation_type.normalize and observation_type.clip
    env.close()


def _episode(env_id, config, seed, actions):
    env = gym.make(env_id, config=config)
    _, info = env.reset(seed=seed)
    infos, rewards = [info], []
    for a in actions:
        _, reward, terminated, truncated, info = env.step(a)
        infos.append(info)
        rewards.append(reward)
        if terminated or truncated:
            break
    env.close()
    return infos, rewards


@pytest.mark.parametrize("env_id", [FAST, CROSSING])
def test_info_is_the_same_in_both_observation_modes(env_id):
    actions = np.random.default_rng(1).uniform(-1, 1, (10, 2))
    absolute, r_abs = _episode(env_id, {}, 7, actions)
    relative, r_rel = _episode(env_id, {"observation": "relative"}, 7, actions)
    assert r_abs == r_rel and len(absolute) == len(relative) > 2
    for a, b in zip(absolute, relative):
        assert a.keys() == b.keys()
        for key in ("speed", "crashed", "cost", "stage_cost"):
            assert a[key] == b[key], key
        np.testing.assert_array_equal(a["state"], b["state"])


def test_discrete_meta_action_drives_with_highway_envs_actions():
    env = gym.make(FAST, config={"action": "discrete_meta", "observation": "relative"})
    assert env.action_space == gym.spaces.Discrete(5)
    env.reset(seed=0)
    speeds = []
    for _ in range(3):
        *_, info = env.step(3)  # FASTER
        speeds.append(info["speed"])
        assert np.isfinite(info["stage_cost"])
    assert speeds[-1] > 25.0  # highway-env's MDPVehicle speeds up a target speed per FASTER
    with pytest.raises(ValueError, match="action"):
        env.step(7)
    env.close()


def test_bad_option_values_raise_naming_the_allowed_ones():
    with pytest.raises(ValueError, match=r"observation.*'absolute'.*'relative'"):
        gym.make(FAST, config={"observation": "normalised"})
    with pytest.raises(ValueError, match=r"action.*'continuous'.*'discrete_meta'"):
        gym.make(FAST, config={"action": "discrete"})
    with pytest.raises(ValueError, match="sets highway-env's.*observation= one of"):
        gym.make(FAST, config={"observation": {"type": "Kinematics"}})


@pytest.mark.parametrize("config", MODES[1:], ids=str)
def test_planners_refuse_the_options(config):
    env = gym.make(FAST, config=config)
    with pytest.raises(ValueError, match=r"observation=.*action=.*observation='absolute', action='continuous'"):
        make("ilqg", env)
    env.close()
    make("ilqg", gym.make(FAST, config={"vehicles": 2, "reference_points": 3}), horizon_steps=3)  # the defaults build


@pytest.mark.parametrize("config", MODES[1:], ids=str)
def test_model_free_agents_run_on_the_options(config):
    """Random (and any model-free agent) never reads the planners' model, which these configs lack."""
    from cagefree.evaluation import run_episode

    env = gym.make(FAST, config={**config, "vehicles": 2})
    agent = make("random", env)
    agent.check_compatible(env)
    row = run_episode(agent, env, seed=0, max_steps=2)
    assert row["length"] == 2 and row["failed_mean"] == 0.0
    env.close()
