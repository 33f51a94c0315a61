"""iLEQG: iterative linear-exponential-quadratic-Gaussian control (thesis §5.3, eqs. 5.14-5.32).

Minimises the entropic risk ``R_θ(J) = (1/θ) log E[exp(θ J)]`` of the cost
``J = Σ_k cost(x_k, u_k, t_k) + terminal_cost(x_T, t_T)`` for ``x_{k+1} = dynamics(x_k, u_k, t_k) + w_k``,
``w_k ~ N(0, W)``, over a horizon of ``T`` controls. ``θ = 0`` is iLQG (risk neutral): the same code, not a
copy. Functions follow trajax's convention ``dynamics(x, u, t)``, ``cost(x, u, t)``, ``terminal_cost(x, t)``
with ``t = t0 + k·dt`` in seconds.

Backward pass (reference code RATiLQR.jl ``src/ileqg.jl``): with ``M = W⁻¹ − θS`` (must be positive
definite, else *neurotic breakdown*) and ``D = (I − θSW)⁻¹ = I + θSM⁻¹``:
``g = c_u + BᵀDs``, ``G = c_ux + BᵀDSA``, ``H = c_uu + BᵀDSB + μI``, ``L = −H⁻¹G``, ``dl = −H⁻¹g`` and
``s_k = c + s_{k+1} + ½dlᵀHdl + dlᵀg + (θ/2)sᵀM⁻¹s − (1/2θ) log det(WM)`` (``½ tr(WS)`` at θ = 0).
Everything is computed from W, never W⁻¹, so nearly deterministic components (W = 1e-11) are harmless.

Breakdown is reported as ``value = inf`` and ``breakdown = True``; it never raises.

Two choices beyond the reference code, both needed for costs with a repulsive obstacle term (on such a
cost a prototype without them planned saturating, oscillating controls and collided): (1) the Hessians of
the stage and terminal costs are projected onto the positive semidefinite cone (eigenvalues clipped at 0),
a Gauss-Newton-like approximation that keeps S PSD; a repulsive term's tangential negative curvature
otherwise makes the quadratic model unbounded, with cost-to-go values far below zero. Quadratic costs with
PSD Hessians are unchanged (so the LQR/LEQG oracles still hold exactly). A model that knows its cost's
structure can instead supply PSD Hessians itself (``cost_hessian``/``terminal_cost_hessian``, e.g. a
Gauss-Newton approximation, see ``cagefree.protocols.CurvatureModel``): the eigendecompositions of the
projection are most of a step's time on small problems. (2) Controls are clipped into
``[u_low, u_high]`` in every rollout (the "clamped" forward pass), so the plan is what the robot can execute.

State- and control-dependent noise (risk neutral only): with ``noise_factor(x, u, t) -> N`` (n, p) the step is
``x⁺ = dynamics(x, u, t) + N(x, u) w`` (plus the constant noise W, which may then be None), w ~ N(0, I_p), and
the backward pass takes the expectation of the quadratic value model through the linearised factor
``N + N_x δx + N_u δu`` (Todorov & Li 2005; van den Berg, Patil & Alterovitz 2012, whose belief-space iLQG
is this with x the belief and N the observation-driven spread of its mean): with ``F_i``, ``G_i`` the
derivatives of N's column i, ``Q_x += Σ F_iᵀSn_i``, ``Q_u += Σ G_iᵀSn_i``, ``Q_xx += Σ F_iᵀSF_i``,
``Q_uu += Σ G_iᵀSG_i``, ``Q_ux += Σ G_iᵀSF_i`` and ``s += ½ Σ n_iᵀSn_i``. ``noise_rows`` (static indices)
says which state entries the noise moves (the others' rows of N are zero), which makes these terms cheap
for a large state whose noise enters a few entries (a belief: the mean, not the covariance).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from cagefree.agents.trajectory import rollout
from cagefree.config import param
from cagefree.linalg import UNROLL_MAX_DIM, cho_factor, cho_solve  # noqa: F401  (UNROLL_MAX_DIM re-exported)


class ILEQGOptions(NamedTuple):
    """Solver settings (defaults: RATiLQR.jl ``src/ileqg.jl:191-194``)."""

    max_iterations: int = 100
    tolerance: float = 1e-2          # converged when the accepted update has max_k ‖Δu_k‖ < tolerance
    mu_min: float = 1e-6             # regularisation of H
    delta0: float = 2.0
    mu_max: float = 1e10
    line_search_factor: float = 0.5  # ε ← factor·ε
    eps_min: float = 1e-6
    psd_cost_hessian: bool = True    # project cost Hessians onto the PSD cone (see module docstring)
    max_evaluations: int | None = None  # cap on evaluations per solve; None: only the natural bound
    # What the line search compares: "cost_to_go", the backward pass's s_0 of the candidate (the reference code:
    # its cost plus the improvement the next step predicts), or "expected_cost", the candidate's own expected
    # cost Σ(c + ½tr(W S)) + h (standard iLQG; belief iLQG's choice: from the nominal controller of the agents.md case
    # the s_0 test rejected every step, 14 evaluations, while the cost of the ε = 1 step was 23% lower)
    line_search_value: str = "cost_to_go"
    # θ‖CᵀSC‖_F below which the noise term −(1/2θ) log det(I − θCᵀSC) is a series (``_entropic_noise_term``);
    # 0: always from the Cholesky diagonal, as the reference code (its rounding error grows as n·eps/θ)
    logdet_series_radius: float = 0.25
    linearize_batch: int | None = None  # None: vmap the Jacobians over every knot; k: k knots at a time (lax.map),
    #                                     much faster on CPU for a large state (a vmap over 100 knots of a 132-D
    #                                     belief's Jacobians ran > 10 min where batches of 5 take 1.3 s)


LINE_SEARCH_VALUES = ("cost_to_go", "expected_cost")  # ILEQGOptions.line_search_value's choices
MAX_LOGDET_SERIES_RADIUS = 0.5  # ILEQGOptions.logdet_series_radius's bound (the 8-term series' error ≤ 1e-3 there)


def option_param(name: str, **bounds: Any) -> Any:
    """A settings-dataclass field whose default is ``ILEQGOptions``' (the one place iLEQG's defaults live)."""
    return param(ILEQGOptions._field_defaults[name], **bounds)


def options_of(settings: Any) -> ILEQGOptions:
    """The ``ILEQGOptions`` of a settings dataclass: each option it has a field of, the default for the rest."""
    return ILEQGOptions(**{name: getattr(settings, name) for name in ILEQGOptions._fields if hasattr(settings, name)})


class Linearization(NamedTuple):
    A: jax.Array    # (T, n, n)
    B: jax.Array    # (T, n, m)
    c: jax.Array    # (T,)
    cx: jax.Array   # (T, n)
    cu: jax.Array   # (T, m)
    cxx: jax.Array  # (T, n, n)
    cuu: jax.Array  # (T, m, m)
    cux: jax.Array  # (T, m, n)
    h: jax.Array    # ()
    hx: jax.Array   # (n,)
    hxx: jax.Array  # (n, n)
    N: jax.Array | None = None   # (T, r, p) state-dependent noise factor on its rows (``noise_rows``), or None
    Nx: jax.Array | None = None  # (T, r, p, n) its derivatives
    Nu: jax.Array | None = None  # (T, r, p, m)
    noise_rows: jax.Array | None = None  # (r,) int: the state entries N moves (``noise_rows`` of the solve)


class BackwardPass(NamedTuple):
    L: jax.Array      # (T, m, n) feedback gains
    dl: jax.Array     # (T, m) feed-forward steps
    value: jax.Array  # () approximate risk-sensitive cost-to-go s_0 (inf if not ok)
    ok_H: jax.Array   # () every H positive definite
    ok_M: jax.Array   # () no neurotic breakdown
    expected: jax.Array | None = None  # () the nominal's own cost Σ(c_k + noise term_k) + h, without the
    #                                    predicted improvement (inf if not ok)


class ILEQGSolution(NamedTuple):
    X: jax.Array           # (T+1, n) nominal states
    U: jax.Array           # (T, m) nominal controls
    L: jax.Array           # (T, m, n) feedback gains: u_k = U_k + L_k (x_k − X_k)
    value: jax.Array       # () cost-to-go s_0; inf on breakdown
    iterations: jax.Array  # () accepted iterations
    breakdown: jax.Array   # () True when W⁻¹ − θS was not positive definite at the initial nominal
    converged: jax.Array   # ()
    evaluations: jax.Array  # () linearisations + backward passes (the cost unit), line-search trials included
    dl: jax.Array          # (T, m) feed-forward step of the last backward pass (≈ 0 once converged)
    expected_cost: jax.Array  # () the returned nominal's Σ(c_k + noise term_k) + h (= value once dl = 0)


class _SolveState(NamedTuple):
    X: jax.Array          # accepted nominal (X, U), its backward pass and regularisation (μ, Δ)
    U: jax.Array
    bp: BackwardPass
    mu: jax.Array
    delta: jax.Array
    eps: jax.Array        # line-search step of the next candidate
    it: jax.Array         # accepted iterations
    evals: jax.Array
    done: jax.Array
    converged: jax.Array
    first: jax.Array      # the next pass evaluates the initial nominal
    breakdown: jax.Array  # W⁻¹ − θS was not PD at the initial nominal


def _max_trials(opt: ILEQGOptions) -> int:
    """Most candidates one line search can try (ε = factor^k >= eps_min), plus one."""
    return int(math.floor(math.log(opt.eps_min) / math.log(opt.line_search_factor))) + 2


def _sym(M):
    return 0.5 * (M + jnp.swapaxes(M, -1, -2))


def _psd(M):
    """Project symmetric matrices (..., k, k) onto the PSD cone."""
    ev, V = jnp.linalg.eigh(M)
    return _sym((V * jnp.maximum(ev, 0.0)[..., None, :]) @ jnp.swapaxes(V, -1, -2))


def _over_knots(f: Callable, batch: int | None, *xs):
    """``vmap(f)(*xs)``, or ``lax.map`` over batches of ``batch`` knots."""
    if batch is None:
        return jax.vmap(f)(*xs)
    return jax.lax.map(lambda a: f(*a), xs, batch_size=batch)


def linearize(dynamics: Callable, cost: Callable, terminal_cost: Callable, X, U, t0, dt,
              psd: bool = False, cost_hessian: Callable | None = None,
              terminal_cost_hessian: Callable | None = None, noise_factor: Callable | None = None,
              noise_rows: tuple[int, ...] | None = None, batch: int | None = None) -> Linearization:
    """First-order dynamics and second-order cost expansions along (X, U); ``psd`` projects the cost
    Hessians onto the PSD cone, or, where given, takes them from ``cost_hessian(x, u, t)`` ((n+m, n+m), in
    (x, u) order) and ``terminal_cost_hessian(x, t)`` ((n, n)): PSD approximations the model supplies.
    ``noise_factor(x, u, t) -> (n, p)``: a state- and control-dependent noise factor, expanded to first order
    on its rows ``noise_rows`` (static indices; None: all). ``batch``: Jacobians over ``batch`` knots at a time
    (``lax.map``) instead of one vmap over all."""
    T, m = U.shape
    n = X.shape[1]
    ts = t0 + dt * jnp.arange(T)
    A, B = _over_knots(jax.jacfwd(dynamics, argnums=(0, 1)), batch, X[:-1], U, ts)

    def cost_z(z, t):
        return cost(z[:n], z[n:], t)

    Z = jnp.concatenate([X[:-1], U], axis=1)
    c = jax.vmap(cost_z)(Z, ts)
    cz = jax.vmap(jax.grad(cost_z))(Z, ts)
    tT = t0 + dt * T
    h = terminal_cost(X[-1], tT)
    hx = jax.grad(terminal_cost)(X[-1], tT)
    if psd and cost_hessian is not None:
        czz = _sym(jax.vmap(cost_hessian)(X[:-1], U, ts))
        if czz.shape != (T, n + m, n + m):
            raise ValueError(f"cost_hessian(x, u, t) must return shape ({n + m}, {n + m}), got {czz.shape[1:]}")
    else:
        czz = _sym(jax.vmap(jax.hessian(cost_z))(Z, ts))
        czz = _psd(czz) if psd else czz
    if psd and terminal_cost_hessian is not None:
        hxx = _sym(terminal_cost_hessian(X[-1], tT))
        if hxx.shape != (n, n):
            raise ValueError(f"terminal_cost_hessian(x, t) must return shape ({n}, {n}), got {hxx.shape}")
    else:
        hxx = _sym(jax.hessian(terminal_cost)(X[-1], tT))
        hxx = _psd(hxx) if psd else hxx
    noise = (None, None, None, None)
    if noise_factor is not None:
        rows = jnp.arange(n) if noise_rows is None else jnp.asarray(noise_rows, jnp.int32)

        def factor(x, u, t):
            return noise_factor(x, u, t)[rows]

        def factor_and_jacobians(x, u, t):
            return factor(x, u, t), *jax.jacfwd(factor, argnums=(0, 1))(x, u, t)

        N, Nx, Nu = _over_knots(factor_and_jacobians, batch, X[:-1], U, ts)
        noise = (N, Nx, Nu, rows)
    return Linearization(A, B, c, cz[:, :n], cz[:, n:], czz[:, :n, :n], czz[:, n:, n:], czz[:, n:, :n],
                         h, hx, hxx, *noise)


def _entropic_noise_term(CSC, chol_M, theta, series_radius: float):
    """−(1/2θ) log det(I − θA), A = CᵀSC (n, n) symmetric, chol_M the Cholesky factor of I − θA (θ > 0): the
    noise's share of the risk-sensitive cost-to-go. From the factor's diagonal, (1/θ)·log det loses n·eps/θ to
    rounding (about 0.2 in float32 at θ = 1e-5 with 34 states, more than d/θ moves), so where θ‖A‖_F ≤
    ``series_radius`` (``ILEQGOptions.logdet_series_radius``) it is ½ Σ_{k≤8} θ^{k−1} tr(A^k)/k instead
    (truncation ≤ 2.3e-6 relative; ½ tr(WS) at θ = 0)."""
    A2 = CSC @ CSC
    A3 = A2 @ CSC
    A4 = A2 @ A2
    traces = [jnp.trace(CSC), jnp.sum(CSC * CSC), jnp.sum(A2 * CSC), jnp.sum(A2 * A2), jnp.sum(A2 * A3),
              jnp.sum(A3 * A3), jnp.sum(A3 * A4), jnp.sum(A4 * A4)]  # tr(A^k), k = 1..8 (A symmetric)
    series = jnp.zeros((), CSC.dtype)
    for k in range(len(traces), 0, -1):  # Horner in θ
        series = traces[k - 1] / k + theta * series
    small = theta * jnp.sqrt(traces[1]) <= series_radius
    logdet_M = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol_M)))  # log det(W M)
    return jnp.where(small, 0.5 * series, -0.5 / jnp.where(theta > 0, theta, 1.0) * logdet_M)


def backward_pass(lin: Linearization, W, theta, mu,
                  series_radius: float = ILEQGOptions._field_defaults["logdet_series_radius"]) -> BackwardPass:
    """One risk-sensitive Riccati sweep (thesis eqs. 5.24-5.32) with H regularised by μI. ``W`` None: no
    constant noise (then θ must be 0); the state-dependent noise of ``lin.N`` (if any) is risk neutral."""
    n = lin.A.shape[1]
    m = lin.B.shape[2]
    I_n, I_m = jnp.eye(n), jnp.eye(m)
    C = None if W is None else jnp.linalg.cholesky(W)   # W = C Cᵀ

    def step(carry, k):
        S, s, s0, e0, ok_H, ok_M = carry
        A, B = lin.A[k], lin.B[k]
        if C is None:
            DS, Ds, ok_M_k, risk = S, s, jnp.array(True), jnp.zeros((), S.dtype)
        else:
            def risk_sensitive(S, s):
                # Cᵀ M C = I − θ CᵀSC must be PD (M = W⁻¹ − θS); then D = (I − θSW)⁻¹ = I + θ S C (CᵀMC)⁻¹ Cᵀ
                CSC = _sym(C.T @ S @ C)
                chol_M, ok = cho_factor(I_n - theta * CSC)
                SC = S @ C
                Y = cho_solve(chol_M, jnp.concatenate([SC.T, (C.T @ s)[:, None]], axis=1))  # one solve for both
                DS = _sym(S + theta * SC @ Y[:, :n])
                Ds = s + theta * SC @ Y[:, n]
                noise = _entropic_noise_term(CSC, chol_M, theta, series_radius)
                return DS, Ds, ok, 0.5 * theta * s @ (W @ Ds) + noise

            def risk_neutral(S, s):  # θ = 0: D = I, and the noise adds ½ tr(WS)
                return S, s, jnp.array(True), 0.5 * jnp.trace(W @ S)

            # a branch at run time (iLQG skips the factorisation); under vmap over θ both run, as before
            DS, Ds, ok_M_k, risk = jax.lax.cond(theta > 0, risk_sensitive, risk_neutral, S, s)
        Qx = lin.cx[k] + A.T @ Ds
        Qu = lin.cu[k] + B.T @ Ds
        Qxx = lin.cxx[k] + A.T @ DS @ A
        Quu = lin.cuu[k] + B.T @ DS @ B + mu * I_m
        Qux = lin.cux[k] + B.T @ DS @ A
        if lin.N is not None:  # E[v(x⁺)] through the linearised factor N + N_x δx + N_u δu (risk neutral)
            N, Nx, Nu, rows = lin.N[k], lin.Nx[k], lin.Nu[k], lin.noise_rows
            Srr = DS[rows][:, rows]                               # (r, r): N moves only these entries
            SN = Srr @ N                                          # (r, p)
            SNx = jnp.einsum("ac,cib->aib", Srr, Nx)              # (r, p, n)
            Qx = Qx + jnp.einsum("aib,ai->b", Nx, SN)
            Qu = Qu + jnp.einsum("aib,ai->b", Nu, SN)
            Qxx = Qxx + jnp.einsum("aib,aid->bd", Nx, SNx)
            Quu = Quu + jnp.einsum("aib,ac,cid->bd", Nu, Srr, Nu)
            Qux = Qux + jnp.einsum("aib,aid->bd", Nu, SNx)
            risk = risk + 0.5 * jnp.sum(N * SN)
        Quu = _sym(Quu)
        chol_H, ok_H_k = cho_factor(Quu)
        L = -cho_solve(chol_H, Qux)
        dl = -cho_solve(chol_H, Qu)
        S_new = _sym(Qxx + L.T @ Quu @ L + L.T @ Qux + Qux.T @ L)
        s_new = Qx + L.T @ Quu @ dl + L.T @ Qu + Qux.T @ dl
        s0_new = lin.c[k] + s0 + 0.5 * dl @ Quu @ dl + dl @ Qu + risk
        e0_new = lin.c[k] + e0 + risk
        return (S_new, s_new, s0_new, e0_new, ok_H & ok_H_k, ok_M & ok_M_k), (L, dl)

    T = lin.A.shape[0]
    init = (lin.hxx, lin.hx, lin.h, lin.h, jnp.array(True), jnp.array(True))
    (S, s, s0, e0, ok_H, ok_M), (L, dl) = jax.lax.scan(step, init, jnp.arange(T), reverse=True)
    ok = ok_H & ok_M & jnp.isfinite(s0)
    return BackwardPass(L, dl, jnp.where(ok, s0, jnp.inf), ok_H, ok_M,
                        jnp.where(ok & jnp.isfinite(e0), e0, jnp.inf))


# one trace per argument shapes, shared by every solve
_backward_pass_jit = jax.jit(backward_pass, static_argnames="series_radius")


def zeros_like_result(f: Callable, *args):
    """Zeros shaped like ``f(*args)`` (a loop carry to be overwritten by the loop's first pass)."""
    return jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(f, *args))


