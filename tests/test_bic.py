"""BIC: the LQ first input against a batch least-squares oracle, the projection onto the buffered input cell
against an independent solver, the empty cell, NaN rows, observation checks and pickling."""
import pickle
from dataclasses import dataclass

import numpy as np
import pytest
from gymnasium import spaces
from scipy.optimize import minimize

from cagefree import agents
from cagefree.agents.bic import BIC, BICSettings, buffered_input_cell, double_integrator, lq_first_input, \
    project_onto_cell

OBS = spaces.Box(-np.inf, np.inf, (4,), np.float32)


@dataclass(frozen=True)
class CellModel:
    """A BufferedCellModel whose cell inputs are whatever the caller put into ``info``."""
    dto: float = 0.1
    control_limit: float = 1e6
    position_weight: float = 1.0
    control_weight: float = 0.05

    def cell_inputs(self, observation, info):
        return info["position"], info["velocity"], info["others"], info["reference"]


def make_agent(**model_fields) -> BIC:
    model = CellModel(**model_fields)
    limit = np.float32(model.control_limit)
    return BIC(model, spaces.Box(-limit, limit, (2,), np.float32), OBS, BICSettings())


def cell_info(others=(), position=(0.0, 0.0), velocity=(0.0, 0.0), reference=None, steps=12):
    if reference is None:
        reference = np.linspace(0.2, 2.4, steps)[:, None] * np.array([1.0, 0.0])
    return {"position": np.array(position, float), "velocity": np.array(velocity, float),
            "others": np.array(others, float).reshape(-1, 2), "reference": np.asarray(reference, float)}


def batch_lq_oracle(x0, reference, dt, wp, wu):
    """All N inputs of the same problem from its stacked predictions: X = Φ x0 + Γ U, normal equations."""
    A, B = double_integrator(dt)
    N = len(reference)
    Phi = np.vstack([np.linalg.matrix_power(A, k)[:2] for k in range(1, N + 1)])          # positions only
    Gamma = np.zeros((2 * N, 2 * N))
    for k in range(1, N + 1):
        for j in range(k):
            Gamma[2 * (k - 1):2 * k, 2 * j:2 * j + 2] = (np.linalg.matrix_power(A, k - 1 - j) @ B)[:2]
    H = wp * Gamma.T @ Gamma + wu * np.eye(2 * N)
    return np.linalg.solve(H, wp * Gamma.T @ (reference.reshape(-1) - Phi @ x0)).reshape(N, 2)


def qp_oracle(u0, G, h):
    """An independent solve of min ‖u − u0‖² s.t. G u ≤ h (SLSQP, tight tolerance)."""
    res = minimize(lambda u: np.sum((u - u0) ** 2), u0, jac=lambda u: 2 * (u - u0), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda u: h - G @ u, "jac": lambda u: -G}],
                   options={"ftol": 1e-12, "maxiter": 500})
    assert res.success
    return res.x


