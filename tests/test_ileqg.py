"""iLQG / iLEQG against closed forms: LQR, exact LEQG, θ → 0, neurotic breakdown."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree.agents.ileqg import ILEQGOptions, cho_factor, cho_solve, ileqg_solve, linearize
from oracles import entropic_risk, leqg_riccati, random_lqg

T = 12
MODEL = random_lqg(seed=0)
X0 = np.array([1.0, -1.0, 0.5])


@pytest.fixture(scope="module")
def solve():
    m = MODEL
    return jax.jit(lambda theta: ileqg_solve(m.dynamics, m.cost, m.terminal_cost, m.noise_cov, jnp.asarray(X0, jnp.float32),
                                             jnp.zeros((T, m.action_dim)), theta, 0.0, m.dt))


def test_ilqg_equals_lqr(solve):
    sol = solve(0.0)
    gains, P0 = leqg_riccati(MODEL, T, 0.0)
    np.testing.assert_allclose(np.asarray(sol.L), np.array(gains), atol=1e-5)
    exact = 0.5 * X0 @ P0 @ X0 + sum(0.5 * np.trace(MODEL.Wm @ P) for P in _riccati_Ps(T))
    assert float(sol.value) == pytest.approx(exact, rel=1e-5)
    assert float(sol.value) == pytest.approx(entropic_risk(MODEL, gains, X0, 0.0), rel=1e-5)
    assert bool(sol.converged) and not bool(sol.breakdown)
    np.testing.assert_allclose(np.asarray(sol.U[0]), gains[0] @ X0, atol=1e-5)  # noiseless optimum


def _riccati_Ps(T):
    """P_1..P_T of the LQR recursion (for the noise term ½ Σ tr(W P_{k+1}))."""
    A, B, Q, R = MODEL.A, MODEL.B, MODEL.Q, MODEL.R
    P, out = MODEL.Qf, []
    for _ in range(T):
        out.append(P)
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A + A.T @ P @ B @ K
    return out


def _critical_theta():
    thetas = np.linspace(0.01, 20, 2000)
    feasible = [leqg_riccati(MODEL, T, th)[0] is not None for th in thetas]
    return thetas[np.argmin(feasible)]  # first infeasible θ of the exact recursion


CRITICAL = _critical_theta()


@pytest.mark.parametrize("fraction", [0.2, 0.5, 0.8, 0.95])
def test_ileqg_equals_exact_leqg(solve, fraction):
    theta = fraction * CRITICAL
    sol = solve(theta)
    gains, _ = leqg_riccati(MODEL, T, theta)
    assert gains is not None
    np.testing.assert_allclose(np.asarray(sol.L), np.array(gains), atol=1e-4)
    assert float(sol.value) == pytest.approx(entropic_risk(MODEL, gains, X0, theta), rel=1e-4)


def test_ileqg_tends_to_ilqg(solve):
    v0 = float(solve(0.0).value)
    values = [float(solve(th).value) for th in (1e-1, 1e-2, 1e-3)]
    gaps = [abs(v - v0) for v in values]
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 1e-3 * abs(v0)
    assert all(v > v0 for v in values)  # risk aversion only adds cost here


def test_breakdown_past_critical_theta(solve):
    below, above = solve(0.99 * CRITICAL), solve(1.01 * CRITICAL)
    assert np.isfinite(float(below.value)) and not bool(below.breakdown)
    assert float(above.value) == np.inf and bool(above.breakdown)


@pytest.mark.parametrize("n", [5, 20])  # unrolled (n <= UNROLL_MAX_DIM) and LAPACK
def test_cholesky(n):
    rng = np.random.default_rng(0)
    G = rng.standard_normal((n, n))
    A = G @ G.T + 0.1 * np.eye(n)
    L, ok = cho_factor(jnp.asarray(A))
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(L), np.linalg.cholesky(A), rtol=1e-4, atol=1e-5)
    b = rng.standard_normal((n, 2))
    np.testing.assert_allclose(np.asarray(cho_solve(L, jnp.asarray(b))), np.linalg.solve(A, b), rtol=1e-3, atol=1e-4)
    assert not bool(cho_factor(jnp.asarray(-A))[1])


def test_vmap_over_theta_matches_single_solves(pc_env):
    """The flat evaluation loop: a vmap lane is the same solve as alone (the batch runs as long as its slowest
    lane, finished lanes frozen); max_evaluations caps a solve at its best nominal so far."""
    model = pc_env.unwrapped.model
    x, t = model.split_observation(pc_env.reset(seed=0)[0])

    def run(theta, cap=None):
        return ileqg_solve(model.dynamics, model.cost, model.terminal_cost, model.noise_cov, jnp.asarray(x),
                           jnp.zeros((20, 2)), theta, t, float(model.dt), ILEQGOptions(max_evaluations=cap),
                           model.action_low, model.action_high)

    thetas = jnp.array([0.0, 0.5, 2.0, 8.0], jnp.float32)
    batch = jax.jit(jax.vmap(run))(thetas)
    assert len(set(np.asarray(batch.evaluations).tolist())) > 1  # lanes of different lengths
    for i, theta in enumerate(thetas):
        one = jax.jit(run)(theta)
        assert int(one.evaluations) == int(batch.evaluations[i]) and int(one.iterations) == int(batch.iterations[i])
        np.testing.assert_allclose(np.asarray(batch.U[i]), np.asarray(one.U), atol=1e-4)
        assert float(batch.value[i]) == pytest.approx(float(one.value), rel=1e-4)
    capped = jax.jit(jax.vmap(lambda th: run(th, 3)))(thetas)
    start = jax.jit(jax.vmap(lambda th: run(th, 1)))(thetas)  # the initial nominal only
    assert np.all(np.asarray(capped.evaluations) <= 3) and np.all(np.asarray(start.evaluations) == 1)
    assert np.all(np.asarray(capped.value) <= np.asarray(start.value))  # accepted steps never raise s_0
    assert not np.any(np.asarray(capped.converged) & (np.asarray(batch.evaluations) > 3))


def test_model_hessians_replace_the_projection():
    """With psd, cost_hessian/terminal_cost_hessian are what linearize uses (exact Hessians without psd); on
    the LQR problem its own (PSD) Hessians give the LQR solution again."""
    m = MODEL
    X = jnp.asarray(np.random.default_rng(0).normal(size=(T + 1, 3)), jnp.float32)
    U = jnp.zeros((T, m.action_dim))
    n, k = 3, 3 + m.action_dim
    stage = lambda x, u, t: (2.0 + t) * jnp.eye(k)
    terminal = lambda x, t: 3.0 * jnp.eye(n)
    lin = linearize(m.dynamics, m.cost, m.terminal_cost, X, U, 0.0, m.dt, True, stage, terminal)
    np.testing.assert_allclose(np.asarray(lin.cxx[4]), (2.0 + 4 * m.dt) * np.eye(n), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(lin.hxx), 3.0 * np.eye(n))
    exact = linearize(m.dynamics, m.cost, m.terminal_cost, X, U, 0.0, m.dt, False, stage, terminal)
    np.testing.assert_allclose(np.asarray(exact.hxx), np.asarray(jax.hessian(m.terminal_cost)(X[-1], T * m.dt)), rtol=1e-6)
    own = lambda x, u, t: jax.hessian(lambda z: m.cost(z[:n], z[n:], t))(jnp.concatenate([x, u]))
    sol = ileqg_solve(m.dynamics, m.cost, m.terminal_cost, m.noise_cov, jnp.asarray(X0, jnp.float32),
                      jnp.zeros((T, m.action_dim)), 0.0, 0.0, m.dt, cost_hessian=own,
                      terminal_cost_hessian=lambda x, t: jax.hessian(m.terminal_cost)(x, t))
    np.testing.assert_allclose(np.asarray(sol.L), np.array(leqg_riccati(MODEL, T, 0.0)[0]), atol=1e-5)
    with pytest.raises(ValueError, match=r"cost_hessian\(x, u, t\) must return shape \(5, 5\)"):
        linearize(m.dynamics, m.cost, m.terminal_cost, X, U, 0.0, m.dt, True, lambda x, u, t: jnp.eye(n), terminal)
