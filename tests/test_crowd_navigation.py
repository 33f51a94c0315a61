"""Crowd navigation (thesis ch. 4): the envs, the replayed windows, the cost oracle and the planners
(RSSAC's adjoint and risk against finite differences and closed forms, exhaustive search against brute force)."""
import pickle
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from cagefree import agents
from cagefree.agents import rssac
from cagefree.agents.exhaustive_search import primitive_sequences, ExhaustiveSearchSettings
from cagefree.models import crowd_navigation as cn
from conftest import smoke_episode

NAV, CROSS = "cagefree/CrowdNavigation-v0", "cagefree/CrowdIntersection-v0"
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "eth_ucy"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="ETH/UCY files not at ../shared/data/eth_ucy")


def _env(env_id=NAV, **config):
    return gym.make(env_id, config=config)


# -- envs ---------------------------------------------------------------------------------------------
@needs_data
@pytest.mark.parametrize("scene,total,low,high", [("eth", 16, 4, 11), ("hotel", 8, 4, 7), ("univ", 95, 36, 54)])
def test_replayed_windows_are_the_thesis_scenes(scene, total, low, high):
    positions, ids = cn.load_replay(DATA, scene)
    present = np.isfinite(positions[cn.HISTORY - 1:, :, 0]).sum(axis=1)
    assert len(ids) == total and present.min() == low and present.max() == high
    env = _env(scene=scene, data_dir=str(DATA))
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs[:2], cn.SCENES[scene].start)
    assert np.isclose(np.linalg.norm(obs[2:4]), cn.SCENES[scene].speed)
    steps = 0
    while True:
        obs, _, term, trunc, info = env.step(np.zeros(2))
        steps += 1
        if term or trunc:
            break
    assert steps * 0.1 == pytest.approx(cn.SCENES[scene].steps * 0.4)
    assert env.unwrapped.data_fingerprint == cn.replay_fingerprint(DATA, scene)


def test_missing_or_malformed_data_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("CAGEFREE_DATA", raising=False)
    with pytest.raises(ValueError, match="data_dir"):
        _env(scene="eth")
    with pytest.raises(FileNotFoundError, match=r"raw/eth/test"):
        _env(scene="hotel" if False else "eth", data_dir=str(tmp_path))
    (tmp_path / "raw" / "eth" / "test").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=r"biwi_eth\.txt"):
        _env(scene="eth", data_dir=str(tmp_path))
    (tmp_path / "raw" / "eth" / "test" / "biwi_eth.txt").write_text("780\t1.0\tnot-a-number\t2.0\n")
    with pytest.raises(ValueError, match="must be numbers"):
        _env(scene="eth", data_dir=str(tmp_path))
    with pytest.raises(ValueError, match="scene"):
        _env(scene="mars")
    with pytest.raises(ValueError, match="intersection"):
        _env(CROSS, scene="synthetic")
    with pytest.raises(ValueError, match="max_steps=101"):
        _env(max_steps=101)


def test_goal_is_randomised_from_the_reset_seed_and_fixed_in_the_intersection():
    env = _env()
    goals = [env.reset(seed=s)[0][4:6] for s in (0, 0, 1)]
    np.testing.assert_array_equal(goals[0], goals[1])
    assert not np.allclose(goals[0], goals[2])
    cross = _env(CROSS)
    np.testing.assert_array_equal(cross.reset(seed=0)[0][4:6], cross.reset(seed=5)[0][4:6])


def test_synthetic_density_is_a_setting():
    sparse = _env(synthetic_pedestrians=4).reset(seed=0)[1]["pedestrians"]
    dense = _env(synthetic_pedestrians=80).reset(seed=0)[1]["pedestrians"]
    assert len(sparse.ids) <= 4 < len(dense.ids)


