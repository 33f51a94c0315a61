"""T-LQG (cagefree.agents.tlqg): the NLP on a linear-Gaussian problem with a closed-form optimum and Kalman
covariances, the LQR gains against a direct Riccati computation and the DARE, smoke episodes on both belief
envs, bad settings, and Ipopt failures that are reported instead of raised."""
import pickle
from dataclasses import dataclass

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from cagefree import agents
from cagefree.agents.tlqg import TLQG, TLQGPlanner, TLQGSettings, lqr_gains, symmetric_kl
from cagefree.evaluation import evaluate
from cagefree.filters import GaussianBelief
from cagefree.protocols import TLQGModel
from conftest import smoke_episode

TRACKING = "cagefree/RangeOnlyTrackingBelief-v0"
MANIPULATION = "cagefree/ObjectManipulationBelief-v0"
DT = 0.5
A = np.array([[1.0, DT], [0.0, 1.0]])
B = np.array([[0.5 * DT**2], [DT]])
C = np.array([[1.0, 0.0]])
Q = np.diag([0.01, 0.04])      # per second: T-LQG adds it per step unscaled unless scale_process_noise
R = np.array([[0.25]])
W = np.diag([1.0, 0.5])        # stage and (×TERMINAL) terminal weight on the mean and on the covariance
CU = np.array([0.3])
TERMINAL = 5.0
TARGET = np.array([1.0, 0.0])


@dataclass(frozen=True)
class LinearGaussian:
    """A double integrator x = (position, velocity), u = force, y = position + v: the EKF covariance recursion
    is the Kalman filter's, independent of u, and the cost is quadratic in the mean, so the NLP is a QP whose
    optimum is the LQ answer. ``nan_cost`` makes the terminal cost NaN (a failing NLP)."""

    nan_cost: bool = False
    dt = DT
    action_low = np.array([-50.0], np.float32)
    action_high = np.array([50.0], np.float32)
    control_cost_diag = CU
    tlqg_blocks = ((0, 2),)
    tlqg_lqr_state_cost = np.array([2.0, 1.0])
    tlqg_process_noise = Q

    def split_belief_observation(self, observation):
        obs = np.asarray(observation, np.float32)
        if obs.shape != (7,):
            raise ValueError(f"observation must have shape (7,), got {obs.shape}")
        return np.zeros(0, np.float32), GaussianBelief(obs[:2], obs[2:6].reshape(2, 2)), float(obs[-1])

    def tlqg_joint(self, r, belief):
        return belief.mean, belief.cov

    def tlqg_step(self, x, u):
        return jnp.asarray(A) @ x + jnp.asarray(B) @ u

    def tlqg_observe(self, x, u, v):
        return jnp.asarray(C) @ x + v

    def tlqg_observation_noise(self, x, u):
        return jnp.asarray(R)

    def _state_cost(self, x, P):
        e = x - jnp.asarray(TARGET)
        return 0.5 * e @ jnp.asarray(W) @ e + 0.5 * jnp.trace(jnp.asarray(W) @ P)

    def tlqg_stage_cost(self, x, P, u):
        return self._state_cost(x, P) + 0.5 * jnp.sum(jnp.asarray(CU) * u**2)

    def tlqg_terminal_cost(self, x, P):
        return TERMINAL * self._state_cost(x, P) + (jnp.nan if self.nan_cost else 0.0)

    def tlqg_nominal(self, x):
        return -0.5 * x[:1]


def _lq_optimum(x0, N):
    """argmin over U (N,) of Σ_k [½(x_{k+1}−x*)ᵀW(x_{k+1}−x*) + ½Cu u_k²]·dt + TERMINAL·½(x_N−x*)ᵀW(x_N−x*),
    x_{k+1} = A x_k + B u_k (the traces are constants): the stacked states X = Φx0 + ΓU make it a QP."""
    Phi = np.vstack([np.linalg.matrix_power(A, k + 1) for k in range(N)])
    Gamma = np.zeros((2 * N, N))
    for k in range(N):
        for j in range(k + 1):
            Gamma[2 * k:2 * k + 2, j] = (np.linalg.matrix_power(A, k - j) @ B)[:, 0]
    weights = scipy.linalg.block_diag(*[W * DT] * (N - 1), W * DT + TERMINAL * W)
    e0 = Phi @ x0 - np.tile(TARGET, N)
    hess = Gamma.T @ weights @ Gamma + CU[0] * DT * np.eye(N)
    return -np.linalg.solve(hess, Gamma.T @ weights @ e0)


