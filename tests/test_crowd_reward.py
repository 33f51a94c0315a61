"""The crowd-navigation reward option: the thesis' reward unchanged (default), CrowdNav's reward
(``reward="crowdnav"``: values, termination) in the class and the functional envs alike, CrowdNav's metrics."""
import math

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cagefree  # noqa: F401
from cagefree.functional.crowd_navigation import CrowdIntersection, CrowdNavigation
from cagefree.models import crowd_navigation as cn
from cagefree.models.crowd_synthetic import SyntheticCrowdParams, synthetic_crowd
from test_functional_crowd_navigation import _paired_start

NAV, CROSS = "cagefree/CrowdNavigation-v0", "cagefree/CrowdIntersection-v0"
CROWDNAV = {"reward": "crowdnav"}
METRICS = ("success", "time_to_goal", "discomfort", "collision")


def _returns(env_id, config):
    env = gym.make(env_id, config={"max_steps": 30, **config})
    env.reset(seed=11)
    rng = np.random.default_rng(4)
    return [env.step(rng.uniform(-3, 3, 2))[1] for _ in range(30)]


@pytest.mark.parametrize("env_id, total, last", [
    (NAV, -2.754148003630304, -0.1359484738648078),           # the values before the option existed
    (CROSS, -6.7692929948184055, -1.1688544217637087),
])
def test_default_reward_is_the_thesis_reward_unchanged(env_id, total, last):
    rewards = _returns(env_id, {})
    assert sum(rewards) == total and rewards[-1] == last
    assert _returns(env_id, {"reward": "thesis"}) == rewards


def test_crowdnav_reward_values():
    p = cn.CrowdNavigationParams(reward="crowdnav")
    for xp in (np, jnp):
        reward = lambda distance, goal: float(cn.crowdnav_reward(distance, goal, p, xp))  # noqa: E731
        assert reward(0.39, 5.0) == -0.25                   # centre distance < 0.4 m: a collision
        assert reward(0.39, 0.1) == -0.25                   # a collision counts before the goal
        assert reward(1.0, 0.19) == 1.0                     # within goal_radius 0.2 m of the goal
        assert reward(math.inf, 0.19) == 1.0                # no pedestrians
        assert reward(0.5, 5.0) == pytest.approx((0.1 - 0.2) * 0.5 * 0.1)  # gap 0.1 m < 0.2 m: discomfort
        assert reward(0.61, 5.0) == 0.0 and reward(math.inf, 5.0) == 0.0
        assert bool(cn.crowdnav_terminated(0.39, 5.0, p, xp)) and bool(cn.crowdnav_terminated(1.0, 0.1, p, xp))
        assert not bool(cn.crowdnav_terminated(0.5, 5.0, p, xp))
        assert not bool(cn.crowdnav_terminated(0.1, 0.1, cn.CrowdNavigationParams(), xp))  # thesis: never


def _class_env_at(config, robot, pedestrian=None):
    """The class intersection env after reset with the robot at ``robot`` (px, py, vx, vy) and, if given, the
    pedestrian held at ``pedestrian``."""
    env = gym.make(CROSS, config={**CROWDNAV, **config}).unwrapped
    env.reset(seed=0)
    env._x = np.asarray(robot, np.float64)
    if pedestrian is not None:
        env._others = np.asarray([pedestrian], np.float64)
    return env


def test_crowdnav_collision_and_goal_end_the_class_episode():
    env = _class_env_at({}, (0.0, 0.0, 0.0, 0.0), pedestrian=(0.1, 0.0))
    _, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert reward == -0.25 and terminated and not truncated and info["collision"] == 1.0
    assert not info["is_success"] and info["success"] == 0.0 and info["time_to_goal"] == math.inf
    with pytest.raises(RuntimeError, match="ended"):
        env.step(np.zeros(2))
    env = _class_env_at({}, (4.95, 0.0, 0.0, 0.0))
    _, reward, terminated, _, info = env.step(np.zeros(2))
    assert reward == 1.0 and terminated and info["is_success"] and info["success"] == 1.0
    assert info["time_to_goal"] == pytest.approx(0.1)
    env = _class_env_at({}, (0.0, 0.0, 0.0, 0.0), pedestrian=(0.5, 0.0))  # gap 0.1 m
    _, reward, terminated, _, info = env.step(np.zeros(2))
    assert reward == pytest.approx(-0.005) and not terminated and info["discomfort"] == 1.0


