"""T-LQG (Rafieisakhaei, Chakravorty & Kumar, 2017) as the thesis' authors ran it as a baseline
(``reference_code_facts.md`` §1.6 and §2.7: their ``baseline_implementations/tlqg.py`` and ``tlqg.jl``).

Planning: an NLP over the controls u_0 … u_{N−1} of the nominal trajectory, whose states and EKF covariances
follow from them (single shooting, as the authors' CasADi ``Opti``: only U is a decision variable):

    x_{k+1} = f(x_k, u_k),   P⁻ = A P_k Aᵀ + Q,   P_{k+1} = (I − K H) P⁻,   K = P⁻Hᵀ(H P⁻ Hᵀ + M R Mᵀ)⁻¹,
    min_U  Σ_k c(x_{k+1}, P_{k+1}, u_k)·dt + c_N(x_N, P_N)   subject to  u_low ≤ u_k ≤ u_high,

with A = ∂f/∂x at (x_k, u_k), H = ∂h/∂x and M = ∂h/∂v at (x_{k+1}, u_k, v = 0), R evaluated at (x_{k+1}, u_k)
(the authors': ``R = obs_cov(f(x, u))``, H taken at ``x_new``), all from a ``cagefree.protocols.TLQGModel``.
Ipopt (through CasADi, the authors' tool) solves it with Newton steps (``hessian``). Execution: the finite-horizon LQR
on the plan, ``L_k = (Cu + BᵀSB)⁻¹BᵀSA``, ``S ← AᵀSA − AᵀSBL + Cs`` from ``S_N = Cs`` (A, B at the plan's
(x_k, u_k)), acts ``u = sat(−L_k(µ − x_k) + u_k)`` on the current belief mean µ. Replanning: when the plan
is used up (N steps) or when the symmetric KL ``½(KL(a‖b) + KL(b‖a))`` between the planned and the current
belief, summed over the belief's Gaussian blocks, exceeds ``kl_threshold`` (the authors' dth, per scenario
in ``configs/``); a covariance that is not positive definite has its eigenvalues floored at 1e-6 first, as
theirs.

How CasADi gets the model: the objective is ONE jit-compiled JAX function of U (the model's own functions,
``jax.jacfwd`` for A, H, M), and CasADi calls it, its gradient (``jax.value_and_grad``) and its Hessian
through ``casadi.Callback``s, in float64. The Hessian is by default central differences of that exact
gradient (``hessian="differences"``; ``jax.hessian`` of the rollout, ``"autodiff"``, is exact but was far
slower on CPU XLA; ``"lbfgs"`` lets Ipopt approximate it). The model's dynamics and costs are thus defined
once, by the model; CasADi never sees an expression of its own.

The authors' choices kept (named QUIRKs in the reference facts, or found in their code):

- Q is added per step *unscaled by dt* (``P⁻ = A P Aᵀ + Q`` with Q the per-second process noise, where the
  env's filters use Q·dt); ``scale_process_noise=True`` multiplies it by dt instead.
- Every solve starts from the roll-out of a controller from the current mean: the unit-norm gradient
  controller ``u = −s·g/(‖g‖ + 1e-10)``, g = ∂/∂u of the terminal cost after one covariance step at u = 0
  (``initial_guess="gradient"``: the authors' ``gradient_control``, written as ∂/∂u, which points the same
  way as their ∂/∂(robot position) for a velocity-controlled robot), or the model's ``tlqg_nominal``
  (``initial_guess="nominal"``, e.g. a position controller). ``warm_start=True`` starts from
  the previous solution instead, shifted to now, its tail filled by that controller.
- The Ipopt limits: online ``max_iter = 50``, ``max_cpu_time = 0.2`` s; offline 3000 and 250 s. The authors'
  figure runs used the online limits for every solve (their ``"tlqg"`` mode; ``offline_solves="none"``), and
  the offline ones for every solve of one seed only to time them (``"tlqg_offline"``; ``"all"``);
  ``"first"`` solves the first plan of an episode offline. A solve that stops without converging keeps
  Ipopt's last iterate (as the authors' ``opti.debug`` values) and says so in ``last_info``.
- The LQR's state error ``µ − x_k`` is a plain difference (no angle wrapping), and the stage cost is taken at
  the belief after each step.

``last_info``: ``replanned`` (0/1), ``plan_step`` (steps since the plan), ``kl`` (when compared), and at a
replan ``solve_time`` (s: Ipopt with the roll-out and the LQR gains), ``offline``, ``converged``,
``ipopt_iterations``, ``ipopt_status`` (text), ``plan_cost``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BeliefAgent
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit
from cagefree.protocols import TLQGModel

MAX_HORIZON_STEPS = 1000
MAX_DECISION_VARIABLES = 2000  # horizon_steps · m: a dense Hessian, 2·(this) gradient calls per Ipopt iteration
DIFFERENCE_STEP = 1e-5  # relative step of the central differences of the gradient (≈ eps^(1/3))
EIGEN_FLOOR = 1e-6  # the authors' floor on the eigenvalues of a covariance that is not positive definite


@dataclass(frozen=True)
class TLQGSettings(Validated):
    horizon_steps: int = param(10, ge=1, le=MAX_HORIZON_STEPS,
        doc="planned steps of the NLP (N)", unit="env steps", thesis="10 (Th/dto = 2 s / 0.2 s)")
    kl_threshold: float = param(1e6, gt=0, allow_inf=True,
        doc="replan when the symmetric KL between the belief and the plan's exceeds it (dth)",
        unit="nats")
    initial_guess: str = param("nominal", choices=("nominal", "gradient", "zero"),
        doc="controller rolled out as every solve's start: 'nominal', 'gradient' or 'zero'")
    gradient_speed: float = param(1.0, gt=0, le=1e6,
        doc="norm of the gradient controller's control", unit='action units', thesis='1')
    warm_start: bool = param(False,
        doc="start from the previous solution instead of the controller roll-out", thesis="false (the authors' code)")
    offline_solves: str = param("none", choices=("none", "first", "all"),
        doc="which solves get the offline Ipopt limits: 'none', 'first' or 'all'",
        thesis="none (the authors' figure runs)")
    online_max_iter: int = param(50, ge=0, le=10**6,
        doc="Ipopt iterations of an online solve", thesis="50")
    online_max_cpu_time: float = param(0.2, gt=0, le=1e6,
        doc="Ipopt CPU time of an online solve", unit="s", thesis="0.2")
    offline_max_iter: int = param(3000, ge=0, le=10**6,
        doc="Ipopt iterations of an offline solve", thesis="3000")
    offline_max_cpu_time: float = param(250.0, gt=0, le=1e6,
        doc="Ipopt CPU time of an offline solve", unit="s", thesis="250")
    scale_process_noise: bool = param(False,
        doc="P⁻ = APAᵀ + Q·dt instead of the authors' + Q", thesis="false (the authors' code)")
    # Ipopt's Hessian of the objective: central differences of the exact (autodiff) gradient, 2·N·m gradient
    # calls ("differences"); forward-over-reverse autodiff ("autodiff": exact, but on CPU XLA measured 4-50x
    # slower per call and up to 1.5 min to compile, docs/agents.md#t-lqg); Ipopt's limited-memory BFGS ("lbfgs")
    hessian: str = param("differences", choices=("differences", "autodiff", "lbfgs"),
        doc="Ipopt's objective Hessian: 'differences' of the exact gradient, 'autodiff' or 'lbfgs'")


class Plan(NamedTuple):
    """A solved T-LQG plan: controls U (N, m), nominal means X (N+1, n) and covariances P (N+1, n, n) from
    the current belief on, LQR gains L (N, m, n), the NLP's cost and Ipopt's report."""

    U: np.ndarray
    X: np.ndarray
    P: np.ndarray
    L: np.ndarray
    cost: float
    converged: bool
    status: str
    iterations: int
    solve_time: float


# ---------------------------------------------------------------------------------------------------
# The NLP's functions: pure JAX over a TLQGModel (jit-compiled per model, in float64).
# ---------------------------------------------------------------------------------------------------

def covariance_step(model, scale_q: bool, x, P, u):
    """One step of the nominal trajectory and the EKF covariance recursion -> (x⁺ (n,), P⁺ (n, n))."""
    x_next = model.tlqg_step(x, u)
    A = jax.jacfwd(model.tlqg_step)(x, u)
    R = jnp.asarray(model.tlqg_observation_noise(x_next, u), x.dtype)
    v0 = jnp.zeros(R.shape[0], x.dtype)
    H = jax.jacfwd(model.tlqg_observe, argnums=0)(x_next, u, v0)
    M = jax.jacfwd(model.tlqg_observe, argnums=2)(x_next, u, v0)
    Q = jnp.asarray(model.tlqg_process_noise, x.dtype) * (model.dt if scale_q else 1.0)
    P_pred = A @ P @ A.T + Q
    S = H @ P_pred @ H.T + M @ R @ M.T
    K = jnp.linalg.solve(S, H @ P_pred).T  # P⁻Hᵀ S⁻¹ (S and P⁻ symmetric)
    P_next = (jnp.eye(x.shape[0], dtype=x.dtype) - K @ H) @ P_pred
    return x_next, 0.5 * (P_next + P_next.T)


def rollout(model, scale_q: bool, x0, P0, U):
    """The nominal trajectory under U (N, m): X (N+1, n), P (N+1, n, n) and the NLP's cost."""

    def step(carry, u):
        x, P = carry
        x, P = covariance_step(model, scale_q, x, P, u)
        return (x, P), (x, P, model.tlqg_stage_cost(x, P, u) * model.dt)

    (xN, PN), (X, Ps, stage) = jax.lax.scan(step, (x0, P0), U)
    cost = jnp.sum(stage) + model.tlqg_terminal_cost(xN, PN)
    return jnp.concatenate([x0[None], X]), jnp.concatenate([P0[None], Ps]), cost


