"""iLQG, iLEQG(θ) and RAT iLQR (thesis Algorithm 5.1) as receding-horizon agents.

RAT iLQR plans against the worst noise distribution within KL ``kl_bound`` (d) of the Gaussian model,
which by thesis Theorem 5.1 means choosing θ to minimise ``s_0(θ) + d/θ`` where ``s_0(θ)`` is iLEQG's
cost-to-go. The outer search over θ is the cross-entropy method of RATiLQR.jl
(``src/cross_entropy_bilevel_optimization.jl``); the inner iLEQG solves for all θ samples run as one
jit-compiled call (``lax.map`` over θ: see ``_solvers``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from cagefree.agents.base import MPCAgent
from cagefree.agents.ileqg import ILEQGOptions, ileqg_solve
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit


@dataclass(frozen=True)
class ILEQGSettings(Validated):
    """iLEQG settings (reference-code defaults; horizon 20 controls = the thesis' N = 19)."""

    theta: float = param(0.0, ge=0)           # risk sensitivity; 0 = iLQG
    horizon: int = param(20, ge=1, le=10_000)
    max_iterations: int = param(100, ge=1, le=100_000)
    tolerance: float = param(1e-2, gt=0)
    mu_min: float = param(1e-6, gt=0)
    delta0: float = param(2.0, gt=1)
    eps_min: float = param(1e-6, gt=0, lt=1)
    psd_cost_hessian: bool = True   # see cagefree.agents.ileqg
    clip_controls: bool = True      # plan inside the env's action box

    def options(self) -> ILEQGOptions:
        return ILEQGOptions(max_iterations=self.max_iterations, tolerance=self.tolerance, mu_min=self.mu_min,
                            delta0=self.delta0, eps_min=self.eps_min, psd_cost_hessian=self.psd_cost_hessian)


@dataclass(frozen=True)
class RATiLQRSettings(ILEQGSettings):
    """Cross-entropy search over θ (thesis: ms = 10, me = 3, M = 5)."""

    kl_bound: float | None = param(None, ge=0)  # d; required (agents.make takes it from configs/<scenario>.yaml)
    num_samples: int = param(10, ge=1, le=10_000)   # ms
    num_elite: int = param(3, ge=1)                 # me
    cem_iterations: int = param(5, ge=1, le=1000)   # M
    mu_init: float = param(1.0, gt=0)
    sigma_init: float = param(2.0, gt=0)
    valid_fraction: float = param(0.5, gt=0, le=1)  # λ: need max(me, λ·ms) valid samples
    use_theta_max: bool = False     # True: the "iLEQG with θ_max" baseline
    max_redraws: int = param(20, ge=1, le=1000)     # cap on redraws of a CEM batch

    def check(self) -> None:
        if self.num_elite > self.num_samples:
            raise ValueError(f"RATiLQRSettings needs num_elite ({self.num_elite}) <= num_samples "
                             f"({self.num_samples})")


def ileqg_model_solve(model, options: ILEQGOptions, clip_controls: bool, x0, U0, theta, t0):
    """iLEQG on a planner model (noise W = ``model.noise_cov``; controls clipped to its box if asked)."""
    low, high = (model.action_low, model.action_high) if clip_controls else (None, None)
    return ileqg_solve(model.dynamics, model.cost, model.terminal_cost, model.noise_cov, x0, U0, theta, t0,
                       float(model.dt), options, low, high)


def ileqg_model_solve_batch(model, options: ILEQGOptions, clip_controls: bool, x0, U0, thetas, t0):
    """``ileqg_model_solve`` for each θ in thetas (k,). lax.map, not vmap: under vmap every lane runs the
    while loops (iterations, line search, regularisation) as long as the slowest lane; measured 4.5x
    slower for 10 θ samples on one core."""
    return jax.lax.map(lambda theta: ileqg_model_solve(model, options, clip_controls, x0, U0, theta, t0), thetas)


class ILEQGAgent(MPCAgent):
    """iLEQG at a fixed θ (θ = 0: iLQG). On breakdown θ is halved until a solve succeeds."""

    Settings = ILEQGSettings

    _compiled_attributes = ("_solve", "_solve_batch")

    def __init__(self, model, action_space, observation_space, settings: ILEQGSettings | None = None):
        self.settings = settings or self.Settings()
        super().__init__(model, action_space, observation_space, self.settings.horizon)

    def _build(self) -> None:
        static = (self.model, self.settings.options(), self.settings.clip_controls)
        self._solve = shared_jit(ileqg_model_solve, *static)
        self._solve_batch = shared_jit(ileqg_model_solve_batch, *static)

    def _final_solve(self, x, t, U0, theta: float, step: float) -> tuple[Any, float, int]:
        """Solve at θ; on breakdown retry at θ − step (RAT iLQR's rule; halving when step is 0 or after
        three failures) down to θ = 0, which is iLQG and cannot break down."""
        failures = 0
        for _ in range(80):  # θ reaches 0 after at most 3 + log2(θ / 1e-6) + 1 retries
            sol = self._solve(x, U0, np.float32(theta), np.float32(t))
            if np.isfinite(float(sol.value)) or theta == 0.0:
                break
            failures += 1
            if step > 0 and failures <= 3:
                theta = max(0.0, theta - step)
            else:
                theta = theta * 0.5 if theta > 1e-6 else 0.0
        return sol, theta, failures

    def plan(self, x, t, warm_start):
        sol, theta, failures = self._final_solve(x, t, warm_start, float(self.settings.theta), 0.0)
        return np.asarray(sol.U), {"theta": theta, "breakdowns": failures, **_solution_info(sol)}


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

    def _draw(self, mu: float, sigma: float) -> np.ndarray:
        """ms samples of θ ~ N(μ, σ²), rejecting θ <= 0 (at most 100 rounds; then μ fills the rest)."""
        n = self.settings.num_samples
        out = np.empty(0)
        for _ in range(100):
            draw = self._rng.normal(mu, sigma, 4 * n)
            out = np.concatenate([out, draw[draw > 0]])
            if out.size >= n:
                break
        out = np.concatenate([out, np.full(max(0, n - out.size), max(mu, 1e-6))])
        return out[:n].astype(np.float32)

    def plan(self, x, t, warm_start):
        s = self.settings
        d = self.kl_bound
        if d == 0.0:  # no distributional robustness: plain iLQG
            sol = self._solve(x, warm_start, np.float32(0.0), np.float32(t))
            return np.asarray(sol.U), {"theta_star": 0.0, "theta_max": 0.0, "theta_ratio": 0.0, "breakdowns": 0,
                                       "objective": float(sol.value), **_solution_info(sol)}
        need = max(s.num_elite, int(np.ceil(s.valid_fraction * s.num_samples)))
        mu_init, sigma_init = self._cem_init
        mu, sigma = mu_init, sigma_init
        theta_max, breakdowns, solves = 0.0, 0, 0
        for iteration in range(s.cem_iterations):
            for _ in range(s.max_redraws):
                thetas = self._draw(mu, sigma)
                values = np.asarray(self._solve_batch(x, warm_start, thetas, np.float32(t)).value, np.float64)
                solves += 1
                scores = values + d / thetas
                valid = np.isfinite(scores)
                breakdowns += int((~valid).sum())
                if valid.any():
                    theta_max = max(theta_max, float(thetas[valid].max()))
                if iteration == 0:
                    if valid.sum() < need:  # too many breakdowns: shrink the search
                        mu_init, sigma_init = 0.5 * mu_init, 0.5 * sigma_init
                        mu, sigma = mu_init, sigma_init
                        continue
                    if valid.all():  # room to grow: start wider at the next control step
                        self._cem_init = (mu_init / 0.5, sigma_init / 0.5)
                    else:
                        self._cem_init = (mu_init, sigma_init)
                    break
                if valid.sum() >= need:
                    break
            if valid.sum() == 0:
                break
            elite = thetas[np.argsort(scores)[: min(s.num_elite, int(valid.sum()))]].astype(np.float64)
            mu, sigma = float(elite.mean()), float(np.sqrt(np.mean((elite - elite.mean()) ** 2)))
        if theta_max == 0.0:  # every sample broke down: fall back to iLQG (θ = 0)
            theta_max = mu = 0.0
        theta_star = theta_max if s.use_theta_max else mu
        sol, theta_used, failures = self._final_solve(x, t, warm_start, theta_star, sigma)
        value = float(sol.value)
        info = {"theta_star": theta_used, "theta_max": theta_max,
                "theta_ratio": theta_used / theta_max if theta_max > 0 else 0.0,
                "breakdowns": breakdowns + failures, "batch_solves": solves, "cem_mu": mu, "cem_sigma": sigma,
                "objective": value + (d / theta_used if theta_used > 0 else np.inf), **_solution_info(sol)}
        return np.asarray(sol.U), info


def _solution_info(sol) -> dict[str, Any]:
    return {"iterations": int(sol.iterations), "cost_to_go": float(sol.value), "converged": bool(sol.converged),
            "evaluations": int(sol.evaluations), "planned_states": np.asarray(sol.X)}

