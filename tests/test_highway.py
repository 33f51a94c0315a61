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
    agent = agents.make("ilqg", env, horizon_steps=3, max_iterations=10)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(2):
        action = agent.act(obs, info)
        assert env.action_space.contains(action)
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert np.isfinite(agent.last_info["cost_to_go"])


def test_expected_cost_line_search_brings_an_off_road_plan_back():
    """From an ego 6 m past the road's edge heading away at 28 m/s (a zero warm start drives on off the road),
    iLQG with the expected-cost line search (configs/highway.yaml) returns the plan onto the road at < 1% of the
    warm start's cost; the reference code's cost-to-go test kept the warm start here (1.87e6), the reason the
    highway config does not use it."""
    from cagefree.agents.ileqg import ILEQGOptions, ileqg_solve
    from cagefree.agents.trajectory import rollout, trajectory_cost

    ego = hw.EgoParams(simulation_frequency=5)
    p = dataclasses.replace(SCENE, vehicles=2, target_speed=30.0, speed_weight=2.0, collision_weight=2000.0,
                            lateral_weight=1.0, road_heading=0.0)
    model = hw.HighwayModel(ego, p)
    x = jnp.asarray([0.0, -8.0, -0.3, 28.0, hw.FAR, hw.FAR, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0, 10.0, 0.0], jnp.float32)
    U0 = jnp.zeros((8, 2), jnp.float32)
    costs = {}
    for value in ("cost_to_go", "expected_cost"):
        options = ILEQGOptions(max_iterations=50, psd_cost_hessian=False, line_search_value=value)
        sol = ileqg_solve(model.dynamics, model.cost, model.terminal_cost, model.noise_cov, x, U0, 0.0, 0.0, 1.0,
                          options, model.action_low, model.action_high, model.cost_hessian,
                          model.terminal_cost_hessian)
        costs[value] = float(trajectory_cost(model.cost, model.terminal_cost, sol.X, sol.U, 0.0, 1.0))
        if value == "expected_cost":
            y = np.asarray(sol.X[2:, 1])
            assert np.all((y > p.road_edges[0] - 1.0) & (y < p.road_edges[1])), y
    start = float(trajectory_cost(model.cost, model.terminal_cost, rollout(model.dynamics, x, U0, 0.0, 1.0), U0,
                                  0.0, 1.0))
    assert costs["expected_cost"] < 0.01 * start and costs["expected_cost"] < 0.1 * costs["cost_to_go"], costs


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


SCENE = hw.HighwayParams(vehicles=3, reference_points=3, reference_spacing=10.0, target_speed=25.0,
                         road_edges=(-2.0, 10.0))


def scene(rng, ego_y=0.5):
    """A small state (ego, two others nearby, a straight route) for the model checks."""
    me = [0.0, ego_y, rng.uniform(-0.1, 0.1), rng.uniform(18, 26)]
    others = [[rng.uniform(5, 15), rng.choice([0.0, 4.0]) + rng.normal(0, 0.3), rng.uniform(15, 25), rng.normal(0, 0.5)],
              [rng.uniform(-15, -5), rng.normal(0, 0.5), rng.uniform(15, 25), 0.0]]
    route = [[-10.0, 0.0], [0.0, 0.0], [10.0, 0.0]]
    return np.concatenate([me, np.ravel(others), np.ravel(route)])


@pytest.mark.parametrize("frequency", [5, 15])
def test_swept_collision_distance_is_the_minimum_along_the_ego_substeps(frequency):
    """collision_q (closed form per sub-step segment) = brute-force minimum of q sampled along the segments between
    the ego's highway-env sub-step positions (and the others' predicted ones), ≤ q at every sub-step."""
    ego = hw.EgoParams(simulation_frequency=frequency)
    rng = np.random.default_rng(frequency)
    for _ in range(5):
        x, u = scene(rng), rng.uniform(-1, 1, 2)
        q = hw.collision_q(x, u, ego, SCENE, np)
        assert q.shape == (frequency, 2)
        me, others = x[:4], x[4:12].reshape(2, 4)
        Q = hw.collision_metric(others, SCENE, np)
        a, s = hw.action_to_controls(u, ego, np)
        brute = np.zeros_like(q)
        tau = np.linspace(0.0, 1.0, 2001)[:, None, None]
        for k in range(frequency):
            nxt_me, nxt_others = hw.ego_substep(me, a, s, ego, np), hw.others_substep(me, others, 1 / frequency, SCENE, np)
            d = (me[:2] + tau * (nxt_me[:2] - me[:2])) - (others[:, :2] + tau * (nxt_others[:, :2] - others[:, :2]))
            brute[k] = np.einsum("tpi,pij,tpj->tp", d, Q, d).min(axis=0)
            me, others = nxt_me, nxt_others
        np.testing.assert_allclose(q, brute, rtol=1e-5, atol=1e-6)
        jq = np.asarray(jax.jit(lambda x, u: hw.collision_q(x, u, ego, SCENE))(jnp.asarray(x, jnp.float32),
                                                                             jnp.asarray(u, jnp.float32)))
        np.testing.assert_allclose(jq, q, rtol=1e-3, atol=1e-3)  # float32 JAX = NumPy