def test_observation_layout_and_fixed_shape():
    env = _env(num_observed=4)
    obs, info = env.reset(seed=2)
    assert obs.shape == (7 + 5 * 4,) == env.observation_space.shape
    history = info["pedestrians"].history
    rel = history[:, -1] - obs[:2]
    nearest = np.sort(np.linalg.norm(rel, axis=1))[:4]
    got = obs[7:23].reshape(4, 4)
    np.testing.assert_allclose(np.linalg.norm(got[:, :2], axis=1), nearest, rtol=1e-5)
    np.testing.assert_array_equal(obs[23:], np.ones(4))
    lone = _env(CROSS, num_observed=4).reset(seed=0)[0]
    np.testing.assert_array_equal(lone[23:], [1, 0, 0, 0])
    np.testing.assert_array_equal(lone[11:23], 0.0)


def test_actions_outside_the_disc_are_scaled_and_bad_ones_raise():
    env = _env(CROSS)
    obs, _ = env.reset(seed=0)
    obs2, *_ = env.step(np.array([30.0, 40.0], np.float32))
    dv = (obs2[2:4] - obs[2:4]) / 0.1
    np.testing.assert_allclose(dv, [3.0, 4.0], rtol=1e-4)
    for bad in (np.zeros(3), np.array([np.nan, 0.0])):
        with pytest.raises(ValueError):
            env.step(bad)


def test_closed_form_substeps_equal_euler():
    x, u = np.array([1.0, -2.0, 0.3, 0.7]), np.array([-1.5, 2.0])
    xs = [x]
    for _ in range(5):
        xs.append(cn.robot_step(xs[-1], u, 0.02, np))
    np.testing.assert_allclose(cn.rollout(x, u, 5, 0.02), np.array(xs), atol=1e-12)


@pytest.mark.parametrize("action,yielded", [((5.0, 0.0), 0.0), ((-5.0, 0.0), 1.0)])
def test_intersection_yield_metric(action, yielded):
    env = _env(CROSS)
    env.reset(seed=0)
    while True:
        _, _, term, trunc, info = env.step(np.asarray(action, np.float32))
        if term or trunc:
            break
    assert info["yielded"] == yielded


def test_reference_is_replanned_when_off_track():
    env = _env(CROSS)
    env.reset(seed=0)
    for _ in range(20):  # brake hard: the robot falls behind r(t) = (−5 + t, 0)
        _, _, _, _, info = env.step(np.array([-5.0, 0.0], np.float32))
    ref = info["reference"]
    r = cn.reference(2.0, ref["start"], ref["start_time"], ref["goal"], ref["speed"], np)
    assert ref["start_time"] > 0 and np.linalg.norm(info["state"][:2] - r) <= 5.0


def test_vector_env():
    envs = gym.make_vec(NAV, num_envs=2, vectorization_mode="sync")
    obs, _ = envs.reset(seed=0)
    obs, reward, *_ = envs.step(np.zeros((2, 2), np.float32))
    assert obs.shape == (2, 87) and np.all(np.isfinite(reward))
    envs.close()


# -- the planners' cost -----------------------------------------------------------------------------
def _planning_inputs(env_id=NAV, steps=6, **config):
    env = _env(env_id, **config)
    obs, info = env.reset(seed=0)
    for _ in range(steps):
        obs, *_, info = env.step(np.zeros(2, np.float32))
    model = env.unwrapped.model
    return model, *model.plan_inputs(obs, info)


def _direct_costs(model, x, t, U, ctx, samples):
    """The cost by its definition, one grid point at a time (float64)."""
    p, S, ref = model.params, np.asarray(samples, np.float64), np.asarray(ctx.reference, np.float64)
    xs = [np.asarray(x, np.float64)]
    for u in np.asarray(U, np.float64):
        xs.append(cn.robot_step(xs[-1], u, p.dtc, np))
    T, costs = len(U), np.zeros(len(S))
    for i in range(T + 1):
        ti = t + i * p.dtc
        k = min(int(np.floor((ti - float(ctx.measured_at)) / p.dto + 1e-4)), S.shape[1] - 1)
        r = cn.reference(ti, ref[:2], ref[2], ref[3:5], ref[5], np)
        weight = p.dtc if i < T else p.terminal_weight
        for j in range(len(S)):
            near = cn.proximity_cost(xs[i][:2], S[j, k].T, np.asarray(ctx.mask), p, np)
            costs[j] += weight * (cn.tracking_cost(xs[i][:2], r, p, np) + near)
        if i < T:
            costs += p.dtc * cn.control_cost(np.asarray(U[i], np.float64), p, np)
    return costs


