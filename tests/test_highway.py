"""highway-env adapter: our ego model against highway-env's own ego motion, the route, the cost and the ids."""
import dataclasses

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


FAST, CROSSING = "cagefree/HighwayFast-v0", "cagefree/HighwayIntersection-v0"


def test_config_keys_split_between_the_adapter_and_highway_env():
    import cagefree  # noqa: F401

    env = gym.make(FAST, config={"duration": 3, "lanes_count": 3, "target_speed": 20.0, "vehicles": 4})
    assert env.unwrapped.highway.unwrapped.config["lanes_count"] == 3
    assert env.unwrapped.params.target_speed == 20.0 and env.observation_space.shape == (7 * 4 + 2 * 6 + 1,)
    env.reset(seed=0)
    steps = 0
    while True:
        *_, terminated, truncated, info = env.step(np.zeros(2))
        steps += 1
        if terminated or truncated:
            break
    assert steps <= 3 and "is_success" in info
    with pytest.raises(ValueError, match="unknown config keys.*bogus"):
        gym.make(FAST, config={"bogus": 1})
    with pytest.raises(ValueError, match="sets highway-env's"):
        gym.make(FAST, config={"action": {"type": "DiscreteMetaAction"}})
    with pytest.raises(ValueError, match="target_speed"):
        gym.make(FAST, config={"target_speed": -1.0})


@pytest.mark.parametrize("env_id", [FAST, CROSSING])
def test_observation_state_cost_and_route_follow_highway_env(env_id):
    import cagefree  # noqa: F401

    env = gym.make(env_id)
    obs, info = env.reset(seed=3)
    model, p = env.unwrapped.model, env.unwrapped.params
    x, t = model.split_observation(obs)
    np.testing.assert_allclose(x[:4], ego_state(env.unwrapped.highway), atol=1e-4)
    assert t == 0.0 and x.shape == (p.state_dim,)
    route = obs[7 * p.vehicles:-1].reshape(-1, 2)
    assert np.linalg.norm(route[0] - x[:2]) == pytest.approx(p.reference_spacing, abs=0.5)
    assert np.all(np.linalg.norm(np.diff(route, axis=0), axis=1) < p.reference_spacing + 0.5)
    obs, reward, *_, info = env.step(np.array([0.2, 0.0]))
    x1, t1 = model.split_observation(obs)
    assert t1 == pytest.approx(env.unwrapped.dt)
    knot = dataclasses.replace(p, collision_sweep=False)  # info's stage cost: the collision term at the knot
    assert info["stage_cost"] == pytest.approx(float(hw.stage_cost(x1.astype(float), np.array([0.2, 0.0]),
                                                                   env.unwrapped.ego_params, knot, np)), rel=1e-5)
    predicted = np.asarray(model.dynamics(jnp.asarray(x), jnp.array([0.2, 0.0]), 0.0))
    np.testing.assert_allclose(predicted[:4], x1[:4], atol=2e-3)  # the ego part is exact (float32)
    assert reward == info["rewards"] if isinstance(info.get("rewards"), float) else np.isfinite(reward)


def test_ilqg_drives_the_adapter():
    import cagefree  # noqa: F401
    from cagefree import agents

    env = gym.make(FAST, config={"duration": 3, "vehicles": 2, "reference_points": 3})  # a small, fast state
    agent = agents.make("ilqg", env, horizon=3, max_iterations=10)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(2):
        action = agent.act(obs, info)
        assert env.action_space.contains(action)
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert np.isfinite(agent.last_info["cost_to_go"])


def test_route_distance_is_the_distance_to_the_polyline_with_rays_at_both_ends():
    route = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    d2 = lambda p: hw.route_distance2(np.asarray(p, float), route, np)  # noqa: E731
    np.testing.assert_allclose(d2([5.0, 2.0]), [4.0, 25.0])                # (5, 2) to each segment
    np.testing.assert_allclose(d2([-4.0, 1.0])[0], 1.0)                     # behind the first point: a ray
    np.testing.assert_allclose(d2([12.0, 30.0])[1], 4.0)                    # past the last point: a ray
    np.testing.assert_allclose(d2([12.0, 30.0])[0], 4.0 + 900.0)            # an inner end is clamped
    p = hw.HighwayParams(vehicles=2, reference_points=3, speed_weight=0.0, collision_weight=0.0)
    x = np.concatenate([[5.0, 2.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], route.ravel()])
    tau = p.softmin_temperature  # soft minimum: below the minimum by at most τ log(segments)
    assert 0.5 * (4.0 - tau * np.log(2)) <= float(hw.state_cost(x, p, np)) <= 0.5 * 4.0


def test_intersection_route_is_fixed_at_reset_and_success_needs_the_destination():
    import cagefree  # noqa: F401

    env = gym.make(CROSSING, config={"destination": "o1"})
    env.reset(seed=0)
    adapter = env.unwrapped
    lanes = adapter._route_lanes
    network = adapter.highway.unwrapped.road.network
    assert network.get_lane(adapter.highway.unwrapped.vehicle.lane_index) is lanes[0]
    end = lanes[-1].position(lanes[-1].length, 0.0)
    assert np.allclose(end, network.get_lane(("il1", "o1", 0)).position(network.get_lane(("il1", "o1", 0)).length, 0))
    vehicle = adapter.highway.unwrapped.vehicle
    assert adapter._arrived() is False
    vehicle.position = network.get_lane(("il2", "o2", 0)).position(30.0, 0.0)  # at another exit: not arrived
    vehicle.lane_index = network.get_closest_lane_index(vehicle.position, vehicle.heading)
    assert adapter.highway.unwrapped.has_arrived(vehicle) and adapter._arrived() is False
    vehicle.position = network.get_lane(("il1", "o1", 0)).position(30.0, 0.0)
    vehicle.lane_index = network.get_closest_lane_index(vehicle.position, vehicle.heading)
    assert adapter._arrived() is True


def test_highway_env_config_joins_the_benchmark_cache_key():
    import cagefree  # noqa: F401

    short, long = (gym.make(FAST, config={"duration": d}).unwrapped.external_params for d in (5, 6))
    assert short["highway_env"]["duration"] == 5 and short != long
    assert "destination" not in gym.make(CROSSING).unwrapped.external_params["highway_env"]