def test_gauss_newton_hessians_are_psd_and_the_exact_ones_less_the_dropped_terms():
    """cost_hessian = exact Hessian − [the soft minimum's mixing −(w/2τ)Cov_π(∇d²), the route offsets' curvature
    w Σπ_i Σ_c r_ic ∇²r_ic, the lateral velocity's w r∇²r, the collision's φ'(q)∇²q], each computed here from its
    own definition; PSD."""
    ego = hw.EgoParams(simulation_frequency=5)
    p = dataclasses.replace(SCENE, road_heading=0.05, lateral_weight=2.0)
    model = hw.HighwayModel(ego, p)
    n = p.state_dim
    rng = np.random.default_rng(4)
    for ego_y in (0.5, -1.6, 9.3):  # on the road, past the edges' margins
        x = jnp.asarray(scene(rng, ego_y), jnp.float32)
        u = jnp.asarray(rng.uniform(-1, 1, 2), jnp.float32)
        z = jnp.concatenate([x, u])
        exact = np.asarray(jax.jit(jax.hessian(lambda z: model.cost(z[:n], z[n:], 0.0)))(z), np.float64)
        residuals = lambda z: hw.route_residuals(z[:2], z[4 + 4 * p.others:n].reshape(-1, 2))  # noqa: E731
        r, Hr = np.asarray(residuals(z), np.float64), np.asarray(jax.hessian(residuals)(z), np.float64)
        d2 = lambda z: jnp.sum(residuals(z) ** 2, axis=1)  # noqa: E731
        g = np.asarray(jax.jacfwd(d2)(z), np.float64)
        pi = np.asarray(jax.nn.softmax(-d2(z) / p.softmin_temperature), np.float64)
        mean = pi @ g
        mixing = -(p.tracking_weight / (2 * p.softmin_temperature)) * (np.einsum("k,ki,kj->ij", pi, g, g)
                                                                      - np.outer(mean, mean))
        offsets = p.tracking_weight * np.einsum("k,kc,kcij->ij", pi, r, Hr)
        qf = lambda z: hw.collision_q(z[:n], z[n:], ego, p)  # noqa: E731
        q, Hq = np.asarray(qf(z), np.float64), np.asarray(jax.jit(jax.hessian(qf))(z), np.float64)
        dphi = -0.5 * p.collision_weight * np.where(q < hw.Q_CUTOFF, np.exp(-0.5 * q), 0.0) / q.shape[0]
        collision = np.einsum("sp,spij->ij", dphi, Hq)
        lat = lambda z: z[3] * jnp.sin(z[2] - p.road_heading)  # noqa: E731
        lateral = p.lateral_weight * float(lat(z)) * np.asarray(jax.hessian(lat)(z), np.float64)
        gn = np.asarray(jax.jit(model.cost_hessian)(x, u, 0.0), np.float64)
        scale = np.abs(exact).max()
        np.testing.assert_allclose(gn, exact - mixing - offsets - lateral - collision, rtol=0, atol=2e-4 * scale)
        assert np.linalg.eigvalsh(gn).min() > -1e-5 * np.abs(gn).max()
        if ego_y != 0.5:
            assert gn[1, 1] > 2 * p.edge_weight - 1e-3  # the edge term is in, exactly
        terminal = np.asarray(jax.jit(model.terminal_cost_hessian)(x, 0.0), np.float64)
        assert terminal.shape == (n, n) and np.linalg.eigvalsh(terminal).min() > -1e-5 * np.abs(terminal).max()


@pytest.mark.parametrize("frequency", [5, 15])
def test_idm_prediction_matches_highway_env_for_a_following_car(frequency, monkeypatch):
    """A car following a slower one in its lane: the model's IDM mean over one 1-s step (sub-steps as
    highway-env's) against highway-env's own IDMVehicle (MOBIL off, its target speed the model's)."""
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.behavior import IDMVehicle

    ego = hw.EgoParams(simulation_frequency=frequency)
    params = hw.HighwayParams(vehicles=3, others_target_speed=25.0)
    for key, value in [("COMFORT_ACC_MAX", 3.0), ("COMFORT_ACC_MIN", -5.0), ("DISTANCE_WANTED", 10.0)]:
        monkeypatch.setattr(IDMVehicle, key, value)  # highway-env's own; intersection-v2's reset overwrites them
    for gap, follower_speed, leader_speed in [(20.0, 25.0, 18.0), (35.0, 22.0, 22.0), (12.0, 20.0, 24.0)]:
        road = Road(RoadNetwork.straight_road_network(3, speed_limit=30))
        leader = IDMVehicle(road, [100.0 + gap, 4.0], speed=leader_speed, target_speed=25.0,
                            enable_lane_change=False)
        follower = IDMVehicle(road, [100.0, 4.0], speed=follower_speed, target_speed=25.0, enable_lane_change=False)
        road.vehicles = [follower, leader]
        x = np.concatenate([[0.0, 8.0, 0.0, 20.0], [100.0, 4.0, follower_speed, 0.0],
                            [100.0 + gap, 4.0, leader_speed, 0.0], np.zeros(2 * params.reference_points)])
        for _ in range(frequency):  # the ego (2 lanes over) stands still in the model: it plays no part
            road.act()
            road.step(1 / frequency)
        predicted = hw.dynamics(x, np.array([0.0, 0.5]), ego, params, np)[4:12].reshape(2, 4)
        np.testing.assert_allclose(predicted[0, [0, 2]], [follower.position[0], follower.speed], rtol=0, atol=2e-3)
        np.testing.assert_allclose(predicted[1, [0, 2]], [leader.position[0], leader.speed], rtol=0, atol=2e-3)
        assert follower.speed < follower_speed or leader_speed > follower_speed  # the IDM term acted
