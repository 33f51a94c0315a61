"""SACBP (thesis Algorithms 3.1 and 3.2): sequential action control in belief space.

SACBP keeps a control schedule over the horizon (``horizon_s`` s on a ``dtc`` grid). At each call the first
observation interval of the schedule is the model's nominal policy (``nominal_policy(r, b)`` held over the
interval, the closed-loop nominal of thesis §3.2.3 as in the authors' code; zero if the model has none), then
SACBP samples ``num_samples`` observation sequences from the belief along the schedule (forward pass),
differentiates each sample's cost with its sampled observations held fixed (the adjoint, by reverse-mode
autodiff of the belief flow and the filter updates: this gives H(b)ᵀρ of the general belief dynamics
directly), and inserts the SAC perturbation (``cagefree.agents.sac``) whose time τ is searched in
``(t0 + tcalc + ε, t0 + tcalc + dt]``. The env executes one constant action per step: the mean of the
schedule over the step, then the schedule shifts by one step with zeros appended.

The model is any ``cagefree.protocols.BeliefModel``. The cost of a schedule U (T, m) is
Σ_cells running_cost·dtc + terminal_cost(b_T). Unlike the authors' code, τ is scored with the full mode
insertion gradient (nominal-control terms included).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents import sac
from cagefree.agents.base import BeliefAgent, steps
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit


MAX_CELLS = 100_000          # horizon_s / dtc
MAX_SAMPLE_CELLS = 10**6     # num_samples · horizon_s / dtc: belief states kept for the adjoint


@dataclass(frozen=True)
class SACBPSettings(Validated):
    renamed = {"horizon": "horizon_s"}

    horizon_s: float = param(2.0, gt=0, le=1000,
        doc="planning horizon of the control schedule", unit="s", thesis="2")
    num_samples: int = param(10, ge=1, le=10_000,
        doc="Monte Carlo observation sequences per replan (N)", thesis="10")
    epsilon: float = param(0.16, gt=0,
        doc="duration of the inserted perturbation", unit="s")
    tcalc: float = param(0.15, ge=0,
        doc="computation time the perturbation window skips", unit="s", thesis="0.15")

    def check(self) -> None:
        if self.epsilon > self.horizon_s or self.tcalc >= self.horizon_s:
            raise ValueError(f"SACBPSettings needs epsilon <= horizon_s and tcalc < horizon_s, got epsilon="
                             f"{self.epsilon}, tcalc={self.tcalc}, horizon_s={self.horizon_s}")


def rollout_cost(model, r0, belief0, U, noise, sample: bool):
    """Cost of schedule U (T, m) and the observations along it. ``sample``: noise (n_updates, ...) are the
    N(0, I) draws the observations are sampled from; else noise holds the observations themselves (held fixed,
    as the adjoint needs). Returns (cost, observations)."""
    dtc, per = model.dtc, steps(model.dt, model.dtc)

    def cell(carry, u):
        r, b, cost = carry
        cost = cost + model.running_cost(r, b, u) * dtc
        r, b = model.belief_flow(r, b, u)
        return (r, b, cost), None

    def interval(carry, inp):
        U_k, noise_k = inp
        (r, b, cost), _ = jax.lax.scan(cell, carry, U_k)
        y = model.sample_observation(b, r, noise_k) if sample else noise_k
        return (r, model.belief_update(b, r, y), cost), y

    blocks = U.reshape(U.shape[0] // per, per, *U.shape[1:])
    (_, b, cost), ys = jax.lax.scan(interval, (r0, belief0, jnp.zeros((), U.dtype)), (blocks, noise))
    return cost + model.terminal_cost(b), ys


def belief_cost(model, r0, belief0, U, ys):
    """Cost of schedule U (T, m) with the observations ys (n_updates, ...) held fixed."""
    return rollout_cost(model, r0, belief0, U, ys, sample=False)[0]


def sample_observations(model, r0, belief0, U, z):
    """One sampled observation sequence along U: z (n_updates, *observation_noise_shape) ~ N(0, I)."""
    return rollout_cost(model, r0, belief0, U, z, sample=True)[1]


def sacbp_step(model, settings: SACBPSettings, r0, belief0, U, z):
    """One SACBP update: U (T, m), z (N, n_updates, ...) -> (new U, Perturbation, expected cost)."""
    dtc = model.dtc
    if hasattr(model, "nominal_policy"):  # closed-loop nominal over the coming interval
        per = steps(model.dt, dtc)
        U = U.at[:per].set(jnp.clip(model.nominal_policy(r0, belief0), model.action_low, model.action_high))
    ys = jax.vmap(lambda zj: sample_observations(model, r0, belief0, U, zj))(z)
    costs, grads = jax.vmap(jax.value_and_grad(lambda U_, y: belief_cost(model, r0, belief0, U_, y)),
                            in_axes=(None, 0))(U, ys)
    rho = grads / dtc - model.control_cost_diag * U          # (N, T, m): H(x)ᵀρ just after each grid step
    t = dtc * jnp.arange(1, U.shape[0] + 1)                  # τ of index k is the end of cell k
    lo = settings.tcalc + settings.epsilon
    hi = settings.tcalc + model.dt
    window = (t > lo + 1e-9) & (t <= hi + 1e-9)
    weights = jnp.full(z.shape[0], 1.0 / z.shape[0])
    pert = sac.optimal_perturbation(rho, weights, U, model.control_cost_diag, jnp.asarray(model.action_low),
                                    jnp.asarray(model.action_high), window)
    U_new = sac.insert(U, pert, steps(settings.epsilon, dtc))
    return U_new, pert, jnp.mean(costs)


class SACBP(BeliefAgent):
    """SACBP on a belief env (a ``…Belief-v0`` id): reads the belief observation only."""

    Settings = SACBPSettings
    _compiled_attributes = ("_plan",)

    def __init__(self, model, action_space, observation_space, settings: SACBPSettings | None = None):
        super().__init__(model, action_space, observation_space, settings)
        s = self.settings
        self._T, self._per = steps(s.horizon_s, model.dtc), steps(model.dt, model.dtc)
        if self._T < self._per or self._T % self._per or steps(s.epsilon, model.dtc) < 1 or s.epsilon >= model.dt:
            raise ValueError(f"SACBP needs horizon_s ({s.horizon_s} s) a positive multiple of dt ({model.dt} s) and "
                             f"dtc ({model.dtc} s) <= epsilon ({s.epsilon} s) < dt")
        if self._T > MAX_CELLS or s.num_samples * self._T > MAX_SAMPLE_CELLS:
            raise ValueError(f"SACBP needs horizon_s / dtc <= {MAX_CELLS} cells and num_samples · horizon_s / dtc <= "
                             f"{MAX_SAMPLE_CELLS:.0e} (the belief states the adjoint keeps), got {self._T} cells "
                             f"(horizon_s {s.horizon_s} s, dtc {model.dtc} s) and num_samples {s.num_samples}")
        self.reset()

    def _build(self) -> None:
        self._plan = shared_jit(sacbp_step, self.model, self.settings)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._schedule = np.zeros((self._T, *self.action_space.shape), np.float32)

    def decide(self, robot, belief, t) -> tuple[np.ndarray, dict[str, Any]]:
        shape = (self.settings.num_samples, self._T // self._per, *self.model.observation_noise_shape)
        z = self._rng.standard_normal(shape).astype(np.float32)
        U, pert, cost = self._plan(robot, belief, self._schedule, z)
        U = np.asarray(U)
        self._schedule = np.concatenate([U[self._per:], np.zeros((self._per, *U.shape[1:]), np.float32)])
        score = float(pert.score)
        return U[: self._per].mean(axis=0), {
            "tau": float((int(pert.tau_index) + 1) * self.model.dtc), "perturbation_duration": self.settings.epsilon,
            "score": score, "expected_cost": float(cost), "inserted": bool(score < 0)}