def _policy(obs, speed=1.5):
    """Toward the goal at ``speed`` m/s (a P controller on the velocity, m/s²)."""
    d = obs[4:6] - obs[:2]
    return 2.0 * (speed * d / np.linalg.norm(d) - obs[2:4])


def _lockstep(env, env_id, config, crowds=None, steps=100, key=3):
    """Class env and functional env on the same pedestrians (as tests/test_functional_crowd_navigation.py);
    -> the episode's final info (class env)."""
    with jax.enable_x64(True):
        params, _, state, cls, noises = _paired_start(env, env_id, config, key, steps, crowds)
        apply = jax.jit(env.apply)
        c_obs = cls._obs()
        for i in range(steps):
            u = _policy(c_obs.astype(np.float64))
            c_obs, c_reward, c_term, c_trunc, c_info = cls.step(u)
            noise = () if noises is None else jnp.asarray(noises[i])
            _, state, reward, terminated, info = apply(state, jnp.asarray(u), noise, params)
            np.testing.assert_allclose(float(reward), c_reward, rtol=1e-9, atol=1e-9)
            assert bool(terminated) == c_term
            for name in METRICS:
                np.testing.assert_allclose(float(info[name]), c_info[name], rtol=1e-9, atol=1e-9, err_msg=name)
            if c_term or c_trunc:
                return c_info, c_reward, c_term
        raise AssertionError("the episode did not end")


@pytest.mark.parametrize("reward", ["crowdnav", "thesis"])
def test_class_and_functional_env_agree_in_lockstep(reward):
    outcomes = []
    for seed in (5, 6, 7):
        crowd = synthetic_crowd(np.random.default_rng(seed), SyntheticCrowdParams(), 25)
        info, last, terminated = _lockstep(CrowdNavigation(bank_size=None), NAV, {"reward": reward},
                                           crowds=jnp.asarray(crowd[None], float))
        outcomes.append((info["collision"], info["success"], terminated, last))
    info, last, terminated = _lockstep(CrowdIntersection(), CROSS, {"reward": reward, "crossing_start": (0.0, -2.5)},
                                       steps=100)
    outcomes.append((info["collision"], info["success"], terminated, last))
    print(outcomes)
    if reward == "crowdnav":  # both endings happen, and end the episode with their reward
        assert any(c and t and r == -0.25 for c, _, t, r in outcomes)
        assert any(s and t and r == 1.0 for _, s, t, r in outcomes)
    else:
        assert not any(t for *_, t, _ in outcomes)


@pytest.mark.parametrize("env_id", [NAV, CROSS])
def test_check_env_and_bad_option(env_id):
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make(env_id, config=CROWDNAV).unwrapped, skip_render_check=True)
    with pytest.raises(ValueError, match=r"reward.*'thesis'.*'crowdnav'"):
        gym.make(env_id, config={"reward": "crowd_nav"})
    with pytest.raises(ValueError, match="reward"):
        CrowdNavigation().make_params({"reward": "sparse"})


def test_crowdnav_metrics_are_episode_metrics():
    for env_id in (NAV, CROSS):
        metrics = gym.make(env_id).unwrapped.episode_metrics
        assert {"success", "time_to_goal", "discomfort", "collision"} <= set(metrics)


def test_time_to_goal_episode_metric_is_nan_when_never_reached():
    from cagefree.evaluation import reduce_metric

    assert math.isnan(reduce_metric([math.inf, math.inf], "final_finite"))
    assert reduce_metric([math.inf, 2.5], "final_finite") == 2.5