@pytest.mark.parametrize("dt", [0.05, 0.1, 0.4])
@pytest.mark.parametrize("steps", [1, 3, 12])
def test_lq_first_input_equals_the_batch_least_squares_oracle(dt, steps):
    rng = np.random.default_rng(steps)
    for _ in range(3):
        x0, reference = rng.normal(size=4), rng.normal(size=(steps, 2)) * 3
        wp, wu = rng.uniform(0.5, 5), rng.uniform(0.01, 1)
        u0 = lq_first_input(x0, reference, dt, wp, wu)
        np.testing.assert_allclose(u0, batch_lq_oracle(x0, reference, dt, wp, wu)[0], rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("limit", [1e6, 0.5])
def test_without_others_the_action_is_the_lq_input_scaled_to_the_limit(limit):
    agent = make_agent(control_limit=limit)
    info = cell_info(velocity=(0.3, -0.2))
    action = agent.act(np.zeros(4), info)
    u0 = lq_first_input(np.r_[info["position"], info["velocity"]], info["reference"], 0.1, 1.0, 0.05)
    expected = u0 * min(1.0, limit / np.linalg.norm(u0))
    assert action.dtype == np.float32 and action.shape == (2,)
    np.testing.assert_allclose(action, expected, rtol=1e-5)
    assert not agent.last_info["infeasible"] and not agent.last_info["projected"]
    assert agent.last_info["num_constraints"] == 0 and agent.last_info["compute_time"] > 0


def test_an_infeasible_lq_input_is_projected_onto_the_cell():
    agent = make_agent()
    # moving at 3 m/s towards two others 1 m ahead: the cell forces braking, the LQ input accelerates
    info = cell_info(others=[(1.0, 0.4), (1.0, -0.3), (-4.0, 2.0)], velocity=(3.0, 0.0))
    action = agent.act(np.zeros(4), info).astype(np.float64)
    G, h = buffered_input_cell(info["position"], info["velocity"], info["others"], 0.1, 0.8)
    u0 = lq_first_input(np.r_[info["position"], info["velocity"]], info["reference"], 0.1, 1.0, 0.05)
    assert np.any(G @ u0 > h) and agent.last_info["projected"] and not agent.last_info["infeasible"]
    assert agent.last_info["num_constraints"] == 3
    assert np.all(G @ action <= h + 1e-6 * (1 + np.abs(h)))
    np.testing.assert_allclose(action, qp_oracle(u0, G, h), rtol=1e-5, atol=1e-4)
    # the next position is in the buffered Voronoi cell: at least min_distance / 2 from every bisector
    p_next = info["position"] + info["velocity"] * 0.1 + 0.5 * action * 0.1 ** 2
    for q in info["others"]:
        a = (q - info["position"]) / np.linalg.norm(q - info["position"])
        assert a @ (p_next - (info["position"] + q) / 2) <= -0.4 + 1e-6


def test_projection_equals_an_independent_qp_solve_on_random_cells():
    rng = np.random.default_rng(0)
    for _ in range(40):
        M = rng.integers(1, 8)
        G = rng.normal(size=(M, 2))
        h = G @ rng.normal(size=2) + rng.uniform(0, 1, M)       # feasible by construction
        u0 = rng.normal(size=2) * 5
        u, projected = project_onto_cell(u0, G, h)
        assert u is not None and np.all(G @ u <= h + 1e-8)
        assert projected == bool(np.any(G @ u0 > h))
        np.testing.assert_allclose(u, qp_oracle(u0, G, h), atol=1e-5)


def test_a_feasible_lq_input_is_returned_unchanged():
    agent = make_agent()
    info = cell_info()
    alone = agent.act(np.zeros(4), info)
    far = agent.act(np.zeros(4), {**info, "others": np.array([(-5.0, 0.0), (3.0, 9.0), (0.0, -6.0)])})
    assert not agent.last_info["projected"] and agent.last_info["num_constraints"] == 3
    np.testing.assert_array_equal(far, alone)


def test_an_empty_cell_brakes_and_says_so():
    agent = make_agent(control_limit=2.0)
    around = 0.2 * np.array([(np.cos(a), np.sin(a)) for a in (0.0, 2.1, 4.2)])
    info = cell_info(others=np.vstack([around, [(0.0, 0.0)]]), velocity=(0.5, 0.1))   # one exactly on top
    action = agent.act(np.zeros(4), info)
    assert agent.last_info["infeasible"] and agent.last_info["num_constraints"] == 3
    assert np.all(np.isfinite(action)) and np.linalg.norm(action) <= 2.0 + 1e-5
    np.testing.assert_allclose(action, -2.0 * np.array([0.5, 0.1]) / np.linalg.norm([0.5, 0.1]), rtol=1e-5)


def test_nan_rows_are_ignored_and_bad_observations_raise():
    agent = make_agent()
    others = np.array([(1.0, 0.4), (np.nan, np.nan), (1.0, -0.3), (np.nan, 2.0)])
    info = cell_info(others=others, velocity=(3.0, 0.0))
    with_nan = agent.act(np.zeros(4), info)
    assert agent.last_info["num_constraints"] == 2
    clean = agent.act(np.zeros(4), {**info, "others": others[[0, 2]]})
    np.testing.assert_array_equal(with_nan, clean)
    with pytest.raises(ValueError, match="shape"):
        agent.act(np.zeros(3), info)
    with pytest.raises(ValueError, match="finite"):
        agent.act(np.array([0.0, np.nan, 0.0, 0.0]), info)


def test_a_short_reference_is_held_and_a_long_one_cut_to_the_horizon():
    agent = make_agent()
    x0 = np.zeros(4)
    long = cell_info(steps=30)
    short = cell_info(reference=np.array([(1.0, 2.0)]))
    np.testing.assert_allclose(agent.act(x0, long), lq_first_input(x0, long["reference"][:12], 0.1, 1.0, 0.05),
                               rtol=1e-5)
    np.testing.assert_allclose(agent.act(x0, short), lq_first_input(x0, np.tile([1.0, 2.0], (12, 1)), 0.1, 1.0,
                                                                    0.05), rtol=1e-5)


def test_settings_models_and_registry():
    assert agents.factory_of("bic") is BIC and "BIC" in agents.__all__
    with pytest.raises(ValueError):
        BICSettings(min_distance=0.0)
    with pytest.raises(ValueError):
        BICSettings(lq_steps=0)
    with pytest.raises(ValueError, match="BIC needs a BufferedCellModel"):
        BIC(object(), spaces.Box(-1, 1, (2,), np.float32), OBS)


def test_pickling_round_trips():
    agent = make_agent(control_limit=5.0)
    agent.reset(seed=3)
    info = cell_info(others=[(1.0, 0.4), (1.0, -0.3)], velocity=(3.0, 0.0))
    clone = pickle.loads(pickle.dumps(agent))
    np.testing.assert_array_equal(clone.act(np.zeros(4), info), agent.act(np.zeros(4), info))
    assert clone.settings == agent.settings and clone.model == agent.model