def _action_dim(model) -> int:
    return int(np.shape(model.action_low)[0])


def objective(model, scale_q: bool, u_flat, x0, P0):
    """The NLP's cost of the flat controls (N·m,), row-major (N, m)."""
    return rollout(model, scale_q, x0, P0, u_flat.reshape(-1, _action_dim(model)))[2]


def objective_and_gradient(model, scale_q: bool, u_flat, x0, P0):
    """(cost, ∂cost/∂u (N·m,)) by reverse-mode autodiff."""
    return jax.value_and_grad(objective, argnums=2)(model, scale_q, u_flat, x0, P0)


def objective_hessian(model, scale_q: bool, u_flat, x0, P0):
    """The exact Hessian (N·m, N·m) by forward-over-reverse autodiff (``hessian="autodiff"``)."""
    return jax.hessian(objective, argnums=2)(model, scale_q, u_flat, x0, P0)


def guess_control(model, kind: str, speed: float, scale_q: bool, x, P):
    """The initial-guess controller at the belief N(x, P) (clipped to the action box)."""
    m = _action_dim(model)
    if kind == "nominal":
        u = model.tlqg_nominal(x)
    elif kind == "gradient":
        g = jax.grad(lambda u_: model.tlqg_terminal_cost(*covariance_step(model, scale_q, x, P, u_)))(
            jnp.zeros(m, x.dtype))
        u = -speed * g / (jnp.linalg.norm(g) + 1e-10)
    else:
        u = jnp.zeros(m, x.dtype)
    return jnp.clip(u, jnp.asarray(model.action_low, x.dtype), jnp.asarray(model.action_high, x.dtype))