def _regularized_backward_pass(lin, W, theta, mu, delta, opt: ILEQGOptions, active=True):
    """Backward pass, raising μ (μ ← max(μ_min, μΔ), Δ ← max(Δ0, ΔΔ0)) until every H is PD (only while
    ``active``: a finished vmap lane must not keep the loop running). The first pass is the loop's first
    iteration, so the backward pass is compiled once."""

    def cond(c):
        bp, mu, _, first = c
        return first | (active & ~bp.ok_H & (mu < opt.mu_max))

    def body(c):
        _, mu, delta, first = c
        raised_delta = jnp.maximum(opt.delta0, delta * opt.delta0)
        mu = jnp.where(first, mu, jnp.maximum(opt.mu_min, mu * raised_delta))
        delta = jnp.where(first, delta, raised_delta)
        return _backward_pass_jit(lin, W, theta, mu, opt.logdet_series_radius), mu, delta, jnp.zeros((), bool)

    bp0 = zeros_like_result(lambda *a: _backward_pass_jit(*a, opt.logdet_series_radius), lin, W, theta, mu)
    bp, mu, delta, _ = jax.lax.while_loop(cond, body, (bp0, mu, delta, jnp.ones((), bool)))
    return bp, mu, delta


def _initial_nominal(dynamics: Callable, x0, U0, t0, dt, u_low, u_high):
    """(lo, hi, X0, U0): the control bounds (±inf where None) and the rollout of U0 clipped into them."""
    lo = -jnp.inf if u_low is None else jnp.asarray(u_low, U0.dtype)
    hi = jnp.inf if u_high is None else jnp.asarray(u_high, U0.dtype)
    U0 = jnp.clip(U0, lo, hi)
    return lo, hi, rollout(dynamics, x0, U0, t0, dt), U0


