"""highway-env adapter groundwork: our ego model against highway-env's own ego motion."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

highway_env = pytest.importorskip("highway_env")

from cagefree.models import highway as hw  # noqa: E402

CONTINUOUS = {"action": {"type": "ContinuousAction"}}


def ego_state(env) -> np.ndarray:
    v = env.unwrapped.vehicle
    return np.array([*v.position, v.heading, v.speed], dtype=np.float64)


@pytest.mark.parametrize("env_id", ["highway-fast-v0", "intersection-v2"])
def test_ego_model_matches_highway_env_over_one_policy_step(env_id):
    env = gym.make(env_id, config=CONTINUOUS)
    params = hw.EgoParams.from_highway_config(env.unwrapped.config)
    assert params.substeps == env.unwrapped.config["simulation_frequency"] // env.unwrapped.config["policy_frequency"]
    rng = np.random.default_rng(0)
    step = jax.jit(lambda x, a: hw.ego_step(x, a, params))
    checked = 0
    for episode in range(3):
        env.reset(seed=episode)
        for _ in range(6):
            x = ego_state(env)
            action = rng.uniform(-1.2, 1.2, 2)  # outside [-1, 1] too: highway-env clips
            _, _, terminated, truncated, _ = env.step(action)
            if env.unwrapped.vehicle.crashed:  # impacts and crash braking are not modelled
                break
            np.testing.assert_allclose(hw.ego_step(x, action, params, np), ego_state(env), rtol=0, atol=1e-9)
            np.testing.assert_allclose(step(jnp.asarray(x, jnp.float32), jnp.asarray(action, jnp.float32)),
                                       ego_state(env), rtol=1e-5, atol=2e-3)  # float32
            checked += 1
            if terminated or truncated:
                break
    assert checked >= 6
    env.close()


def test_speed_limits_and_bad_params():
    params = hw.EgoParams(max_speed=10.0, simulation_frequency=5, policy_frequency=1)
    x = hw.ego_step(np.array([0.0, 0.0, 0.0, 12.0]), np.array([1.0, 0.0]), params, np)
    assert x[3] < 12.0  # above max_speed the acceleration is cut to bring it back
    with pytest.raises(ValueError, match="multiple"):
        hw.EgoParams(simulation_frequency=15, policy_frequency=2)
    with pytest.raises(ValueError, match="steering_range"):
        hw.EgoParams(steering_range=(0.5, -0.5))