@pytest.mark.parametrize("steps", [0, 5, 6])  # measurement offsets 0, 0.1 and 0.2 s
def test_sample_costs_equal_the_direct_definition(steps):
    model, x, t, ctx = _planning_inputs(steps=steps)
    samples = model.sample_world(jax.random.PRNGKey(0), ctx, 4)
    U = 2.0 * jax.random.normal(jax.random.PRNGKey(1), (60, 2))
    got = np.asarray(model.sample_costs(x, t, U, ctx, samples))
    np.testing.assert_allclose(got, _direct_costs(model, x, t, U, ctx, samples), rtol=2e-5)


# -- RSSAC oracles ------------------------------------------------------------------------------------
def _risk_problem(theta, T=40, M=6):
    model, x, t, ctx = _planning_inputs(CROSS, steps=20)
    samples = model.sample_world(jax.random.PRNGKey(3), ctx, M)
    U = jax.random.normal(jax.random.PRNGKey(4), (T, 2))

    def risk(U_):
        return rssac.entropic_risk(model.sample_costs(x, t, U_, ctx, samples), theta)

    return model, x, t, ctx, samples, U, risk


def test_entropic_risk_closed_form_and_theta_to_zero():
    J = jnp.array([1.0, 2.0, 4.0, 8.0])
    for theta in (0.5, 1.0, 3.0):
        assert float(rssac.entropic_risk(J, theta)) == pytest.approx(np.log(np.mean(np.exp(theta * np.asarray(J)))) / theta, rel=1e-5)
    assert float(rssac.entropic_risk(J, 0.0)) == pytest.approx(3.75)
    assert float(rssac.entropic_risk(J, 1e-4)) == pytest.approx(3.75, abs=1e-2)