def _kalman(P0, N, q_scale):
    Ps = [P0]
    for _ in range(N):
        pred = A @ Ps[-1] @ A.T + Q * q_scale
        K = pred @ C.T / (C @ pred @ C.T + R)
        P = (np.eye(2) - K @ C) @ pred
        Ps.append(0.5 * (P + P.T))
    return np.array(Ps)


def _riccati(X, U, Cs, Cu):
    """Direct backward Riccati recursion along a linear plan: L_k = (Cu + BᵀSB)⁻¹BᵀSA, S ← AᵀSA − AᵀSBL + Cs."""
    S, gains = Cs, []
    for _ in range(len(U)):
        L = np.linalg.solve(Cu + B.T @ S @ B, B.T @ S @ A)
        S = A.T @ S @ A - A.T @ S @ B @ L + Cs
        gains.append(L)
    return np.array(gains[::-1])


def test_the_test_model_is_a_tlqg_model():
    assert isinstance(LinearGaussian(), TLQGModel)


@pytest.mark.parametrize("hessian,scale_q", [("differences", False), ("autodiff", True), ("lbfgs", False)])
def test_nlp_reaches_the_lq_optimum_and_the_kalman_covariances(hessian, scale_q):
    N = 6
    planner = TLQGPlanner(LinearGaussian(), TLQGSettings(horizon_steps=N, hessian=hessian,
                                                         scale_process_noise=scale_q))
    x0, P0 = np.array([-1.0, 0.5]), np.array([[2.0, 0.3], [0.3, 1.0]])
    plan = planner.solve(x0, P0, planner.initial_guess(x0, P0), offline=True)
    assert plan.converged and plan.status == "Solve_Succeeded"
    U_star = _lq_optimum(x0, N)
    np.testing.assert_allclose(plan.U[:, 0], U_star, atol=1e-5)
    np.testing.assert_allclose(plan.P, _kalman(P0, N, DT if scale_q else 1.0), rtol=1e-10, atol=1e-12)
    X = [x0]
    for u in U_star:
        X.append(A @ X[-1] + B @ [u])
    np.testing.assert_allclose(plan.X, np.array(X), atol=1e-5)


def test_lqr_gains_match_a_direct_riccati_recursion_and_the_dare():
    model = LinearGaussian()
    Cs, Cu = np.diag(model.tlqg_lqr_state_cost), np.diag(CU)
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for N in (1, 7):
            X, U = rng.standard_normal((N, 2)), rng.standard_normal((N, 1))
            np.testing.assert_allclose(np.asarray(lqr_gains(model, jnp.asarray(X), jnp.asarray(U))),
                                       _riccati(X, U, Cs, Cu), rtol=1e-10)
        L = np.asarray(lqr_gains(model, jnp.zeros((300, 2)), jnp.zeros((300, 1))))
    S = scipy.linalg.solve_discrete_are(A, B, Cs, Cu)
    np.testing.assert_allclose(L[0], np.linalg.solve(Cu + B.T @ S @ B, B.T @ S @ A), rtol=1e-8)


def test_symmetric_kl_of_gaussians():
    blocks = ((0, 1), (1, 3))
    mean = np.array([0.0, 1.0, 2.0])
    cov = np.diag([1.0, 2.0, 3.0])
    assert symmetric_kl(blocks, mean, cov, mean, cov) == pytest.approx(0.0, abs=1e-12)
    shifted = mean + np.array([1.0, 0.0, 0.0])
    assert symmetric_kl(blocks, mean, cov, shifted, cov) == pytest.approx(0.5)  # ½(½ + ½) for d = 1, σ² = 1
    broken = cov.copy()
    broken[2, 2] = -1.0  # not positive definite: its eigenvalue is floored at 1e-6, as the authors'
    assert np.isfinite(symmetric_kl(blocks, mean, cov, mean, broken))