def guess_rollout(model, kind: str, speed: float, scale_q: bool, steps: int, x0, P0):
    """The controller rolled out over ``steps`` steps from N(x0, P0): controls (steps, m)."""

    def step(carry, _):
        x, P = carry
        u = guess_control(model, kind, speed, scale_q, x, P)
        return covariance_step(model, scale_q, x, P, u), u

    return jax.lax.scan(step, (x0, P0), None, length=steps)[1]


def lqr_gains(model, X, U):
    """Finite-horizon LQR gains (N, m, n) along the plan (X (N, n) the states before each control of U
    (N, m)): ``L = (Cu + BᵀSB)⁻¹BᵀSA``, ``S ← AᵀSA − AᵀSBL + Cs`` backwards from S_N = Cs."""
    Cs = jnp.diag(jnp.asarray(model.tlqg_lqr_state_cost, X.dtype))
    Cu = jnp.diag(jnp.asarray(model.control_cost_diag, X.dtype))

    def back(S, xu):
        x, u = xu
        A = jax.jacfwd(model.tlqg_step, argnums=0)(x, u)
        B = jax.jacfwd(model.tlqg_step, argnums=1)(x, u)
        L = jnp.linalg.solve(Cu + B.T @ S @ B, B.T @ S @ A)
        S = A.T @ S @ A - A.T @ S @ B @ L + Cs
        return 0.5 * (S + S.T), L

    return jax.lax.scan(back, Cs, (X, U), reverse=True)[1]


