"""The functional crowd-navigation envs are the class envs' MDPs: lockstep on the same pedestrians (replayed,
synthetic and the crossing pedestrian injected into the class env), the same return and min-distance
distribution under a fixed policy, and the JAX social-force crowd against the NumPy one."""
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cagefree.functional as F
from cagefree.functional.crowd_navigation import CrowdIntersection, CrowdNavigation
from cagefree.models import crowd_navigation as cn
from cagefree.models.crowd_synthetic import SyntheticCrowdParams, synthetic_crowd, synthetic_crowd_bank
from functional_helpers import assert_same_mean, class_episodes, functional_episodes

NAV, CROSS = "cagefree/CrowdNavigation-v0", "cagefree/CrowdIntersection-v0"
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "eth_ucy"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="ETH/UCY files not at ../shared/data/eth_ucy")
INFO = ("distance", "min_distance", "collision", "cost", "intrusion", "goal_distance", "normalized_goal_distance",
        "path_length")
BANK = 64  # synthetic crowds in the functional env's bank (one compilation shared by two tests)


def _inject(cls, env, state, params, crowd=None) -> None:
    """Put the functional episode's pedestrians (``crowd`` (rows, P, 2) if given), goal and robot into the reset
    class env."""
    p = params.scenario
    if crowd is None:
        crowd = params.crowds[state.crowd] if params.crowds is not None else state.crowd
    cls._positions, cls._ids = np.asarray(crowd, np.float64), np.asarray(params.ids, np.float64)
    cls._goal = np.asarray(state.goal, np.float64)
    cls._x = np.asarray(state.x, np.float64)
    start = np.asarray(p.spec.start, np.float64)
    cls._ref = {"start": start, "start_time": 0.0, "goal": cls._goal.copy(), "speed": p.spec.speed}
    cls._initial_goal_distance = float(np.linalg.norm(start - cls._goal))
    cls._crossed = {"robot": np.inf, "pedestrian": np.inf}
    cls._measure()
    cls._min_distance = cls._distance(cls._x[:2])