def _check_episode(env_id, steps, **overrides):
    env = gym.make(env_id, config={"max_steps": steps})
    agent = agents.make("tlqg", env, **overrides)
    _, last = smoke_episode(agent, env)  # every action in the action space
    assert np.all(np.isfinite(agent.plan.U)) and agent.plan.L.shape[0] == agent.settings.horizon_steps
    rows = evaluate(lambda e: agent, env, episodes=1, seed=3)
    assert rows[0]["replanned_mean"] > 0 and np.isfinite(rows[0]["solve_time_mean"])
    clone = pickle.loads(pickle.dumps(agent))
    obs, _ = env.reset(seed=1)
    clone.reset(seed=1)
    action = clone.act(obs)
    assert env.action_space.contains(action) and np.all(np.isfinite(action))
    env.close()
    return rows[0]


def test_tracking_smoke_episode():
    row = _check_episode(TRACKING, 12)  # replans at steps 0 and 10 (the horizon end)
    assert row["replanned_mean"] == pytest.approx(2 / 12) and np.isfinite(row["worst_entropy_final"])


def test_manipulation_smoke_episode_with_warm_start():
    row = _check_episode(MANIPULATION, 4, warm_start=True, offline_solves="first", offline_max_cpu_time=1.0)
    assert np.isfinite(row["residual_norm_final"]) and np.isfinite(row["kl_mean"])


@pytest.mark.parametrize("key,value", [("kl_threshold", -1.0), ("horizon_steps", 0), ("online_max_iter", -3),
                                       ("offline_max_cpu_time", 0.0), ("hessian", "newton"),
                                       ("offline_solves", "sometimes"), ("gradient_speed", float("nan"))])
def test_bad_settings_raise_showing_the_value(key, value):
    env = gym.make(MANIPULATION)
    with pytest.raises(ValueError, match=f"{key}={value!r}"):
        agents.make("tlqg", env, **{key: value})


def test_the_number_of_decision_variables_is_bounded():
    with pytest.raises(ValueError, match=r"horizon_steps · action dim <= 2000 decision variables, got 1000 · 3"):
        agents.make("tlqg", gym.make(MANIPULATION), horizon_steps=1000)


def test_nominal_guess_needs_a_nominal_controller():
    env = gym.make(TRACKING)
    with pytest.raises(ValueError, match="tlqg_nominal"):
        agents.make("tlqg", env, initial_guess="nominal")


def test_tlqg_needs_a_belief_env():
    with pytest.raises(ValueError, match="belief env"):
        agents.make("tlqg", gym.make("cagefree/ObjectManipulation-v0"))


def test_ipopt_stopping_early_is_reported_not_raised():
    planner = TLQGPlanner(LinearGaussian(), TLQGSettings(horizon_steps=4, online_max_iter=0))
    x0, P0 = np.array([-1.0, 0.5]), np.eye(2)
    guess = planner.initial_guess(x0, P0)
    plan = planner.solve(x0, P0, guess)
    assert not plan.converged and plan.status == "Maximum_Iterations_Exceeded" and plan.iterations == 0
    np.testing.assert_allclose(plan.U, guess, atol=1e-1)  # the last iterate: the guess pushed into the box
    env = gym.make(TRACKING, config={"max_steps": 12})  # the smoke test's model: its compiled functions
    agent = agents.make("tlqg", env, online_max_iter=0)
    obs, _ = env.reset(seed=0)
    action = agent.act(obs)
    assert env.action_space.contains(action) and np.all(np.isfinite(action))
    assert agent.last_info["converged"] is False and agent.last_info["ipopt_status"] == "Maximum_Iterations_Exceeded"


def test_a_nan_objective_is_reported_not_raised():
    planner = TLQGPlanner(LinearGaussian(nan_cost=True), TLQGSettings(horizon_steps=4))
    x0, P0 = np.array([-1.0, 0.5]), np.eye(2)
    guess = planner.initial_guess(x0, P0)
    plan = planner.solve(x0, P0, guess)
    assert not plan.converged and "Invalid" in plan.status
    assert np.all(np.isfinite(plan.U)) and np.all(np.isfinite(plan.L))


