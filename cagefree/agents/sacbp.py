"""SACBP (thesis Algorithm 3.1): sequential action control in belief space, and the greedy baseline.

SACBP keeps a control schedule over the horizon (``horizon`` s on a ``dtc`` grid, zero nominal), and at
each call: samples ``num_samples`` observation sequences from the belief along the nominal (forward pass),
differentiates each sample's cost with its sampled observations held fixed (the adjoint, by reverse-mode
autodiff of the filter updates), and inserts the SAC perturbation (``cagefree.agents.sac``) whose time τ is
searched in ``(t0 + tcalc + ε, t0 + tcalc + dto]``. The env executes one constant action per step: the mean
of the schedule over the step, then the schedule shifts by one step with zeros appended.

The model protocol (``TargetTrackingModel``): ``split_belief_observation``, ``belief_predict``,
``belief_update(belief, p, y)``, ``sample_observation(predicted, p, z)``, ``terminal_cost(belief)``,
``control_cost_diag``, ``action_low/high`` and ``params.dto``, ``params.dtc``; the controlled state is a
single integrator ``p⁺ = p + u·dtc``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents import sac
from cagefree.agents.base import BaseAgent
from cagefree.jax_setup import configure_jax, shared_jit


@dataclass(frozen=True)
class SACBPSettings:
    horizon: float = 2.0        # s
    num_samples: int = 10       # N Monte Carlo observation sequences
    epsilon: float = 0.16       # s, perturbation duration
    tcalc: float = 0.15         # s, computation time budget assumed by the τ window


def _steps(x: float, dtc: float) -> int:
    return int(round(x / dtc))


def belief_cost(model, p0, belief0, U, ys):
    """Cost of schedule U (T, 2) with the observations ys (n_updates, K) held fixed: Σ½uᵀCu u·dtc + h(b_T)."""
    dtc = model.params.dtc
    per = _steps(model.params.dto, dtc)
    positions = p0 + jnp.cumsum(U, axis=0)[per - 1::per] * dtc  # robot at each update time

    def update(b, inp):
        p, y = inp
        return model.belief_update(model.belief_predict(b), p, y), None

    b, _ = jax.lax.scan(update, belief0, (positions, ys))
    return jnp.sum(0.5 * model.control_cost_diag * U**2) * dtc + model.terminal_cost(b)


def sample_observations(model, p0, belief0, U, z):
    """One sampled observation sequence along U: z (n_updates, K, 2) standard normal -> ys (n_updates, K)."""
    dtc = model.params.dtc
    per = _steps(model.params.dto, dtc)
    positions = p0 + jnp.cumsum(U, axis=0)[per - 1::per] * dtc

    def step(b, inp):
        p, zk = inp
        pred = model.belief_predict(b)
        y = model.sample_observation(pred, p, zk)
        return model.belief_update(pred, p, y), y

    _, ys = jax.lax.scan(step, belief0, (positions, z))
    return ys


def sacbp_step(model, settings: SACBPSettings, p0, belief0, U, z):
    """One SACBP update: U (T, 2), z (N, n_updates, K, 2) -> (new U, Perturbation, expected cost)."""
    dtc = model.params.dtc
    ys = jax.vmap(lambda zj: sample_observations(model, p0, belief0, U, zj))(z)
    costs, grads = jax.vmap(jax.value_and_grad(lambda U_, y: belief_cost(model, p0, belief0, U_, y)),
                            in_axes=(None, 0))(U, ys)
    rho = grads / dtc - model.control_cost_diag * U          # (N, T, 2): ρ_p just after each grid step
    T = U.shape[0]
    t = dtc * jnp.arange(1, T + 1)                            # τ of index k is the end of cell k
    lo = settings.tcalc + settings.epsilon
    hi = settings.tcalc + model.params.dto
    window = (t > lo + 1e-9) & (t <= hi + 1e-9)
    weights = jnp.full(z.shape[0], 1.0 / z.shape[0])
    pert = sac.optimal_perturbation(rho, weights, U, model.control_cost_diag, jnp.asarray(model.action_low),
                                    jnp.asarray(model.action_high), window)
    U_new = sac.insert(U, pert, _steps(settings.epsilon, dtc))
    return U_new, pert, jnp.mean(costs)


class SACBP(BaseAgent):
    """SACBP on a belief env (``cagefree/RangeOnlyTrackingBelief-v0``): reads the belief observation only."""

    Settings = SACBPSettings

    def __init__(self, model, action_space, observation_space, settings: SACBPSettings | None = None):
        super().__init__(action_space, observation_space)
        configure_jax()
        self.model = model
        self.settings = s = settings or SACBPSettings()
        p = model.params
        self._T = _steps(s.horizon, p.dtc)
        self._per = _steps(p.dto, p.dtc)
        if self._T % self._per or s.num_samples < 1 or not (0 < s.epsilon <= s.horizon):
            raise ValueError("horizon must be a multiple of dto, num_samples >= 1, 0 < epsilon <= horizon")
        self._plan = shared_jit(sacbp_step, model, s)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._rng = np.random.default_rng(seed)
        self._schedule = np.zeros((self._T, 2), np.float32)

    def act(self, observation, info=None) -> np.ndarray:
        p0, belief, _ = self.model.split_belief_observation(observation)
        start = time.perf_counter()
        K = self.model.num_targets
        z = self._rng.standard_normal((self.settings.num_samples, self._T // self._per, K, 2)).astype(np.float32)
        U, pert, cost = self._plan(p0, belief, self._schedule, z)
        U = np.asarray(U)
        action = U[: self._per].mean(axis=0)
        self._schedule = np.concatenate([U[self._per:], np.zeros((self._per, 2), np.float32)])
        dtc = self.model.params.dtc
        self.last_info = {"compute_time": time.perf_counter() - start, "tau": float((int(pert.tau_index) + 1) * dtc),
                          "perturbation_duration": self.settings.epsilon, "score": float(pert.score),
                          "expected_cost": float(cost), "inserted": bool(float(pert.score) < 0)}
        return np.clip(action, self.action_space.low, self.action_space.high).astype(np.float32)


def greedy_direction(model, p, belief):
    """Gradient of h after one predict + UKF update w.r.t. the robot position (dummy y = 0: the covariance
    update does not depend on y)."""
    K = model.num_targets

    def h_after(p_):
        return model.terminal_cost(model.belief_update(model.belief_predict(belief), p_, jnp.zeros(K)))

    return jax.grad(h_after)(p)


class Greedy(BaseAgent):
    """The greedy baseline: a unit-norm (1 m/s) step down the gradient of h after one UKF update."""

    def __init__(self, model, action_space, observation_space):
        super().__init__(action_space, observation_space)
        configure_jax()
        self.model = model
        self._grad = shared_jit(greedy_direction, model)

    def act(self, observation, info=None) -> np.ndarray:
        p, belief, _ = self.model.split_belief_observation(observation)
        start = time.perf_counter()
        g = np.asarray(self._grad(p, belief), np.float64)
        u = -g / (math.hypot(*g) + 1e-10)
        self.last_info = {"compute_time": time.perf_counter() - start}
        return np.clip(u, self.action_space.low, self.action_space.high).astype(np.float32)