@pytest.mark.parametrize("theta", [0.0, 1.0])
def test_risk_weighted_adjoint_equals_the_per_sample_formula(theta):
    model, x, t, ctx, samples, U, risk = _risk_problem(theta)
    c = jnp.asarray(model.control_cost_diag)
    _, rho_bar = rssac.risk_adjoint(risk, U, c, model.dtc)
    J = model.sample_costs(x, t, U, ctx, samples)
    rho_j = jax.jacrev(lambda U_: model.sample_costs(x, t, U_, ctx, samples))(U) / model.dtc - c * U  # (M, T, 2)
    w = jnp.exp(theta * (J - J.max()))
    np.testing.assert_allclose(rho_bar, jnp.einsum("j,jtm->tm", w / w.sum(), rho_j), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("theta", [0.0, 1.0])
def test_mode_insertion_gradient_equals_finite_differences_of_the_risk(theta):
    """Insert v for ε in cell k: the risk changes by ε·MIG(k, v) to first order (central differences)."""
    model, x, t, ctx, samples, U, risk = _risk_problem(theta)
    c, dtc = jnp.asarray(model.control_cost_diag), model.dtc
    _, rho_bar = rssac.risk_adjoint(risk, U, c, dtc)
    v = jnp.array([1.5, -2.0])
    for k in (3, 17, 35):
        mig = float(rssac.sac.mode_insertion_gradient(rho_bar[k], v, U[k], c))

        def inserted(eps):  # the cell's average control drives the Euler step; the control cost is exact
            avg = U[k] + (eps / dtc) * (v - U[k])
            exact = eps * (0.5 * jnp.sum(c * v**2) - 0.5 * jnp.sum(c * U[k] ** 2))
            averaged = dtc * (0.5 * jnp.sum(c * avg**2) - 0.5 * jnp.sum(c * U[k] ** 2))
            return risk(U.at[k].set(avg)) - averaged + exact

        eps = 2e-3
        fd = float(inserted(eps) - inserted(-eps)) / (2 * eps)
        assert fd == pytest.approx(mig, rel=2e-2, abs=2e-2)


def _plan(theta, seed=0, **settings):
    model, x, t, ctx = _planning_inputs(CROSS, steps=20)
    s = rssac.RSSACSettings(horizon_s=1.6, num_samples=8, theta=theta, **settings)
    samples = model.sample_world(jax.random.PRNGKey(seed), ctx, s.num_samples)
    U0 = 0.5 * jax.random.normal(jax.random.PRNGKey(seed + 100), (80, 2))
    U, diag = jax.jit(lambda *a: rssac.rssac_step(model, s, *a))(x, t, U0, ctx, samples)
    risk = float(rssac.entropic_risk(model.sample_costs(x, t, U, ctx, samples), theta))
    return U, diag, risk


def test_theta_to_zero_gives_the_risk_neutral_plan():
    U0, d0, _ = _plan(0.0)
    U1, d1, _ = _plan(1e-4)
    assert int(d0["nominal_candidate"]) == int(d1["nominal_candidate"])
    np.testing.assert_allclose(U1, U0, atol=1e-3)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("theta", [0.0, 1.0])
def test_chosen_perturbation_never_raises_the_sampled_risk(seed, theta):
    _, diag, risk = _plan(theta, seed)
    assert float(diag["risk"]) <= float(diag["risk_nominal"]) + 1e-5
    assert risk == pytest.approx(float(diag["risk"]), rel=1e-4, abs=1e-4)


def test_nominal_candidates():
    U = jnp.ones((30, 2))
    s = rssac.RSSACSettings(horizon_s=0.6, tcalc=0.1)
    cands = rssac.nominal_candidates(U, s, 0.02, 0.4)
    assert cands.shape == (17, 30, 2)
    np.testing.assert_array_equal(cands[0], U)
    np.testing.assert_allclose(cands[1:, 5:25], np.broadcast_to(cands[1:, 5:6], (16, 20, 2)))
    np.testing.assert_array_equal(cands[1:, :5], 1.0)
    np.testing.assert_allclose(np.linalg.norm(cands[1:, 10], axis=1), [2.0] * 8 + [4.0] * 8, rtol=1e-5)
    only = rssac.nominal_candidates(U, rssac.NominalSearchSettings(horizon_s=0.6), 0.02, 0.4)
    np.testing.assert_array_equal(only[0], 0.0)


def test_epsilon_candidates_follow_the_authors_grid():
    U = jnp.zeros((20, 2))
    v = jnp.array([1.0, -1.0])
    cands = rssac.epsilon_candidates(U, v, 10, (0.0, 0.01, 0.04), 0.02)
    np.testing.assert_array_equal(cands[0], 0.0)
    np.testing.assert_allclose(cands[1, 10], 0.5 * v)  # ε < dtc: the value at τ, scaled by ε/dtc
    assert np.count_nonzero(np.asarray(cands[1]).any(axis=1)) == 1
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(cands[2]).any(axis=1)), [9, 10])


# -- exhaustive search --------------------------------------------------------------------------------
def test_exhaustive_search_picks_the_brute_force_minimum():
    assert primitive_sequences(ExhaustiveSearchSettings()).shape == (6561, 4, 2)
    env = _env(CROSS)
    agent = agents.make("exhaustive_search", env, depth=2, directions=4, num_samples=5)
    obs, info = env.reset(seed=0)
    for _ in range(30):  # the pedestrian is near the robot's path
        obs, *_, info = env.step(np.array([-1.0, 0.0], np.float32))
    x, t, ctx = agent.model.plan_inputs(obs, info)
    samples = agent.model.sample_world(jax.random.PRNGKey(0), ctx, 5)
    plan, best, risks = agent._search(x, t, ctx, samples, agent._sequences)
    brute = [float(jnp.mean(agent.model.sample_costs(x, t, jnp.repeat(seq, 20, axis=0), ctx, samples)))
             for seq in agent._sequences]
    assert len(brute) == 25 and float(best) == pytest.approx(min(brute), rel=1e-5)
    np.testing.assert_allclose(risks, brute, rtol=1e-5, atol=1e-6)


# -- episodes -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,settings", [
    ("rssac", {"horizon_s": 1.2, "num_samples": 4}), ("rssac", {"horizon_s": 1.2, "num_samples": 4, "theta": 1.0}),
    ("nominal_search", {"horizon_s": 1.2, "num_samples": 4}),
    ("exhaustive_search", {"depth": 2, "directions": 4, "num_samples": 4}), ("bic", {})])