def nominal_linearization(dynamics: Callable, cost: Callable, terminal_cost: Callable, x0, U0, t0, dt,
                          options: ILEQGOptions = ILEQGOptions(), u_low=None, u_high=None,
                          cost_hessian: Callable | None = None,
                          terminal_cost_hessian: Callable | None = None) -> Linearization:
    """``linearize`` along the rollout of U0 clipped into [u_low, u_high]: what ``ileqg_solve`` evaluates first
    (its ``initial_linearization``), for constant noise (no ``noise_factor``)."""
    _, _, X0, U0 = _initial_nominal(dynamics, x0, U0, t0, dt, u_low, u_high)
    return linearize(dynamics, cost, terminal_cost, X0, U0, t0, dt, options.psd_cost_hessian, cost_hessian,
                     terminal_cost_hessian, batch=options.linearize_batch)


def ileqg_solve(dynamics: Callable, cost: Callable, terminal_cost: Callable, W, x0, U0, theta, t0, dt,
                options: ILEQGOptions = ILEQGOptions(), u_low=None, u_high=None,
                cost_hessian: Callable | None = None, terminal_cost_hessian: Callable | None = None,
                noise_factor: Callable | None = None, noise_rows: tuple[int, ...] | None = None,
                state_difference: Callable | None = None,
                initial_linearization: Linearization | None = None) -> ILEQGSolution:
    """Solve the iLEQG problem from the initial guess U0 (T, m); jit- and vmap-able (e.g. over θ).

    ``u_low``/``u_high`` (m,) bound the controls (clipped in every rollout); None means unbounded.
    ``cost_hessian``/``terminal_cost_hessian``: optional PSD Hessian approximations (see ``linearize``).
    ``noise_factor(x, u, t) -> (n, p)`` with ``noise_rows``: state- and control-dependent noise (see the module
    docstring; risk neutral: θ must be 0, a ValueError where θ is a concrete non-zero number). ``W`` None: no
    constant noise (θ must be 0 too). ``state_difference(x, x_ref) -> (n,)``: the deviation the feedback acts on
    (default ``x − x_ref``; e.g. wrapping an angle). ``initial_linearization``: ``linearize``'s expansion along
    U0's rollout, where the caller has it already (RAT iLQR's θ samples all start from the same nominal: under a
    vmap over θ it is then computed once, not once per sample); the first evaluation is its backward pass.

    Line search (reference code): candidates ``u = U + εdl + L(x − X)`` rolled out noiselessly are accepted
    when their re-evaluated cost-to-go is not larger; ε halves on rejection and on a failed backward pass.
    Unlike the reference code, when ε falls below ``eps_min`` the current solution is kept (a non-finite
    candidate is never accepted), the search stops as converged once ``ε·max_k‖dl_k‖ < tolerance`` (the
    step could not move a control by the tolerance any more), and μ is decreased after accepted steps
    (Tassa et al. 2012).

    The iterations and their line searches are one flat loop of evaluations (one candidate per pass, the
    same sequence of candidates as the nested loops), so that under ``vmap`` a batch costs its slowest
    lane's evaluation count; ``options.max_evaluations`` caps that count (the best nominal so far is
    returned, ``converged`` False).
    """
    if (W is None or noise_factor is not None) and not isinstance(theta, jax.core.Tracer) \
            and float(theta) != 0.0:
        raise ValueError(f"ileqg_solve: state-dependent noise (noise_factor) and W=None are risk neutral only, "
                         f"theta must be 0, got {float(theta)}")
    W = None if W is None else jnp.asarray(W)
    theta = jnp.asarray(theta, dtype=U0.dtype)
    opt = options
    difference = (lambda x, x_ref: x - x_ref) if state_difference is None else state_difference
    if opt.line_search_value not in LINE_SEARCH_VALUES:
        raise ValueError(f"ILEQGOptions.line_search_value must be one of {LINE_SEARCH_VALUES}, got "
                         f"{opt.line_search_value!r}")
    if not 0.0 <= opt.logdet_series_radius <= MAX_LOGDET_SERIES_RADIUS:
        raise ValueError(f"ILEQGOptions.logdet_series_radius must be in [0, {MAX_LOGDET_SERIES_RADIUS}], got "
                         f"{opt.logdet_series_radius!r}")
    by_cost_to_go = opt.line_search_value == "cost_to_go"
    lo, hi, X0, U0 = _initial_nominal(dynamics, x0, U0, t0, dt, u_low, u_high)
    ts = t0 + dt * jnp.arange(U0.shape[0])

    @jax.jit  # traced once for the placeholder below and the loop body
    def evaluate(X, U, mu, delta, active, W, theta, t0):
        lin = linearize(dynamics, cost, terminal_cost, X, U, t0, dt, opt.psd_cost_hessian, cost_hessian,
                        terminal_cost_hessian, noise_factor, noise_rows, opt.linearize_batch)
        return _regularized_backward_pass(lin, W, theta, mu, delta, opt, active)

    def forward(X, U, bp, eps):
        def step(x, inp):
            Xk, Uk, Lk, dlk, t = inp
            u = jnp.clip(Uk + eps * dlk + Lk @ difference(x, Xk), lo, hi)
            x_next = dynamics(x, u, t)
            return x_next, (x_next, u)

        _, (xs, us) = jax.lax.scan(step, x0, (X[:-1], U, bp.L, bp.dl, ts))
        return jnp.concatenate([x0[None], xs], axis=0), us

    def dl_norm(bp):
        return jnp.max(jnp.linalg.norm(bp.dl, axis=1))

    max_evaluations = 1 + opt.max_iterations * _max_trials(opt)
    if opt.max_evaluations is not None:
        max_evaluations = min(max_evaluations, opt.max_evaluations)
    mu0, delta0, yes = jnp.asarray(0.0, U0.dtype), jnp.asarray(opt.delta0, U0.dtype), jnp.ones((), bool)

    def cond(c):
        return c.first | (~c.done & (c.evals < max_evaluations))

    def initial_state(X, U, bp, mu, delta) -> _SolveState:
        """The loop state after evaluating the initial nominal (one evaluation)."""
        converged = bp.ok_M & (dl_norm(bp) < opt.tolerance)
        return _SolveState(X, U, bp, mu, delta, jnp.asarray(1.0, U0.dtype), jnp.asarray(0, jnp.int32),
                           jnp.asarray(1, jnp.int32), ~bp.ok_M | converged, converged, jnp.zeros((), bool), ~bp.ok_M)

    def body(c: _SolveState) -> _SolveState:
        # the first pass evaluates the initial nominal (X0, U0), later ones a line-search candidate: one
        # evaluation in the compiled program instead of two
        Xn, Un = jax.tree_util.tree_map(lambda p, q: jnp.where(c.first, p, q), (c.X, c.U),
                                        forward(c.X, c.U, c.bp, c.eps))
        bpn, mun, deltan = evaluate(Xn, Un, c.mu, c.delta, ~c.done, W, theta, t0)
        initial = initial_state(Xn, Un, bpn, mun, deltan)
        new, old = (bpn.value, c.bp.value) if by_cost_to_go else (bpn.expected, c.bp.expected)
        good = bpn.ok_H & bpn.ok_M & jnp.isfinite(bpn.value) & jnp.isfinite(new) & (new <= old + 1e-6 * jnp.abs(old))
        # accepted: converged when the update moved no control by the tolerance, or when the next line
        # search could not (its first step ε = 1 is too small); μ decreases (Tassa et al. 2012)
        it = c.it + good.astype(jnp.int32)
        small_step = jnp.max(jnp.linalg.norm(Un - c.U, axis=1)) < opt.tolerance
        conv_accept = small_step | ((dl_norm(bpn) < opt.tolerance) & (it < opt.max_iterations))
        deltan = jnp.minimum(1.0 / opt.delta0, deltan / opt.delta0)
        mun = jnp.where(mun * deltan > opt.mu_min, mun * deltan, 0.0)
        # rejected: ε shrinks; the search ends (converged if the step got below the tolerance)
        eps = c.eps * opt.line_search_factor
        tiny = eps * dl_norm(c.bp) < opt.tolerance
        pick = lambda a, b: jax.tree_util.tree_map(lambda p, q: jnp.where(good, p, q), a, b)
        X, U, bp, mu, delta = pick((Xn, Un, bpn, mun, deltan), (c.X, c.U, c.bp, c.mu, c.delta))
        step = _SolveState(X, U, bp, mu, delta, jnp.where(good, 1.0, eps).astype(c.eps.dtype), it, c.evals + 1,
                           jnp.where(good, conv_accept | (it >= opt.max_iterations), tiny | (eps < opt.eps_min)),
                           jnp.where(good, conv_accept, tiny), jnp.zeros((), bool), c.breakdown)
        return jax.tree_util.tree_map(lambda p, q: jnp.where(c.first, p, q), initial, step)

    if initial_linearization is None:  # the loop's first pass evaluates (X0, U0)
        bp0, _, _ = zeros_like_result(evaluate, X0, U0, mu0, delta0, yes, W, theta, t0)
        init = _SolveState(X0, U0, bp0, mu0, delta0, jnp.asarray(1.0, U0.dtype), jnp.asarray(0, jnp.int32),
                           jnp.asarray(0, jnp.int32), ~yes, ~yes, yes, ~yes)
    else:
        init = initial_state(X0, U0, *_regularized_backward_pass(initial_linearization, W, theta, mu0, delta0, opt))
    c = jax.lax.while_loop(cond, body, init)
    value = jnp.where(c.breakdown, jnp.inf, c.bp.value)
    return ILEQGSolution(c.X, c.U, c.bp.L, value, c.it, c.breakdown, c.converged, c.evals, c.bp.dl,
                         jnp.where(c.breakdown, jnp.inf, c.bp.expected))
