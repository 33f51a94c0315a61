"""iLQG, iLEQG(θ) and RAT iLQR (thesis Algorithm 5.1) as receding-horizon agents.

RAT iLQR plans against the worst noise distribution within KL ``kl_bound`` (d) of the Gaussian model,
which by thesis Theorem 5.1 means choosing θ to minimise ``s_0(θ) + d/θ`` where ``s_0(θ)`` is iLEQG's
cost-to-go. The outer search over θ is the cross-entropy method of RATiLQR.jl
(``src/cross_entropy_bilevel_optimization.jl``). A whole planner step (every CEM batch, its redraws, the
final solve at θ* and its breakdown retries) is one jit-compiled call, ``rat_ilqr_plan``: every solve starts
from one linearisation of the warm start, computed once; the θ samples of a
batch are solved under ``vmap`` (iLEQG's flat evaluation loop makes a batch cost its slowest lane; a sample
solve stops after ``sample_max_evaluations`` evaluations, the final solve runs to convergence), and θ is drawn
with a JAX key taken from the agent's seeded generator, so the same seed gives the same episode.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import MPCAgent
from cagefree.agents.ileqg import (LINE_SEARCH_VALUES, MAX_LOGDET_SERIES_RADIUS, ILEQGOptions, ILEQGSolution,
                                   Linearization, ileqg_solve, nominal_linearization, option_param, options_of,
                                   zeros_like_result)
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit
from cagefree.protocols import CurvatureModel


@dataclass(frozen=True)
class ILEQGSettings(Validated):
    """iLEQG settings (reference-code defaults; horizon 20 controls = the thesis' N = 19)."""

    renamed = {"horizon": "horizon_steps"}

    theta: float = param(0.0, ge=0, le=1e6,
        doc="risk sensitivity θ of iLEQG; 0 is iLQG", thesis="0 (iLQG), 1 (iLEQG row)")
    horizon_steps: int = param(20, ge=1, le=1000,
        doc="controls planned ahead", unit="env steps", thesis="20 (N = 19)")
    max_iterations: int = option_param("max_iterations", ge=1, le=1000,
        doc="accepted iLEQG iterations per solve", thesis="100 (RATiLQR.jl)")
    tolerance: float = option_param("tolerance", gt=0, le=1e3,
        doc="converged when no planned control moves by more", unit="control units", thesis="1e-2 (RATiLQR.jl)")
    mu_min: float = option_param("mu_min", gt=0, le=1e6,
        doc="smallest Levenberg–Marquardt regularisation of the backward pass", thesis="1e-6 (RATiLQR.jl)")
    delta0: float = option_param("delta0", gt=1, le=100,
        doc="growth factor of the regularisation", thesis="2 (RATiLQR.jl)")
    eps_min: float = option_param("eps_min", ge=1e-12, lt=1,
        doc="smallest line-search step before a solve gives up", thesis="1e-6 (RATiLQR.jl)")
    psd_cost_hessian: bool = option_param("psd_cost_hessian",
        doc="project cost Hessians onto the PSD cone (skipped for a CurvatureModel's Gauss–Newton ones)")
    line_search_value: str = option_param("line_search_value", choices=LINE_SEARCH_VALUES,
        doc=("what the line search compares: the candidate's backward-pass 'cost_to_go' (reference code) or its "
             "'expected_cost' (standard iLQG)"))
    logdet_series_radius: float = option_param("logdet_series_radius", ge=0, le=MAX_LOGDET_SERIES_RADIUS,
        doc=("θ‖CᵀSC‖_F below which the noise term −(1/2θ) log det(I − θCᵀSC) is an 8-term series (float32 "
             "rounding of the Cholesky form grows as n·eps/θ); 0: Cholesky always (reference code)"))
    clip_controls: bool = param(True,
        doc="plan inside the env's action box")

    def options(self) -> ILEQGOptions:
        return options_of(self)


MAX_SAMPLE_KNOTS = 100_000  # num_samples · horizon_steps: the knots (linearisations) of one CEM batch


@dataclass(frozen=True)
class RATiLQRSettings(ILEQGSettings):
    """Cross-entropy search over θ (thesis: ms = 10, me = 3, M = 5)."""

    kl_bound: float | None = param(None, ge=0, le=1e4,
        doc=("d, the KL divergence from the model's Gaussian noise the plan is robust to; required "
             "(configs/<scenario>.yaml)"),
        unit="nats")
    num_samples: int = param(10, ge=1, le=1000,
        doc="θ samples per cross-entropy batch (ms)", thesis="10")
    num_elite: int = param(3, ge=1,
        doc="elite θ samples refitting the distribution (me)", thesis="3")
    cem_iterations: int = param(5, ge=1, le=100,
        doc="cross-entropy iterations (M)", thesis="5")
    mu_init: float = param(1.0, gt=0, le=1e6,
        doc="mean of the first θ distribution", thesis="1")
    sigma_init: float = param(2.0, gt=0, le=1e6,
        doc="standard deviation of the first θ distribution", thesis="2")
    valid_fraction: float = param(0.5, gt=0, le=1,
        doc="λ: a batch needs max(me, λ·ms) samples without breakdown, else it is redrawn",
        thesis="0.5 (RATiLQR.jl)")
    adapt_cem_init: bool = param(True,
        doc=("carry the first θ distribution across steps, doubled after a fully valid first batch and halved "
             "after a short one (RATiLQR.jl); False: every step starts from (mu_init, sigma_init) (halved within "
             "the step on breakdowns). The doubling can lift the start far above θ*, where 5 iterations of the "
             "cross-entropy search collapse before they reach it"), thesis="True (RATiLQR.jl)")
    use_theta_max: bool = param(False,
        doc="plan at the largest θ without breakdown: the 'iLEQG with θ_max' baseline")
    max_redraws: int = param(20, ge=1, le=100,
        doc="cap on redraws of one cross-entropy batch")
    sample_max_evaluations: int | None = param(8, ge=1, le=10_000,
        doc="iLEQG evaluations per θ-sample solve (None: no cap; the final solve is uncapped)", unit="evaluations")

    def check(self) -> None:
        if self.num_elite > self.num_samples:
            raise ValueError(f"RATiLQRSettings needs num_elite ({self.num_elite}) <= num_samples "
                             f"({self.num_samples})")
        if self.num_samples * self.horizon_steps > MAX_SAMPLE_KNOTS:
            raise ValueError(f"RATiLQRSettings needs num_samples · horizon_steps <= {MAX_SAMPLE_KNOTS} (the knots "
                             f"its vmapped θ solves hold), got {self.num_samples} · {self.horizon_steps}")

    def cem_options(self) -> CEMOptions:
        return CEMOptions(self.num_samples, self.num_elite, self.cem_iterations,
                          max(self.num_elite, int(np.ceil(self.valid_fraction * self.num_samples))),
                          self.max_redraws, self.sample_max_evaluations)


class CEMOptions(NamedTuple):
    """Static settings of the cross-entropy search over θ (see ``RATiLQRSettings``)."""

    num_samples: int
    num_elite: int
    iterations: int
    need: int          # valid samples a batch needs: max(me, ⌈λ·ms⌉)
    max_redraws: int
    max_evaluations: int | None  # cap on each sample's iLEQG evaluations (the final solve has none)


class RATPlan(NamedTuple):
    """Output of ``rat_ilqr_plan``."""

    solution: ILEQGSolution  # the final solve (at ``theta``)
    theta: jax.Array         # θ of the final solve (θ* after breakdown retries)
    failures: jax.Array      # breakdowns of the final solve
    theta_max: jax.Array     # largest θ without breakdown among this step's samples (0: all broke down)
    mu: jax.Array            # CEM mean and standard deviation after the last iteration
    sigma: jax.Array
    breakdowns: jax.Array    # broken-down samples over all batches
    batches: jax.Array       # batches of num_samples solves (redraws included)
    evaluations: jax.Array   # iLEQG evaluations summed over every sample
    batch_evaluations: jax.Array  # Σ over batches of the slowest lane's evaluations (the sequential cost)
    cem_init: jax.Array      # (2,) (μ, σ) to start the next step's search from


def _model_functions(model, clip_controls: bool):
    """(dynamics, cost, terminal cost, u_low, u_high, cost Hessian, terminal cost Hessian) of a planner model:
    controls clipped to its box if asked; its own PSD cost Hessians where it is a ``CurvatureModel``."""
    low, high = (model.action_low, model.action_high) if clip_controls else (None, None)
    hessians = (model.cost_hessian, model.terminal_cost_hessian) if isinstance(model, CurvatureModel) else (None, None)
    return model.dynamics, model.cost, model.terminal_cost, low, high, *hessians


def ileqg_model_solve(model, options: ILEQGOptions, clip_controls: bool, x0, U0, theta, t0,
                      initial_linearization: Linearization | None = None):
    """iLEQG on a planner model (noise W = ``model.noise_cov``; see ``_model_functions``)."""
    dynamics, cost, terminal_cost, low, high, hessian, terminal_hessian = _model_functions(model, clip_controls)
    return ileqg_solve(dynamics, cost, terminal_cost, model.noise_cov, x0, U0, theta, t0, float(model.dt), options,
                       low, high, hessian, terminal_hessian, initial_linearization=initial_linearization)


def model_linearization(model, options: ILEQGOptions, clip_controls: bool, x0, U0, t0) -> Linearization:
    """The expansion every iLEQG solve from U0 on this model evaluates first (``nominal_linearization``)."""
    dynamics, cost, terminal_cost, low, high, hessian, terminal_hessian = _model_functions(model, clip_controls)
    return nominal_linearization(dynamics, cost, terminal_cost, x0, U0, t0, float(model.dt), options, low, high,
                                 hessian, terminal_hessian)


def _draw(key, mu, sigma, n: int):
    """n samples of θ ~ N(μ, σ²) conditioned on θ > 0 (a truncated normal: the distribution of rejection
    sampling, without its loop), floored at 1e-6; max(μ, 1e-6) where P(θ > 0) < Φ(−5) (a float32 truncated
    normal is not accurate that far out; the CEM's μ is always positive)."""
    mu, sigma = jnp.asarray(mu, jnp.float32), jnp.asarray(sigma, jnp.float32)
    lower = -mu / jnp.maximum(sigma, 1e-12)
    z = jax.random.truncated_normal(key, jnp.minimum(lower, 0.0), jnp.inf, (n,), mu.dtype)
    return jnp.where(lower > 5.0, jnp.maximum(mu, 1e-6), jnp.maximum(mu + sigma * z, 1e-6))


def solve_with_retries(solve, theta, step):
    """``solve(θ)``; on breakdown retry at θ − step (RAT iLQR's rule; halving when step is 0 or after three
    failures) down to θ = 0, which is iLQG and cannot break down; at most 80 solves. Returns (solution, θ
    used, failures). The first solve is the loop's first pass, so ``solve`` is compiled once."""
    def retry(r):
        _, theta, failures, first = r
        retried = failures + 1
        lowered = jnp.where((step > 0) & (retried <= 3), jnp.maximum(0.0, theta - step),
                            jnp.where(theta > 1e-6, 0.5 * theta, 0.0))
        theta = jnp.where(first, theta, lowered)
        return solve(theta), theta, jnp.where(first, failures, retried), jnp.zeros((), bool)

    theta = jnp.asarray(theta)
    init = (zeros_like_result(solve, theta), theta, jnp.zeros((), jnp.int32), jnp.ones((), bool))
    sol, theta, failures, _ = jax.lax.while_loop(
        lambda r: r[3] | (~jnp.isfinite(r[0].value) & (r[1] != 0.0) & (r[2] < 79)), retry, init)
    return sol, theta, failures


def ileqg_model_solve_with_retries(model, options: ILEQGOptions, clip_controls: bool, x0, U0, theta, t0):
    """``ileqg_model_solve`` at θ, halving θ on breakdown (``solve_with_retries`` with step 0)."""
    return solve_with_retries(lambda th: ileqg_model_solve(model, options, clip_controls, x0, U0, th, t0), theta, 0.0)


def rat_ilqr_plan(model, options: ILEQGOptions, clip_controls: bool, cem: CEMOptions, x0, U0, t0, seed,
                  cem_init, kl_bound, use_theta_max) -> RATPlan:
    """One RAT iLQR step (Algorithm 5.1; reference code ``cross_entropy_bilevel_optimization.jl``).

    CEM over θ minimising ``s_0(θ) + d/θ``: each iteration draws a batch of θ from N(μ, σ²) (θ > 0), solves
    iLEQG from U0 for each, and refits (μ, σ) to the ``num_elite`` best valid samples. In the first iteration
    a batch with fewer than ``need`` valid samples halves the initial (μ, σ) and is redrawn; a fully valid
    first batch doubles the next step's initial (μ, σ) (``cem_init``). Later iterations redraw until ``need``
    samples are valid; at most ``max_redraws`` batches per iteration. The final solve runs at θ* = μ (θ_max
    if ``use_theta_max``; 0, i.e. iLQG, when every sample broke down) and retries at θ − σ (three times, then
    halving θ) down to θ = 0 on breakdown. ``seed`` (uint32) keys every draw."""
    dtype = U0.dtype
    n, d = cem.num_samples, jnp.asarray(kl_bound, dtype)
    key = jax.random.key(seed)
    lin0 = model_linearization(model, options, clip_controls, x0, U0, t0)  # every solve's first evaluation
    solve = lambda theta: ileqg_model_solve(model, options, clip_controls, x0, U0, theta, t0, lin0)
    sample_options = options._replace(max_evaluations=cem.max_evaluations)
    sample_solve = lambda theta: ileqg_model_solve(model, sample_options, clip_controls, x0, U0, theta, t0, lin0)
    zero, izero = jnp.zeros((), dtype), jnp.zeros((), jnp.int32)

    def cond(c):
        return ~c["stop"] & (c["batches"] < cem.iterations * cem.max_redraws)

    def body(c):
        thetas = _draw(jax.random.fold_in(key, c["batches"]), c["mu"], c["sigma"], n)
        sol = jax.vmap(sample_solve)(thetas)
        scores = sol.value + d / thetas
        valid = jnp.isfinite(scores)
        nv = jnp.sum(valid)
        first, last_redraw = c["iteration"] == 0, c["redraw"] + 1 >= cem.max_redraws
        short = nv < cem.need
        shrink = first & short  # too many breakdowns: shrink the initial search
        init = jnp.where(shrink, 0.5, 1.0) * c["init"]
        cem_next = jnp.where(first & ~short, jnp.where(nv == n, 2.0, 1.0) * init, c["cem_next"])
        end = ~short | last_redraw  # this batch ends the iteration
        order = jnp.argsort(jnp.where(valid, scores, jnp.inf))[:cem.num_elite]
        weight = (jnp.arange(cem.num_elite) < nv).astype(dtype)
        elite = thetas[order]
        mu = jnp.sum(weight * elite) / jnp.maximum(jnp.sum(weight), 1.0)
        sigma = jnp.sqrt(jnp.sum(weight * (elite - mu) ** 2) / jnp.maximum(jnp.sum(weight), 1.0))
        fit = end & (nv > 0)  # refit to the elite; with no valid sample the search stops where it was
        mu = jnp.where(fit, mu, jnp.where(shrink, init[0], c["mu"]))
        sigma = jnp.where(fit, sigma, jnp.where(shrink, init[1], c["sigma"]))
        iteration = c["iteration"] + end.astype(jnp.int32)
        return {"iteration": iteration, "redraw": jnp.where(end, 0, c["redraw"] + 1), "mu": mu, "sigma": sigma,
                "init": init, "cem_next": cem_next,
                "theta_max": jnp.maximum(c["theta_max"], jnp.max(jnp.where(valid, thetas, 0.0))),
                "breakdowns": c["breakdowns"] + n - nv, "batches": c["batches"] + 1,
                "evaluations": c["evaluations"] + jnp.sum(sol.evaluations),
                "batch_evaluations": c["batch_evaluations"] + jnp.max(sol.evaluations),
                "stop": (end & (nv == 0)) | (iteration >= cem.iterations)}

    cem_init = jnp.asarray(cem_init, dtype)
    c = jax.lax.while_loop(cond, body, {
        "iteration": izero, "redraw": izero, "mu": cem_init[0], "sigma": cem_init[1], "init": cem_init,
        "cem_next": cem_init, "theta_max": zero, "breakdowns": izero, "batches": izero, "evaluations": izero,
        "batch_evaluations": izero, "stop": jnp.array(False)})
    mu = jnp.where(c["theta_max"] > 0, c["mu"], 0.0)  # every sample broke down: iLQG (θ = 0)
    theta = jnp.where(use_theta_max, c["theta_max"], mu)

    sol, theta, failures = solve_with_retries(solve, theta, c["sigma"])
    return RATPlan(sol, theta, failures, c["theta_max"], mu, c["sigma"], c["breakdowns"], c["batches"],
                   c["evaluations"], c["batch_evaluations"], c["cem_next"])


class ILEQGAgent(MPCAgent):
    """iLEQG at a fixed θ (θ = 0: iLQG). On breakdown θ is halved until a solve succeeds."""

    Settings = ILEQGSettings

    _compiled_attributes = ("_solve",)

    def _build(self) -> None:
        static = (self.model, self.settings.options(), self.settings.clip_controls)
        self._solve = shared_jit(ileqg_model_solve_with_retries, *static)

    def plan(self, x, t, warm_start):
        sol, theta, failures = self._solve(x, warm_start, np.float32(self.settings.theta), np.float32(t))
        return np.asarray(sol.U), {"theta": float(theta), "breakdowns": int(failures), **_solution_info(sol)}


class RATiLQR(ILEQGAgent):
    """RAT iLQR: cross-entropy over θ around iLEQG (Algorithm 5.1); ``last_info`` carries θ*, θ_max."""

    Settings = RATiLQRSettings

    def __init__(self, model, action_space, observation_space, settings: RATiLQRSettings | None = None):
        super().__init__(model, action_space, observation_space, settings)
        s = self.settings
        if s.kl_bound is None:
            raise ValueError("RAT iLQR needs kl_bound (d, the KL bound it is robust to); agents.make takes it "
                             "from configs/<scenario>.yaml, RATiLQR(...) needs RATiLQRSettings(kl_bound=...)")
        self.kl_bound = float(s.kl_bound)
        self._cem_init = (s.mu_init, s.sigma_init)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._cem_init = (self.settings.mu_init, self.settings.sigma_init)

    _compiled_attributes = ("_solve", "_plan_cem")

    def _build(self) -> None:
        super()._build()
        s = self.settings
        self._plan_cem = shared_jit(rat_ilqr_plan, self.model, s.options(), s.clip_controls, s.cem_options())

    def plan(self, x, t, warm_start):
        d = self.kl_bound
        if d == 0.0:  # no distributional robustness: plain iLQG
            sol = self._solve(x, warm_start, np.float32(0.0), np.float32(t))[0]
            return np.asarray(sol.U), {"theta_star": 0.0, "theta_max": 0.0, "theta_ratio": 0.0, "breakdowns": 0,
                                       "objective": float(sol.value), **_solution_info(sol)}
        seed = self.next_seed()
        r = jax.device_get(self._plan_cem(x, warm_start, np.float32(t), seed, np.asarray(self._cem_init, np.float32),
                                          np.float32(d), self.settings.use_theta_max))
        if self.settings.adapt_cem_init:
            self._cem_init = (float(r.cem_init[0]), float(r.cem_init[1]))
        theta, theta_max, value = float(r.theta), float(r.theta_max), float(r.solution.value)
        info = {"theta_star": theta, "theta_max": theta_max, "theta_ratio": theta / theta_max if theta_max > 0 else 0.0,
                "breakdowns": int(r.breakdowns + r.failures), "batch_solves": int(r.batches), "cem_mu": float(r.mu),
                "cem_sigma": float(r.sigma), "cem_evaluations": int(r.evaluations),
                "cem_batch_evaluations": int(r.batch_evaluations),
                "objective": value + (d / theta if theta > 0 else np.inf), **_solution_info(r.solution)}
        if np.isnan(info["objective"]) and "failure" not in info:
            info["failure"] = f"objective {info['objective']}"
        return np.asarray(r.solution.U), info


def _solution_info(sol) -> dict[str, Any]:
    """``last_info`` entries of an iLEQG solution; ``failure`` where its cost-to-go is not finite (a breakdown
    even at θ = 0, or a non-finite model)."""
    info = {"iterations": int(sol.iterations), "cost_to_go": float(sol.value), "converged": bool(sol.converged),
            "evaluations": int(sol.evaluations), "planned_states": np.asarray(sol.X)}
    if not np.isfinite(info["cost_to_go"]):
        info["failure"] = f"cost_to_go {info['cost_to_go']}"
    return info

