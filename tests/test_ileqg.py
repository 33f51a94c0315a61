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


@pytest.mark.parametrize("n", [5, 20, 40])  # unrolled (n <= UNROLL_MAX_DIM) and the column loop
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
    np.testing.assert_allclose(np.asarray(cho_solve(L, jnp.asarray(b[:, 0]))), np.linalg.solve(A, b[:, 0]),
                               rtol=1e-3, atol=1e-4)  # a vector right-hand side
    batch = jnp.stack([jnp.asarray(A), jnp.asarray(A + np.eye(n))])
    Ls, oks = jax.vmap(cho_factor)(batch)  # under vmap (no LAPACK batch split over threads)
    assert bool(jnp.all(oks))
    np.testing.assert_allclose(np.asarray(Ls[1]), np.linalg.cholesky(A + np.eye(n)), rtol=1e-4, atol=1e-5)
    singular = A.copy()
    singular[-1, -1] = -1.0  # the last pivot is not positive
    L_bad, ok_bad = cho_factor(jnp.asarray(singular))
    assert not bool(ok_bad) and np.all(np.isfinite(np.asarray(L_bad)))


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


def test_a_given_initial_linearization_is_the_same_solve(pc_env):
    """``initial_linearization`` (RAT iLQR's θ samples share it): the same solve as linearising U0's rollout in
    the loop, in every lane of a vmap over θ, capped or not; the controls are clipped into the box first."""
    from cagefree.agents.ileqg import nominal_linearization

    model = pc_env.unwrapped.model
    x, t = model.split_observation(pc_env.reset(seed=1)[0])
    U0 = 3.0 * jnp.ones((12, 2))  # partly outside the box
    lin0 = nominal_linearization(model.dynamics, model.cost, model.terminal_cost, jnp.asarray(x), U0, t,
                                 float(model.dt), ILEQGOptions(), model.action_low, model.action_high)

    def run(theta, cap, lin):
        return ileqg_solve(model.dynamics, model.cost, model.terminal_cost, model.noise_cov, jnp.asarray(x), U0,
                           theta, t, float(model.dt), ILEQGOptions(max_evaluations=cap), model.action_low,
                           model.action_high, initial_linearization=lin)

    thetas = jnp.array([0.0, 0.5, 4.0], jnp.float32)
    for cap in (1, 2, None):
        plain = jax.jit(jax.vmap(lambda th: run(th, cap, None)))(thetas)
        given = jax.jit(jax.vmap(lambda th: run(th, cap, lin0)))(thetas)
        np.testing.assert_array_equal(np.asarray(given.evaluations), np.asarray(plain.evaluations))
        np.testing.assert_allclose(np.asarray(given.U), np.asarray(plain.U), atol=1e-5)
        np.testing.assert_allclose(np.asarray(given.value), np.asarray(plain.value), rtol=1e-5)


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


def _affine_noise_lq_oracle(A, B, Q, R, Qf, G, x0, T):
    """Exact dynamic programming for x⁺ = Ax + Bu + N(x, u) w, w ~ N(0, I_p), N = Σ_l G[l] z_l affine in
    z = (x, u, 1) (G (n+m+1, n, p)), cost ½xᵀQx + ½uᵀRu, terminal ½xᵀQf x: the value is quadratic in x and the
    policy affine. Returns (gains (T, m, n), offsets (T, m), value at x0)."""
    n, m = B.shape
    k = n + m + 1
    V = np.zeros((n + 1, n + 1))   # V(x) = ½ [x 1] V [x 1]ᵀ
    V[:n, :n] = Qf
    AB1 = np.zeros((n + 1, k))     # [x⁺ mean; 1] = AB1 z
    AB1[:n, :n], AB1[:n, n:n + m], AB1[n, k - 1] = A, B, 1.0
    gains, offsets = [None] * T, [None] * T
    for t in reversed(range(T)):
        H = AB1.T @ V @ AB1 + np.einsum("lip,ij,mjp->lm", G, V[:n, :n], G)  # E[2V(x⁺)] as a form in z
        H[:n, :n] += Q
        H[n:n + m, n:n + m] += R
        Huu, Hux, Hu1 = H[n:n + m, n:n + m], H[n:n + m, :n], H[n:n + m, k - 1]
        K, c = -np.linalg.solve(Huu, Hux), -np.linalg.solve(Huu, Hu1)
        gains[t], offsets[t] = K, c
        P = np.zeros((k, n + 1))   # z = P [x 1] under the policy
        P[:n, :n] = np.eye(n)
        P[n:n + m, :n], P[n:n + m, n] = K, c
        P[k - 1, n] = 1.0
        V = P.T @ H @ P
    x1 = np.append(x0, 1.0)
    return np.array(gains), np.array(offsets), 0.5 * x1 @ V @ x1