def test_planner_episodes(name, settings):
    env = _env(CROSS, max_steps=12)
    agent = agents.make(name, env, **settings)
    info, last = smoke_episode(agent, env)
    assert not last.get("failed", False) and np.isfinite(info["min_distance"])
    clone = pickle.loads(pickle.dumps(agent))
    obs, info = env.reset(seed=1)
    agent.reset(seed=1)
    clone.reset(seed=1)
    np.testing.assert_allclose(agent.act(obs, info), clone.act(obs, info), atol=1e-6)


def test_planners_say_they_need_the_info_dict():
    env = _env(CROSS)
    agent = agents.make("rssac", env, horizon_s=1.2, num_samples=2)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="info"):
        agent.act(obs)


def test_rssac_on_the_synthetic_crowd_is_safer_than_driving_blind():
    """The reference follower that ignores the crowd (nominal search with no candidates) against RSSAC."""
    env = _env(max_steps=40)
    results = {}
    for name, settings in {"rssac": {}, "blind": {"amplitudes": (), "perturb": False}}.items():
        agent = agents.make("rssac", env, horizon_s=2.4, num_samples=10, **settings)
        dists = [smoke_episode(agent, env, seed)[0]["min_distance"] for seed in range(3)]
        results[name] = np.mean(dists)
    assert results["rssac"] > results["blind"]


def test_rendering_with_the_planners_predictions():
    env = gym.make(NAV, render_mode="rgb_array")
    agent = agents.make("rssac", env, horizon_s=1.2, num_samples=3)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    env.step(agent.act(obs, info))
    plain = env.render()
    env.unwrapped.show_predictions(agent.last_info["predictions"])
    drawn = env.render()
    assert drawn.shape == plain.shape and (drawn != plain).any()
    with pytest.raises(ValueError, match="shape"):
        env.unwrapped.show_predictions(np.zeros((3, 2)))


class _SamplingStub:
    """An agent that brakes and claims every world sample puts the pedestrian at ``point``."""

    def __init__(self, point):
        self.point, self.last_info = point, {}

    def reset(self, seed=None):
        samples = np.zeros((4, 3, 2, 1))
        samples[:, 1, :, 0] = self.point
        self.world_samples = None if self.point is None else samples

    def act(self, observation, info=None):
        return np.zeros(2, np.float32)


def test_planner_sample_coupling_draws_the_pedestrian_from_the_planners_samples():
    from cagefree.evaluation import run_episode
    coupled = _env(CROSS, pedestrian_truth="planner_samples", max_steps=6)
    row = run_episode(_SamplingStub((1.0, 2.0)), coupled, seed=3, record=True)
    measured = [info["pedestrians"].history[0, -1] for info in row["env_infos"]]
    per = coupled.unwrapped._per_measurement
    assert row["truth_from_planner"] == 6 // per > 0
    np.testing.assert_allclose(measured[per - 1], (1.0, 2.0))
    plain = run_episode(_SamplingStub(None), _env(CROSS, max_steps=6), seed=3, record=True)
    fallback = run_episode(_SamplingStub(None), coupled, seed=3, record=True)  # no samples: independent draws
    assert fallback["truth_from_planner"] == 0.0
    for a, b in zip(plain["env_infos"], fallback["env_infos"]):
        np.testing.assert_array_equal(a["pedestrians"].history, b["pedestrians"].history)
    with pytest.raises(ValueError, match="pedestrian_truth"):
        _env(NAV, pedestrian_truth="planner_samples")
    with pytest.raises(ValueError, match="shape"):
        coupled.unwrapped.take_planner_samples(np.zeros((4, 2)))


def test_rssac_hands_its_world_samples_over():
    env = _env(CROSS, pedestrian_truth="planner_samples")
    agent = agents.make("rssac", env, num_samples=6)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    agent.act(obs, info)
    assert agent.world_samples.shape[0] == 6 and agent.world_samples.shape[2] == 2
    env.unwrapped.take_planner_samples(agent.world_samples)
    assert env.unwrapped._planner_next.shape == (6, 2)
