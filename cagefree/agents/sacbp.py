"""SACBP (thesis Algorithm 3.1): sequential action control in belief space.

SACBP keeps a control schedule over the horizon (``horizon`` s on a ``dtc`` grid, zero nominal), and at
each call: samples ``num_samples`` observation sequences from the belief along the nominal (forward pass),
differentiates each sample's cost with its sampled observations held fixed (the adjoint, by reverse-mode
autodiff of the robot motion and the filter updates), and inserts the SAC perturbation
(``cagefree.agents.sac``) whose time τ is searched in ``(t0 + tcalc + ε, t0 + tcalc + dto]``. The env executes
one constant action per step: the mean of the schedule over the step, then the schedule shifts by one step
with zeros appended.

The model is any ``cagefree.protocols.BeliefModel``: the robot's motion, the observation noise shape and the
costs come from it. The cost of a schedule U (T, m) is Σ ½uᵀCu·dtc + information_cost(b_T).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents import sac
from cagefree.agents.base import BeliefAgent
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit


@dataclass(frozen=True)
class SACBPSettings(Validated):
    horizon: float = param(2.0, gt=0)            # s
    num_samples: int = param(10, ge=1)           # N Monte Carlo observation sequences
    epsilon: float = param(0.16, gt=0)           # s, perturbation duration
    tcalc: float = param(0.15, ge=0)             # s, computation time budget assumed by the τ window

    def check(self) -> None:
        if self.epsilon > self.horizon or self.tcalc >= self.horizon:
            raise ValueError(f"SACBPSettings needs epsilon <= horizon and tcalc < horizon, got epsilon="
                             f"{self.epsilon}, tcalc={self.tcalc}, horizon={self.horizon}")


def steps(seconds: float, dtc: float) -> int:
    """Number of dtc cells in ``seconds``."""
    return int(round(seconds / dtc))


def update_states(model, r0, U):
    """Robot states at the observation times along U (T, m): (T // per, d), per = dto / dtc cells."""
    dtc = model.dtc

    def cell(r, u):
        r = model.robot_motion(r, u, dtc)
        return r, r

    _, rs = jax.lax.scan(cell, r0, U)
    per = steps(model.dto, dtc)
    return rs[per - 1::per]


def belief_cost(model, r0, belief0, U, ys):
    """Cost of schedule U (T, m) with the observations ys (n_updates, ...) held fixed."""

    def update(b, inp):
        r, y = inp
        return model.belief_update(model.belief_predict(b), r, y), None

    b, _ = jax.lax.scan(update, belief0, (update_states(model, r0, U), ys))
    return jnp.sum(0.5 * model.control_cost_diag * U**2) * model.dtc + model.information_cost(b)


def sample_observations(model, r0, belief0, U, z):
    """One sampled observation sequence along U: z (n_updates, *observation_noise_shape) ~ N(0, I)."""

    def step(b, inp):
        r, zk = inp
        pred = model.belief_predict(b)
        y = model.sample_observation(pred, r, zk)
        return model.belief_update(pred, r, y), y

    _, ys = jax.lax.scan(step, belief0, (update_states(model, r0, U), z))
    return ys


def sacbp_step(model, settings: SACBPSettings, r0, belief0, U, z):
    """One SACBP update: U (T, m), z (N, n_updates, ...) -> (new U, Perturbation, expected cost)."""
    dtc = model.dtc
    ys = jax.vmap(lambda zj: sample_observations(model, r0, belief0, U, zj))(z)
    costs, grads = jax.vmap(jax.value_and_grad(lambda U_, y: belief_cost(model, r0, belief0, U_, y)),
                            in_axes=(None, 0))(U, ys)
    rho = grads / dtc - model.control_cost_diag * U          # (N, T, m): H(x)ᵀρ just after each grid step
    t = dtc * jnp.arange(1, U.shape[0] + 1)                  # τ of index k is the end of cell k
    lo = settings.tcalc + settings.epsilon
    hi = settings.tcalc + model.dto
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
        self.settings = s = settings or SACBPSettings()
        super().__init__(model, action_space, observation_space)
        self._T, self._per = steps(s.horizon, model.dtc), steps(model.dto, model.dtc)
        if self._T % self._per or steps(s.epsilon, model.dtc) < 1 or s.epsilon >= model.dto:
            raise ValueError(f"SACBP needs horizon ({s.horizon} s) a multiple of dto ({model.dto} s) and "
                             f"dtc ({model.dtc} s) <= epsilon ({s.epsilon} s) < dto")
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