def _crossing_noise(params, steps: int, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The crossing pedestrian's per-step noise (steps, 2) (the draws count on the steps a measurement begins)
    and the class env's path (``cn.crossing_path``) from the same draws."""
    p = params.scenario
    per_measurement = int(round(p.dto / p.dt))
    z = np.random.default_rng(seed).standard_normal((p.spec.steps, 2))
    noise = np.zeros((steps, 2))
    for i in range(steps):
        if (i + 1) % per_measurement == 0:
            noise[i] = z[(i + 1) // per_measurement - 1]
    return noise, cn.crossing_path(z, p, np)


def _paired_start(env, env_id, config, key, steps, crowds=None):
    """A functional env's reset and the class env made to start from the same pedestrians (call inside the
    x64 context of the comparison) -> (params, obs, state, class env, crossing noises or None)."""
    params = env.make_params(config)
    if crowds is not None:
        params = params.replace(crowds=crowds)
    obs, state = env.reset(jax.random.PRNGKey(key), params)
    cls = gym.make(env_id, config=config).unwrapped
    cls.reset(seed=0)
    noises, path = _crossing_noise(params, steps) if isinstance(env, CrowdIntersection) else (None, None)
    _inject(cls, env, state, params, path)
    return params, obs, state, cls, noises


def _lockstep(env, env_id, config, x64, tol, key=3, steps=50, crowds=None):
    with jax.enable_x64(x64):
        params, obs, state, cls, noises = _paired_start(env, env_id, config, key, steps, crowds)
        np.testing.assert_allclose(np.asarray(obs), cls._obs(), rtol=1e-5, atol=1e-5)
        apply = jax.jit(env.apply)
        rng = np.random.default_rng(1)
        for i in range(steps):
            u = rng.uniform(-7.0, 7.0, 2)  # also outside the disc (and the box): both project onto the disc
            c_obs, c_reward, c_term, c_trunc, c_info = cls.step(u)
            noise = () if noises is None else jnp.asarray(noises[i])
            obs, state, reward, terminated, info = apply(state, jnp.asarray(u), noise, params)
            np.testing.assert_allclose(np.asarray(info["state"]), c_info["state"], rtol=tol, atol=tol)
            np.testing.assert_allclose(float(reward), c_reward, rtol=tol, atol=tol)
            np.testing.assert_allclose(np.asarray(obs), c_obs, rtol=1e-5, atol=1e-5)
            assert not bool(terminated) and not c_term
            assert bool(state.time >= params.max_steps_in_episode) == c_trunc
            for name in INFO + (("yielded",) if "yielded" in c_info else ()):
                np.testing.assert_allclose(float(info[name]), c_info[name], rtol=tol, atol=tol, err_msg=name)
            peds, c_peds = info["pedestrians"], c_info["pedestrians"]
            seen = np.asarray(peds.num_measured) > 0
            np.testing.assert_array_equal(np.asarray(peds.ids)[seen], c_peds.ids)
            np.testing.assert_array_equal(np.asarray(peds.num_measured)[seen], c_peds.num_measured)
            np.testing.assert_allclose(np.asarray(peds.history)[seen], c_peds.history, rtol=tol, atol=tol)
            np.testing.assert_allclose(float(peds.time), c_peds.time, rtol=tol, atol=tol)
            ref = info["reference"]
            np.testing.assert_allclose(np.asarray(ref["start"]), c_info["reference"]["start"], rtol=tol, atol=tol)
            np.testing.assert_allclose(float(ref["start_time"]), c_info["reference"]["start_time"], rtol=tol,
                                       atol=tol)
        assert c_trunc  # the whole episode, terminal cost included


@needs_data
@pytest.mark.parametrize("x64, tol", [(True, 1e-9), (False, 1e-4)])
def test_lockstep_replayed_scene(x64, tol):
    _lockstep(CrowdNavigation(), NAV, {"scene": "eth", "data_dir": str(DATA), "max_steps": 50}, x64, tol)


@pytest.mark.parametrize("x64, tol", [(True, 1e-9), (False, 1e-4)])
def test_lockstep_synthetic_crowd(x64, tol):
    with jax.enable_x64(x64):  # a bank of one NumPy crowd (the JAX simulation is tested below)
        crowd = synthetic_crowd(np.random.default_rng(5), SyntheticCrowdParams(), 25)
        _lockstep(CrowdNavigation(bank_size=None), NAV, {"max_steps": 50}, x64, tol,
                  crowds=jnp.asarray(crowd[None], float))


@pytest.mark.parametrize("x64, tol", [(True, 1e-9), (False, 1e-4)])
def test_lockstep_intersection(x64, tol):
    # the pedestrian crosses y = 0 at about 2 s and the robot x = 0 at about 5 s: both recorded, yielded = 1
    _lockstep(CrowdIntersection(), CROSS, {"max_steps": 60}, x64, tol, steps=60)


def _toward_goal(obs):
    d = obs[4:6] - obs[:2]
    return 0.5 * d / (d @ d) ** 0.5  # 0.5 m/s² toward the goal (jnp or np)


@pytest.mark.parametrize("env_id, env, config", [
    (NAV, CrowdNavigation(bank_size=BANK), {"max_steps": 30}),
    (CROSS, CrowdIntersection(), {"max_steps": 30, "crossing_start": (1.5, -3.0)}),
])
def test_return_and_min_distance_distribution_match_the_class_env(env_id, env, config):
    params = env.make_params(config)
    f_ret, f_min = functional_episodes(env, params, lambda k, o: _toward_goal(o), 64, seed=0,
                                       metric="min_distance")
    c_ret, c_min = class_episodes(gym.make(env_id, config=config), lambda r, o: _toward_goal(o), 16, seed=0,
                                  metric="min_distance")
    assert_same_mean(f_ret, c_ret, "return")
    assert_same_mean(f_min, c_min, "min_distance")
    assert f_min.std() > 0.05 and f_ret.std() > 0.05  # the pedestrians matter: the test could fail


def test_jax_crowd_has_the_numpy_crowd_statistics():
    p = SyntheticCrowdParams()
    jx = np.asarray(synthetic_crowd_bank(jax.random.PRNGKey(0), BANK, p, 25, 0.4, 7))  # the env's bank
    ref = np.stack([synthetic_crowd(np.random.default_rng(s), p, 25) for s in range(24)])
    assert jx.shape[1:] == ref.shape[1:]
    for tracks in (jx, ref):
        present = np.isfinite(tracks[..., 0])
        assert np.array_equal(present, np.isfinite(tracks[..., 1]))
        assert np.all(np.diff(present.astype(int), axis=1, prepend=0).clip(0).sum(axis=1) <= 1)  # one run each
    count = lambda t: np.isfinite(t[..., 0]).sum(axis=-1).mean(axis=1)  # per crowd, mean present
    assert_same_mean(count(jx), count(ref), "pedestrians present")
    speed = lambda t: np.nanmean(np.linalg.norm(np.diff(t, axis=1), axis=-1), axis=(1, 2)) / 0.4
    assert_same_mean(speed(jx), speed(ref), "speed")


def test_make_validates_like_the_class_env(monkeypatch):
    monkeypatch.delenv("CAGEFREE_DATA", raising=False)
    with pytest.raises(ValueError, match="data_dir"):
        F.make(NAV, {"scene": "eth"})
    with pytest.raises(ValueError, match="intersection"):
        F.make(CROSS, {"scene": "synthetic"})
    with pytest.raises(ValueError, match="max_steps=101"):
        CrowdIntersection().make_params({"max_steps": 101})
    env, params = F.make(CROSS)
    assert params.max_steps_in_episode == 100
    assert env.observation_space(params).shape == (87,)