def plan_arrays(model, scale_q: bool, x0, P0, U):
    """The plan of controls U (N, m): (X, P, L, cost)."""
    X, Ps, cost = rollout(model, scale_q, x0, P0, U)
    return X, Ps, lqr_gains(model, X[:-1], U), cost


def joint_belief(model, r, belief):
    return model.tlqg_joint(r, belief)


# ---------------------------------------------------------------------------------------------------
# Symmetric KL between Gaussian blocks (the replanning test), as the authors' get_symmetric_kl.
# ---------------------------------------------------------------------------------------------------

def positive_definite(cov: np.ndarray) -> np.ndarray:
    """``cov`` if it is positive definite, else its eigenvalues floored at 1e-6 (the authors' fix)."""
    cov = 0.5 * (cov + cov.T)
    try:
        np.linalg.cholesky(cov)
        return cov
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(cov)
        return (V * np.maximum(w, EIGEN_FLOOR)) @ V.T


def kl_divergence(mean1, cov1, mean2, cov2) -> float:
    """KL(N(mean1, cov1) ‖ N(mean2, cov2))."""
    d = mean2 - mean1
    solve = np.linalg.solve(cov2, np.column_stack([cov1, d]))
    logdet1, logdet2 = np.linalg.slogdet(cov1)[1], np.linalg.slogdet(cov2)[1]
    return 0.5 * float(np.trace(solve[:, :-1]) + d @ solve[:, -1] - len(d) + logdet2 - logdet1)


def symmetric_kl(blocks, mean1, cov1, mean2, cov2) -> float:
    """Σ over the blocks (start, stop) of ½(KL(1‖2) + KL(2‖1)) of the blocks' marginals."""
    total = 0.0
    for a, b in blocks:
        m1, c1 = mean1[a:b], positive_definite(cov1[a:b, a:b])
        m2, c2 = mean2[a:b], positive_definite(cov2[a:b, a:b])
        total += 0.5 * (kl_divergence(m1, c1, m2, c2) + kl_divergence(m2, c2, m1, c1))
    return total


# ---------------------------------------------------------------------------------------------------
# CasADi: the objective, its gradient and its Hessian as Callbacks around the jitted JAX functions.
# ---------------------------------------------------------------------------------------------------

def _callbacks(problem: "TLQGPlanner"):
    """The objective Callback (R^d -> R) whose Jacobian is the gradient Callback, whose Jacobian is the
    Hessian Callback. Created lazily so that importing this module does not import casadi."""
    import casadi as cs

    d = problem.num_variables

    class _Base(cs.Callback):
        def __init__(self, name: str, out_shape: tuple[int, int], fun):
            cs.Callback.__init__(self)
            self._out_shape, self._fun, self._children = out_shape, fun, []
            self.construct(name, {})

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return cs.Sparsity.dense(d, 1)

        def get_sparsity_out(self, i):
            return cs.Sparsity.dense(*self._out_shape)

        def eval(self, arg):
            u = np.asarray(arg[0], np.float64).reshape(-1)
            return [np.asarray(self._fun(u), np.float64).reshape(self._out_shape)]

    class _Hessian(_Base):
        def __init__(self):
            super().__init__("tlqg_objective_hessian", (d, d), problem.hessian)

    class _Gradient(_Base):
        def __init__(self):
            super().__init__("tlqg_objective_gradient", (1, d), problem.gradient)

        def has_jacobian(self):
            return True

        def get_jacobian(self, name, inames, onames, opts):
            child = _Hessian()
            self._children.append(child)  # CasADi does not own Python callbacks: keep them alive
            u, out = cs.MX.sym("u", d), cs.MX.sym("out", 1, d)
            return cs.Function(name, [u, out], [child(u)], inames, onames, opts)

    class _Objective(_Base):
        def __init__(self):
            super().__init__("tlqg_objective", (1, 1), problem.objective)

        def has_jacobian(self):
            return True

        def get_jacobian(self, name, inames, onames, opts):
            child = _Gradient()
            self._children.append(child)
            u, out = cs.MX.sym("u", d), cs.MX.sym("out", 1, 1)
            return cs.Function(name, [u, out], [child(u)], inames, onames, opts)

    return _Objective()


