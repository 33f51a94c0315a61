"""RAT iLQR's cross-entropy search over θ against a known s0(θ) + d/θ curve; PETS improves on its guess."""
import gymnasium as gym
import numpy as np
import pytest

from cagefree.agents import PETS, RATiLQR, ILEQGAgent
from cagefree.agents.pets import PETSSettings
from cagefree.agents.rat_ilqr import RATiLQRSettings
from oracles import LinearModel, entropic_risk, leqg_riccati

T = 6
SCALAR = LinearModel(A=np.eye(1), B=np.eye(1), Q=np.eye(1), R=np.eye(1), Qf=np.eye(1), Wm=0.5 * np.eye(1))
X0 = np.array([1.0])
OBS = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
ACT = gym.spaces.Box(-10, 10, (1,), np.float32)


def objective(theta, d):
    gains, _ = leqg_riccati(SCALAR, T, theta)
    return np.inf if gains is None else entropic_risk(SCALAR, gains, X0, theta) + d / theta


@pytest.mark.parametrize("d", [0.3, 1.0])
def test_cem_finds_the_minimiser_of_s0_plus_d_over_theta(d):
    grid = np.linspace(0.01, 3.0, 3000)
    curve = np.array([objective(th, d) for th in grid])
    best = grid[np.argmin(curve)]
    assert 0.05 < best < grid[np.isfinite(curve)].max() * 0.95  # an interior minimiser
    agent = RATiLQR(SCALAR, ACT, OBS, RATiLQRSettings(kl_bound=d, horizon_steps=T, cem_iterations=8))
    agent.reset(seed=0)
    agent.act(np.array([1.0, 0.0], np.float32))
    info = agent.last_info
    theta_star = info["theta_star"]
    assert objective(theta_star, d) <= curve.min() * 1.01
    assert abs(theta_star - best) < 0.15 * best
    assert 0 < info["theta_ratio"] <= 1 and theta_star <= info["theta_max"]
    assert info["cost_to_go"] == pytest.approx(objective(theta_star, d) - d / theta_star, rel=1e-3)


def test_zero_kl_bound_is_ilqg():
    rat = RATiLQR(SCALAR, ACT, OBS, RATiLQRSettings(kl_bound=0.0, horizon_steps=T))
    ilqg = ILEQGAgent(SCALAR, ACT, OBS, ILEQGAgent.Settings(horizon_steps=T))  # θ = 0 by default
    obs = np.array([1.0, 0.0], np.float32)
    rat.reset(seed=0)
    ilqg.reset(seed=0)
    np.testing.assert_allclose(rat.act(obs), ilqg.act(obs), atol=1e-6)
    assert rat.last_info["theta_star"] == 0.0


def test_use_theta_max_executes_theta_max():
    agent = RATiLQR(SCALAR, ACT, OBS, RATiLQRSettings(kl_bound=0.5, horizon_steps=T, use_theta_max=True))
    agent.reset(seed=1)
    agent.act(np.array([1.0, 0.0], np.float32))
    info = agent.last_info
    assert info["theta_star"] == info["theta_max"] > 0 and info["theta_ratio"] == 1.0


def test_pets_lowers_the_cost_of_a_deterministic_problem():
    model = LinearModel(A=np.eye(2), B=np.eye(2), Q=np.eye(2), R=0.1 * np.eye(2), Qf=5 * np.eye(2),
                        Wm=1e-6 * np.eye(2), u_max=1.5)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    act_space = gym.spaces.Box(-1.5, 1.5, (2,), np.float32)
    agent = PETS(model, act_space, obs_space, PETSSettings(horizon_steps=8, num_particles=2))
    agent.reset(seed=0)
    x0 = np.array([2.0, -1.0], np.float32)

    def cost(U):
        x, J = x0.astype(float), 0.0
        for u in U:
            J += 0.5 * x @ x + 0.05 * u @ u
            x = x + u
        return J + 2.5 * x @ x

    agent.act(np.append(x0, 0.0))
    plan = agent._plan
    assert cost(plan) < 0.5 * cost(np.zeros_like(plan))
    assert agent.last_info["best_sampled_cost"] == pytest.approx(cost(plan), rel=0.5)


def test_compiled_search_is_seeded_and_capped():
    """Every θ draw comes from the agent's seed; each sample solve stops at sample_max_evaluations."""
    obs = np.array([1.0, 0.0], np.float32)

    def run(seed, cap=8):
        agent = RATiLQR(SCALAR, ACT, OBS, RATiLQRSettings(kl_bound=1.0, horizon_steps=T, sample_max_evaluations=cap))
        agent.reset(seed=seed)
        agent.act(obs)
        return agent.last_info

    a, b, c = run(0), run(0), run(1)
    assert a["theta_star"] == b["theta_star"] and a["cem_evaluations"] == b["cem_evaluations"]
    assert a["theta_star"] != c["theta_star"]
    assert a["cem_batch_evaluations"] <= 8 * a["batch_solves"]
    assert run(0, cap=1)["cem_evaluations"] == 10 * run(0, cap=1)["batch_solves"]


def test_line_search_value_reaches_the_solver_and_is_validated():
    """The settings' line_search_value is the one ileqg_solve gets (configs/highway.yaml sets expected_cost);
    the default stays the reference code's cost_to_go, and an unknown value names the allowed ones."""
    from cagefree.agents.rat_ilqr import ILEQGSettings

    assert ILEQGSettings().options().line_search_value == "cost_to_go"
    assert RATiLQRSettings(kl_bound=0.1, line_search_value="expected_cost").options().line_search_value == \
        "expected_cost"
    with pytest.raises(ValueError, match="line_search_value.*'expected_cost'"):
        ILEQGSettings(line_search_value="cost")


@pytest.mark.parametrize("adapt", [True, False])
def test_adapt_cem_init_carries_or_resets_the_first_theta_distribution(adapt):
    """RATiLQR.jl doubles the next step's first θ distribution after a fully valid first batch; with
    adapt_cem_init False each step starts from (mu_init, sigma_init) and still finds the minimiser."""
    d = 1.0
    grid = np.linspace(0.01, 3.0, 3000)
    best = grid[np.argmin([objective(th, d) for th in grid])]
    settings = RATiLQRSettings(kl_bound=d, horizon_steps=T, cem_iterations=8, adapt_cem_init=adapt)
    agent = RATiLQR(SCALAR, ACT, OBS, settings)
    agent.reset(seed=0)
    for _ in range(3):
        agent.act(np.array([1.0, 0.0], np.float32))
        if not adapt:
            assert abs(agent.last_info["theta_star"] - best) < 0.15 * best
    start = (settings.mu_init, settings.sigma_init)
    if adapt:  # halved or doubled by the first batches' breakdowns, in proportion
        assert agent._cem_init != start and agent._cem_init[1] == pytest.approx(2 * agent._cem_init[0])
    else:
        assert agent._cem_init == start
    agent.reset(seed=0)
    assert agent._cem_init == start