def test_state_and_control_dependent_noise_is_exact_on_an_affine_noise_lq_problem():
    """iLQG with a noise factor N(x, u) affine in (x, u) (the van den Berg/Todorov-Li terms F_i, G_i) equals exact
    dynamic programming: control-dependent noise makes the optimal controller cautious (smaller gains) and
    the x- and constant-noise interaction gives a feed-forward offset."""
    rng = np.random.default_rng(1)
    n, m, p, T_ = 2, 1, 2, 10
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    Q, R, Qf = np.diag([1.0, 0.2]), np.array([[0.05]]), np.diag([4.0, 1.0])
    G = 0.2 * rng.standard_normal((n + m + 1, n, p))
    x0 = np.array([1.0, -0.5])
    gains, offsets, value = _affine_noise_lq_oracle(A, B, Q, R, Qf, G, x0, T_)
    with jax.enable_x64(True):
        Aj, Bj, Gj = jnp.asarray(A), jnp.asarray(B), jnp.asarray(G)
        dyn = lambda x, u, t: Aj @ x + Bj @ u
        noise = lambda x, u, t: jnp.einsum("l,lip->ip", jnp.concatenate([x, u, jnp.ones(1)]), Gj)
        cost = lambda x, u, t: 0.5 * (x @ Q @ x + u @ R @ u)
        term = lambda x, t: 0.5 * x @ Qf @ x
        solve = jax.jit(lambda x: ileqg_solve(dyn, cost, term, None, x, jnp.zeros((T_, m)), 0.0, 0.0, 0.1,
                                              noise_factor=noise, noise_rows=None))
        sol = jax.tree_util.tree_map(np.asarray, solve(jnp.asarray(x0)))
        with pytest.raises(ValueError, match="theta must be 0"):
            ileqg_solve(dyn, cost, term, None, jnp.asarray(x0), jnp.zeros((T_, m)), 0.5, 0.0, 0.1, noise_factor=noise)
    np.testing.assert_allclose(sol.L, gains, atol=1e-8)
    x, us = x0, []
    for t in range(T_):  # the noiseless nominal under the optimal affine policy
        us.append(gains[t] @ x + offsets[t])
        x = A @ x + B @ us[-1]
    np.testing.assert_allclose(sol.U, np.array(us), atol=1e-8)
    assert float(sol.value) == pytest.approx(value, rel=1e-9)
    assert bool(sol.converged)


def test_line_search_on_the_expected_cost():
    """line_search_value="expected_cost" (the candidate's own cost, standard iLQG) also finds the LQR optimum;
    the returned expected cost equals the cost-to-go once converged; an unknown choice raises ValueError."""
    m = MODEL
    args = (m.dynamics, m.cost, m.terminal_cost, m.noise_cov, jnp.asarray(X0, jnp.float32), jnp.zeros((T, m.action_dim)),
            0.0, 0.0, m.dt)
    sol = ileqg_solve(*args, ILEQGOptions(line_search_value="expected_cost"))
    np.testing.assert_allclose(np.asarray(sol.L), np.array(leqg_riccati(MODEL, T, 0.0)[0]), atol=1e-5)
    assert bool(sol.converged) and float(sol.expected_cost) == pytest.approx(float(sol.value), rel=1e-5)
    with pytest.raises(ValueError, match="line_search_value"):
        ileqg_solve(*args, ILEQGOptions(line_search_value="cost"))


@pytest.mark.parametrize("scale", [1.0, 1e3])
def test_entropic_noise_term_is_accurate_from_theta_zero_to_breakdown(scale):
    """−(1/2θ) log det(I − θA) in float32 against float64 eigenvalues, for θ from 1e-8/‖A‖ to 0.95 θ_crit: the
    series branch must hold where (1/θ)·log det of the Cholesky diagonal loses n·eps/θ (34 states as on
    highway-env), and both branches must agree where they meet."""
    from cagefree.agents.ileqg import _entropic_noise_term
    radius = ILEQGOptions().logdet_series_radius
    rng = np.random.default_rng(3)
    G = rng.normal(size=(34, 34))
    A = scale * (G @ G.T / 34 + np.diag(rng.uniform(0, 1, 34))) - 0.3 * scale * np.eye(34)  # indefinite, symmetric
    lam = np.linalg.eigvalsh(A)
    theta_crit = 1.0 / lam.max()
    term = jax.jit(lambda th: _entropic_noise_term(jnp.asarray(A, jnp.float32), cho_factor(
        jnp.eye(34) - th * jnp.asarray(A, jnp.float32))[0], th, radius))
    at_switch = [x * radius / np.linalg.norm(A) for x in (0.999, 1.001)]
    for theta in np.concatenate([np.geomspace(1e-8, 0.95, 25) * theta_crit, at_switch]):
        exact = -0.5 / theta * np.sum(np.log1p(-theta * lam))
        got = float(term(jnp.float32(theta)))
        assert got == pytest.approx(exact, rel=2e-5, abs=2e-5 * np.abs(lam).sum()), theta
    # the Cholesky diagonal alone is off by more than that tolerance at small θ (what the series is for)
    chol = -np.sum(np.log(np.diagonal(np.asarray(cho_factor(jnp.eye(34) - 1e-7 * theta_crit
                                                              * jnp.asarray(A, jnp.float32))[0])))) / (1e-7 * theta_crit)
    assert abs(chol - 0.5 * np.trace(A)) > 2e-5 * np.abs(lam).sum()


def test_logdet_series_radius_is_validated_and_zero_is_the_cholesky_form():
    m = MODEL
    run = lambda radius, theta: ileqg_solve(m.dynamics, m.cost, m.terminal_cost, m.noise_cov, jnp.asarray(X0, jnp.float32),
                                            jnp.zeros((T, m.action_dim)), theta, 0.0, m.dt,
                                            ILEQGOptions(logdet_series_radius=radius))
    with pytest.raises(ValueError, match="logdet_series_radius must be in"):
        run(0.6, 0.1)
    # at a moderate θ both forms give the LEQG value to float32 accuracy
    assert float(run(0.0, 0.05).value) == pytest.approx(float(run(0.5, 0.05).value), rel=1e-5)