class TLQGPlanner:
    """The T-LQG NLP of a ``TLQGModel`` with ``TLQGSettings``: ``initial_guess``, ``solve`` (Ipopt) and
    ``plan_arrays``; everything in float64."""

    def __init__(self, model, settings: TLQGSettings):
        import casadi as cs

        self.model, self.settings = model, settings
        self.action_dim = _action_dim(model)
        self.num_variables = settings.horizon_steps * self.action_dim
        if self.num_variables > MAX_DECISION_VARIABLES:
            raise ValueError(f"T-LQG needs horizon_steps · action dim <= {MAX_DECISION_VARIABLES} decision "
                             f"variables, got {settings.horizon_steps} · {self.action_dim}")
        q = settings.scale_process_noise
        self._value_and_grad = shared_jit(objective_and_gradient, model, q)
        self._autodiff_hessian = shared_jit(objective_hessian, model, q) if settings.hessian == "autodiff" else None
        self._plan = shared_jit(plan_arrays, model, q)
        self._guess = shared_jit(guess_rollout, model, settings.initial_guess, settings.gradient_speed, q,
                                 settings.horizon_steps)
        self._joint = shared_jit(joint_belief, model)
        self._x0 = self._P0 = None
        self._cache: tuple[np.ndarray, float, np.ndarray] | None = None
        self._callback = _callbacks(self)
        u = cs.MX.sym("u", self.num_variables)
        nlp = {"x": u, "f": self._callback(u)}
        self._solvers = {}
        for mode, (iters, cpu) in {"online": (settings.online_max_iter, settings.online_max_cpu_time),
                                   "offline": (settings.offline_max_iter, settings.offline_max_cpu_time)}.items():
            options = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                       "ipopt.max_iter": iters, "ipopt.max_cpu_time": cpu}
            if settings.hessian == "lbfgs":
                options["ipopt.hessian_approximation"] = "limited-memory"
            self._solvers[mode] = cs.nlpsol(f"tlqg_{mode}", "ipopt", nlp, options)
        self._lbx = np.tile(np.asarray(model.action_low, np.float64), settings.horizon_steps)
        self._ubx = np.tile(np.asarray(model.action_high, np.float64), settings.horizon_steps)

    # -- the functions Ipopt calls (at the belief set by ``solve``) ------------------------------------
    def _evaluate(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        """(cost, gradient) at u; Ipopt asks for both at each accepted point, so the last one is cached."""
        if self._cache is None or not np.array_equal(self._cache[0], u):
            f, g = self._value_and_grad(u, self._x0, self._P0)
            self._cache = (u.copy(), float(f), np.asarray(g, np.float64))
        return self._cache[1], self._cache[2]

    def objective(self, u):
        return self._evaluate(u)[0]

    def gradient(self, u):
        return self._evaluate(u)[1]

    def hessian(self, u):
        if self._autodiff_hessian is not None:
            return np.asarray(self._autodiff_hessian(u, self._x0, self._P0), np.float64)
        H = np.empty((u.size, u.size))
        steps = DIFFERENCE_STEP * (1.0 + np.abs(u))
        for i, h in enumerate(steps):
            e = np.zeros_like(u)
            e[i] = h
            H[i] = (self._evaluate(u + e)[1] - self._evaluate(u - e)[1]) / (2.0 * h)
        return 0.5 * (H + H.T)

    # -- planning ------------------------------------------------------------------------------------
    def joint(self, r, belief) -> tuple[np.ndarray, np.ndarray]:
        """The belief as one Gaussian over the model's joint state, float64."""
        with jax.enable_x64(True):
            cast = lambda a: np.asarray(a, np.float64)
            mean, cov = self._joint(cast(r), jax.tree_util.tree_map(cast, belief))
        return np.asarray(mean, np.float64), np.asarray(cov, np.float64)

    def initial_guess(self, x0, P0) -> np.ndarray:
        """The initial-guess controller rolled out over the horizon from N(x0, P0): (N, m)."""
        with jax.enable_x64(True):
            return np.asarray(self._guess(np.asarray(x0, np.float64), np.asarray(P0, np.float64)), np.float64)

    def solve(self, x0, P0, U0, offline: bool = False) -> Plan:
        """Ipopt from the controls U0 (N, m) with the online or offline limits; a solve that stops early keeps
        the last iterate (a non-finite one falls back to U0)."""
        start = time.perf_counter()
        x0, P0 = np.asarray(x0, np.float64), np.asarray(P0, np.float64)
        U0 = np.clip(np.asarray(U0, np.float64).reshape(-1), self._lbx, self._ubx)
        solver = self._solvers["offline" if offline else "online"]
        with jax.enable_x64(True):
            self._x0, self._P0, self._cache = x0, P0, None
            try:
                self._evaluate(U0)  # compiles on the first solve, outside Ipopt's CPU-time limit
                result = solver(x0=U0, lbx=self._lbx, ubx=self._ubx)
            finally:
                self._x0 = self._P0 = self._cache = None
            stats = solver.stats()
            U = np.asarray(result["x"], np.float64).reshape(-1)
            if not np.all(np.isfinite(U)):
                U = U0
            U = U.reshape(-1, self.action_dim)
            X, Ps, L, cost = (np.asarray(a, np.float64) for a in self._plan(x0, P0, U))
        return Plan(U, X, Ps, L, float(cost), bool(stats.get("success", False)),
                    str(stats.get("return_status", "unknown")), int(stats.get("iter_count", -1)),
                    time.perf_counter() - start)

    def plan_arrays(self, x0, P0, U):
        """(X, P, L, cost) of controls U (N, m) from N(x0, P0), float64."""
        with jax.enable_x64(True):
            return tuple(np.asarray(a, np.float64) for a in self._plan(np.asarray(x0, np.float64),
                                                                      np.asarray(P0, np.float64),
                                                                      np.asarray(U, np.float64)))


class TLQG(BeliefAgent):
    """T-LQG on a belief env whose model is a ``cagefree.protocols.TLQGModel`` (see the module docstring)."""

    Settings = TLQGSettings
    Model = TLQGModel
    _compiled_attributes = ("planner",)

    def __init__(self, model, action_space, observation_space, settings: TLQGSettings | None = None):
        self.settings = settings = settings or TLQGSettings()
        if self.settings.initial_guess == "nominal" and model is not None and not hasattr(model, "tlqg_nominal"):
            raise ValueError(f"TLQG initial_guess='nominal' needs a model with tlqg_nominal(x) -> u; "
                             f"{type(model).__name__} has none (use initial_guess='gradient' or 'zero')")
        self._clear()
        super().__init__(model, action_space, observation_space, settings)

    def _build(self) -> None:
        self.planner = TLQGPlanner(self.model, self.settings)

    def _clear(self) -> None:
        self.plan: Plan | None = None
        self._plan_time = 0.0
        self._solves = 0

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._clear()

    def _warm_start(self, x0, P0, k: int) -> np.ndarray:
        """The previous plan's controls from step k on, its tail filled by the guess controller rolled out
        from where those controls take the current belief (every roll-out over the full horizon: one
        compiled shape)."""
        N, m = self.settings.horizon_steps, self.planner.action_dim
        head = self.plan.U[k:] if k < N else np.zeros((0, m))
        if len(head):
            X, Ps, _, _ = self.planner.plan_arrays(x0, P0, np.concatenate([head, np.zeros((N - len(head), m))]))
            x0, P0 = X[len(head)], Ps[len(head)]
        return np.concatenate([head, self.planner.initial_guess(x0, P0)[:N - len(head)]])

    def decide(self, robot, belief, t: float) -> tuple[np.ndarray, dict[str, Any]]:
        s, dt = self.settings, self.model.dt
        mean, cov = self.planner.joint(robot, belief)
        info: dict[str, Any] = {}
        k = int(round((t - self._plan_time) / dt)) if self.plan is not None else None
        replan = self.plan is None or k >= s.horizon_steps or k < 0
        if not replan:
            kl = symmetric_kl(self.model.tlqg_blocks, self.plan.X[k], self.plan.P[k], mean, cov)
            info["kl"] = kl
            replan = not kl <= s.kl_threshold  # a non-finite KL replans too
        if replan:
            offline = s.offline_solves == "all" or (s.offline_solves == "first" and self._solves == 0)
            if s.warm_start and self.plan is not None:
                U0 = self._warm_start(mean, cov, max(k, 0))
            else:
                U0 = self.planner.initial_guess(mean, cov)
            self.plan = self.planner.solve(mean, cov, U0, offline=offline)
            self._plan_time, self._solves, k = t, self._solves + 1, 0
            info.update(solve_time=self.plan.solve_time, offline=offline, converged=self.plan.converged,
                        ipopt_iterations=self.plan.iterations, ipopt_status=self.plan.status,
                        plan_cost=self.plan.cost)
        u = -self.plan.L[k] @ (mean - self.plan.X[k]) + self.plan.U[k]
        u = np.clip(u, self.action_space.low, self.action_space.high)
        return u, {"replanned": replan, "plan_step": k, **info}
