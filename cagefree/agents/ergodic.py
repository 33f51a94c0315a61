"""Ergodic exploration (the thesis' ch. 3 baseline; Miller & Murphey's ergodic trajectory optimisation with
Mathew & Mezić's Fourier-basis metric, ``cagefree.ergodic``), replanned online on a belief env.

At each replan the planner asks the model for the information density of the current belief on a grid over
the workspace (``ErgodicModel.information_density``: e.g. the expected entropy reduction of a measurement
taken at each point), takes its Fourier coefficients φ_k, and optimises the control sequence U (H, m) over the
planning horizon (H = horizon_s / dt steps of the env's dt, each control held for one step) to minimise

    J(U) = ergodic_weight · Σ_k Λ_k (c_k(U) − φ_k)²
           + control_weight · (1/H) Σ_n ½ u_nᵀ Cu u_n               (Cu = diag(model.control_cost_diag))
           + barrier_weight · (1/H) Σ_n ‖x_n − clip(x_n, low, high)‖²   (squared distance outside the workspace)

subject to action_low ≤ u_n ≤ action_high, where x_n = robot_position(r_n), r_n = robot_step(r_{n−1}, u_n),
and c_k is the time average of the basis over x_1 … x_H and, with ``memory`` > 0, over the robot's positions
at the last memory / dt env steps (the current one included). The solver is the spectral projected gradient
(``cagefree.ergodic.projected_gradient``) with at most ``iterations`` iterations, started from the previous
plan shifted by the steps executed since (zeros appended; ``warm_start=False``: from zero controls, the
nominal the thesis names). The first control is executed; the plan is recomputed every ``replan_every`` env
steps (1: after every observation, as in the thesis; a larger value executes the plan open-loop in between,
e.g. the thesis' "Ergodic (Open-Loop)" run is ``horizon_s=200, replan_every=1000``).

The planner is open-loop with respect to the belief: the density is that of the current belief, and the effect
of the measurements along the plan on it is not modelled (as the thesis describes its baseline).

The agent is generic: anything that satisfies ``cagefree.protocols.ErgodicModel`` works.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree import ergodic
from cagefree.agents.base import BeliefAgent
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit
from cagefree.protocols import ErgodicModel

MAX_PLAN_STEPS = 10_000         # horizon_s / dt
MAX_COEFFICIENTS = 10_000       # basis_size ** d
MAX_GRID_POINTS = 1_000_000     # grid_cells ** d
MAX_BASIS_EVALUATIONS = 10**8   # (plan steps + memory steps + grid points) · coefficients
MAX_MEMORY_STEPS = 100_000      # memory / dt


@dataclass(frozen=True)
class ErgodicSettings(Validated):
    """Settings of ergodic exploration. The thesis authors' implementation (ErgodicControl.jl, Julia 0.6) is
    lost, so every value is our choice. Why each default (the numbers for the thesis' scenario, and the
    measurements behind them, are in ``docs/agents.md``, section "Ergodic exploration"):

    * ``horizon_s`` (s, a whole number of env steps; 20): long enough for one plan to cross the workspace at
      the speed limit, so that its time average can spread over every region that holds information. A plan
      that reaches only a small part of the workspace has a time average close to a point; the metric then
      reduces to climbing the smoothed density, and the robot parks on its peak (measured with 10 s).
    * ``basis_size`` (10): cosine terms per axis, k_i = 0 … basis_size − 1; the finest half-wavelength is
      1/9 of the workspace, the size of a single information peak there. More terms add detail with weight
      Λ ≤ (1 + 10²)^−1.5 = 1e-3 of Λ_0 that one plan cannot follow. (ErgodicControl.jl's default: 6.)
    * ``grid_cells`` (40, ≥ basis_size, so the midpoint rule integrates every basis product exactly): about
      1/40 of the workspace per cell, finer than the information peaks.
    * ``ergodic_weight`` (100), ``control_weight`` (1), ``barrier_weight`` (100): the terms of J (module
      docstring). The control term is the model's own running cost averaged over the horizon, so that like
      E it does not grow with the horizon; a change of the plan's time average from one region to another
      changes E by 0.1–1, so ergodic_weight = 100 makes information worth the fastest motion and leaves the
      control cost to break ties (no needless motion). The barrier (per squared unit of distance outside
      the workspace, averaged over the plan) keeps plans where the cosine basis means something.
    * ``iterations`` (30, ErgodicControl.jl's default ``max_iters``), ``backtracks`` (20 halvings of the
      Armijo step), ``tolerance`` (stationarity at which a solve stops early): bounded work per replan.
    * ``replan_every`` (1: after every observation, as the thesis' baseline), ``warm_start`` (True: the
      shifted previous plan, a better start than zero for the same iterations), ``memory`` (0 s: the plan
      alone, as in the thesis' description; the density itself already reflects what was measured).
    """

    renamed = {"horizon": "horizon_s"}

    horizon_s: float = param(20.0, gt=0, le=10_000,
        doc="planning horizon (a whole number of env steps)", unit="s", thesis="(code lost; ours)")
    basis_size: int = param(10, ge=1, le=100,
        doc="cosine basis terms per axis")
    grid_cells: int = param(40, ge=1, le=10_000,
        doc="information-density grid cells per axis (>= basis_size)")
    ergodic_weight: float = param(100.0, gt=0, le=1e12,
        doc="weight of the ergodic metric in the plan's objective")
    control_weight: float = param(1.0, ge=0, le=1e12,
        doc="weight of the model's control cost, averaged over the plan")
    barrier_weight: float = param(100.0, ge=0, le=1e12,
        doc="weight of the squared distance outside the workspace, averaged over the plan", unit="per m²")
    iterations: int = param(30, ge=1, le=10_000,
        doc="projected-gradient iterations per replan", thesis="30 (ErgodicControl.jl max_iters)")
    backtracks: int = param(20, ge=0, le=60,
        doc="line-search halvings per iteration")
    tolerance: float = param(1e-6, ge=0, le=1e6,
        doc="stop early when max|P(U − ∇J) − U| is at most this")
    replan_every: int = param(1, ge=1, le=10**6,
        doc="env steps between replans", unit="env steps", thesis="1")
    warm_start: bool = param(True,
        doc="start from the shifted previous plan")
    memory: float = param(0.0, ge=0, le=1e7,
        doc="executed trajectory kept in the time average", unit="s", thesis="0")

    def check(self) -> None:
        if self.grid_cells < self.basis_size:
            raise ValueError(f"ErgodicSettings needs grid_cells >= basis_size (the grid must resolve every basis "
                             f"function), got grid_cells={self.grid_cells}, basis_size={self.basis_size}")


def plan_objective(model, settings: ErgodicSettings, r0, U, phi, past_sum, n_past):
    """J(U) of the module docstring and its ergodic metric E: U (H, m), phi (M,) the density's coefficients,
    past_sum (M,) the sum of the basis over the remembered positions, n_past () their number."""
    low, high = jnp.asarray(model.domain_low, U.dtype), jnp.asarray(model.domain_high, U.dtype)
    ks = ergodic.wave_numbers(settings.basis_size, low.shape[0])

    def step(r, u):
        r = model.robot_step(r, u)
        return r, model.robot_position(r)

    _, xs = jax.lax.scan(step, r0, U)                                                 # (H, d)
    c = (past_sum + jnp.sum(ergodic.basis(xs, low, high, ks), axis=0)) / (n_past + U.shape[0])
    E = ergodic.ergodic_metric(c, phi, jnp.asarray(ergodic.sobolev_weights(ks), U.dtype))
    control = 0.5 * jnp.mean(jnp.sum(jnp.asarray(model.control_cost_diag, U.dtype) * U**2, axis=-1))
    outside = jnp.mean(jnp.sum((xs - jnp.clip(xs, low, high)) ** 2, axis=-1))
    J = settings.ergodic_weight * E + settings.control_weight * control + settings.barrier_weight * outside
    return J, (E, xs)


def ergodic_plan(model, settings: ErgodicSettings, r0, belief, U0, past, n_past):
    """One replan: the density's coefficients, then the box-constrained solve from U0 (H, m). ``past`` (Mm, d)
    holds remembered positions, the first ``n_past`` of them valid. Returns (U, diagnostics dict of arrays)."""
    dtype = U0.dtype
    low, high = np.asarray(model.domain_low, np.float64), np.asarray(model.domain_high, np.float64)
    ks = ergodic.wave_numbers(settings.basis_size, low.shape[0])
    points = ergodic.grid_points(low, high, settings.grid_cells)
    grid_basis = ergodic.basis(jnp.asarray(points, dtype), low, high, ks)            # (P, M)
    density = model.information_density(r0, belief, jnp.asarray(points, dtype))
    phi = ergodic.density_coefficients(density, grid_basis)
    valid = (jnp.arange(past.shape[0]) < n_past)[:, None]
    past_sum = jnp.sum(jnp.where(valid, ergodic.basis(past, low, high, ks), 0.0), axis=0)
    n = jnp.asarray(n_past, dtype)

    def fun(U):
        return plan_objective(model, settings, r0, U, phi, past_sum, n)[0]

    result = ergodic.projected_gradient(fun, U0, jnp.asarray(model.action_low, dtype),
                                        jnp.asarray(model.action_high, dtype), settings.iterations,
                                        settings.backtracks, settings.tolerance)
    _, (E, xs) = plan_objective(model, settings, r0, result.U, phi, past_sum, n)
    _, (E0, _) = plan_objective(model, settings, r0, jnp.clip(U0, jnp.asarray(model.action_low, dtype),
                                                              jnp.asarray(model.action_high, dtype)),
                                phi, past_sum, n)
    return result.U, {"ergodic_metric": E, "ergodic_metric_initial": E0, "objective": result.value,
                      "objective_initial": result.initial_value, "iterations": result.iterations,
                      "stationarity": result.stationarity, "planned_positions": xs,
                      "information_max": jnp.max(density)}


class Ergodic(BeliefAgent):
    """Receding-horizon ergodic exploration of the model's information density (module docstring) on a
    belief env."""

    Settings = ErgodicSettings
    Model = ErgodicModel
    _compiled_attributes = ("_plan_fn",)

    def __init__(self, model, action_space, observation_space, settings: ErgodicSettings | None = None):
        self.settings = s = settings or ErgodicSettings()
        dim = int(np.shape(model.domain_low)[0]) if np.ndim(model.domain_low) == 1 else -1
        low, high = np.asarray(model.domain_low, np.float64), np.asarray(model.domain_high, np.float64)
        if dim < 1 or low.shape != high.shape or not np.all(np.isfinite(low) & np.isfinite(high)) \
                or not np.all(high > low):
            raise ValueError(f"Ergodic needs a finite workspace with domain_high > domain_low, both (d,); the model "
                             f"gives domain_low={low.tolist()}, domain_high={high.tolist()}")
        ratio = s.horizon_s / model.dt
        self._H = int(round(ratio))
        if self._H < 1 or abs(ratio - self._H) > 1e-6 * max(1.0, ratio) or self._H > MAX_PLAN_STEPS:
            raise ValueError(f"Ergodic needs horizon_s ({s.horizon_s} s) a whole number of env steps dt ({model.dt} s), "
                             f"1 to {MAX_PLAN_STEPS} of them; got {ratio:.6g}")
        if s.replan_every > self._H:
            raise ValueError(f"Ergodic needs replan_every ({s.replan_every} steps) <= the plan's {self._H} steps "
                             f"(horizon_s {s.horizon_s} s / dt {model.dt} s)")
        self._memory = int(round(s.memory / model.dt))
        coefficients, points = s.basis_size**dim, s.grid_cells**dim
        if self._memory > MAX_MEMORY_STEPS or coefficients > MAX_COEFFICIENTS or points > MAX_GRID_POINTS \
                or (self._H + self._memory + points) * coefficients > MAX_BASIS_EVALUATIONS:
            raise ValueError(f"Ergodic needs memory / dt <= {MAX_MEMORY_STEPS}, basis_size^d <= {MAX_COEFFICIENTS}, "
                             f"grid_cells^d <= {MAX_GRID_POINTS} and (plan steps + memory steps + grid points) · "
                             f"coefficients <= {MAX_BASIS_EVALUATIONS:.0e}; got {self._memory} memory steps, "
                             f"{coefficients} coefficients, {points} grid points, {self._H} plan steps (d = {dim})")
        self._dim = dim
        super().__init__(model, action_space, observation_space, s)
        self.reset()

    def _build(self) -> None:
        self._plan_fn = shared_jit(ergodic_plan, self.model, self.settings)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._U = np.zeros((self._H, *self.action_space.shape), np.float32)
        self._since = None  # env steps since the last replan (None: no plan yet)
        self._past = np.zeros((max(self._memory, 1), self._dim), np.float32)  # most recent first
        self._n_past = 0

    def decide(self, robot, belief, t) -> tuple[np.ndarray, dict[str, Any]]:
        s = self.settings
        if self._memory:
            position = np.asarray(self.model.robot_position(robot), np.float32)
            self._past = np.concatenate([position[None], self._past[:-1]])
            self._n_past = min(self._n_past + 1, self._memory)
        diagnostics: dict[str, Any] = {"replanned": False}
        if self._since is None or self._since >= s.replan_every:
            shift = 0 if self._since is None else self._since
            if s.warm_start:
                U0 = np.concatenate([self._U[shift:], np.zeros((shift, *self._U.shape[1:]), np.float32)])
            else:
                U0 = np.zeros_like(self._U)
            U, info = self._plan_fn(robot, belief, U0, self._past, np.int32(self._n_past))
            U = np.asarray(U, np.float32)
            info = {k: np.asarray(v) for k, v in info.items()}
            if not np.all(np.isfinite(U)):
                self._U, self._since = np.zeros_like(self._U), None
                return np.full(self._U.shape[1:], np.nan), {"replanned": True}
            self._U, self._since = U, 0
            diagnostics = {"replanned": True, **{k: float(v) for k, v in info.items() if v.ndim == 0},
                           "iterations": int(info["iterations"]), "planned_positions": info["planned_positions"]}
        action = self._U[self._since]
        self._since += 1
        return action, diagnostics