def _native_manipulation_nlp(model, x0, P0, N):
    """The manipulation NLP written directly in CasADi MX expressions, as the authors' ``Opti`` built it
    (an independent oracle: the formulas of ``reference_code_facts.md`` §2.1, §2.2 and §2.7, not cagefree's)."""
    import casadi as cs

    p, dt = model.params, model.dt
    Cs, cu, goal = np.diag(p.state_cost), p.control_cost, np.array(p.goal)

    def f(x, u):
        th, vx, vy, w, m, J, rx, ry, mu = (x[i] for i in range(2, 11))
        alpha = (-(rx * cs.sin(th) + ry * cs.cos(th)) * u[0] + (rx * cs.cos(th) - ry * cs.sin(th)) * u[1] + u[2]) / J
        return x + dt * cs.vertcat(vx, vy, w, (u[0] - mu * vx) / m, (u[1] - mu * vy) / m, alpha, 0, 0, 0, 0, 0)

    def h(x, u):
        px, py, th, vx, vy, w, m, J, rx, ry, mu = (x[i] for i in range(11))
        c, s = cs.cos(th), cs.sin(th)
        rwx, rwy = rx * c - ry * s, rx * s + ry * c
        alpha = (-(rx * s + ry * c) * u[0] + (rx * c - ry * s) * u[1] + u[2]) / J
        ax, ay = (u[0] - mu * vx) / m, (u[1] - mu * vy) / m
        return cs.vertcat(px + rwx, py + rwy, th, vx - w * rwy, vy + w * rwx, w, ax - alpha * rwy - w * w * rwx,
                          ay + alpha * rwx - w * w * rwy, alpha)

    xs, xn, us, Ps = cs.MX.sym("x", 11), cs.MX.sym("xn", 11), cs.MX.sym("u", 3), cs.MX.sym("P", 11, 11)
    A, H = cs.jacobian(f(xs, us), xs), cs.jacobian(h(xn, us), xn)
    pred = A @ Ps @ A.T + np.diag(p.process_noise)
    K = cs.mrdivide(pred @ H.T, H @ pred @ H.T + np.diag(p.sensor_noise))
    new = (cs.DM.eye(11) - K @ H) @ pred
    cov = cs.Function("cov", [xs, xn, us, Ps], [0.5 * (new + new.T)])
    step = cs.Function("f", [xs, us], [f(xs, us)])

    def state_cost(x, P):
        e = x[:6] - goal
        return 0.5 * cs.trace(P @ Cs) + 0.5 * cs.dot(e, cs.DM(Cs[:6, :6]) @ e)

    U = cs.MX.sym("U", 3 * N)
    x, P, J = cs.DM(x0), cs.DM(P0), 0
    for k in range(N):
        u = U[3 * k:3 * k + 3]
        x_next = step(x, u)
        P, x = cov(x, x_next, u, P), x_next
        J = J + (state_cost(x, P) + 0.5 * cu * cs.dot(u, u)) * dt
    return cs.nlpsol("native", "ipopt", {"x": U, "f": J + state_cost(x, P)},
                     {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"})


def test_manipulation_nlp_matches_a_native_casadi_formulation():
    """From the prior, the JAX-callback NLP and the authors'-style CasADi expression NLP reach the same optimum
    (the stage cost's θ error is wrapped in cagefree's and not in the native one: the same for these plans)."""
    from cagefree.models import manipulation as mp

    model = mp.ManipulationModel(mp.ManipulationParams(max_steps=4))  # the smoke test's: its compiled functions
    b = mp.prior(model.params)
    x0, P0 = np.asarray(b.mean, np.float64), np.asarray(b.cov, np.float64)
    planner = TLQGPlanner(model, TLQGSettings(offline_max_cpu_time=60.0))
    guess = planner.initial_guess(x0, P0)
    plan = planner.solve(x0, P0, guess, offline=True)
    native = _native_manipulation_nlp(model, x0, P0, 10)
    solution = native(x0=guess.reshape(-1), lbx=-3.0, ubx=3.0)
    assert plan.converged and native.stats()["success"]
    assert plan.cost == pytest.approx(float(solution["f"]), rel=1e-8)
    np.testing.assert_allclose(plan.U.reshape(-1), np.asarray(solution["x"]).reshape(-1), atol=1e-6)
