"""PETS-style sampling MPC (Chua et al. 2018) as the thesis' baseline (§5.5.2).

Cross-entropy in the space of open-loop control sequences: each of ``num_samples`` candidates is scored
by the mean cost of ``num_particles`` trajectories whose noise is drawn from the **true** Gaussian mixture
(``model.sample_true_noise``), as the thesis lets PETS do. All candidates of one iteration share the same
noise draws (common random numbers). The elite mean and variance are smoothed as in RATiLQR.jl
``src/pets.jl``: ``µ ← (1−α)·mean_elite + α·µ``, ``σ² ← (1−α)·var_elite + α·σ²`` (unbiased variance).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import MPCAgent
from cagefree.protocols import SampledNoiseModel
from cagefree.agents.trajectory import rollout, trajectory_cost
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit


MAX_ROLLOUT_STEPS = 10**7  # num_samples · num_particles · horizon_steps: rollout states of one CEM iteration


@dataclass(frozen=True)
class PETSSettings(Validated):
    renamed = {"horizon": "horizon_steps", "iterations": "cem_iterations", "num_sequences": "num_samples"}

    horizon_steps: int = param(20, ge=1, le=1000,
        doc="controls planned ahead", unit="env steps", thesis="20")
    cem_iterations: int = param(5, ge=1, le=100,
        doc="cross-entropy iterations", thesis="5 (RATiLQR.jl pets.jl)")
    num_samples: int = param(25, ge=2, le=10_000,
        doc="control sequences sampled per iteration", thesis="25")
    num_particles: int = param(50, ge=1, le=10_000,
        doc="noise trajectories of the true mixture per sequence", thesis="50")
    num_elite: int = param(5, ge=2,
        doc="elite sequences refitting the sampling distribution", thesis="5")
    smoothing: float = param(0.1, ge=0, lt=1,
        doc="α: new mean/variance = (1 − α)·elite + α·previous", thesis="0.1")
    init_std_fraction: float = param(0.5, gt=0, le=10,
        doc="initial standard deviation as a fraction of the action range")

    def check(self) -> None:
        if self.num_elite > self.num_samples:
            raise ValueError(f"PETSSettings needs num_elite ({self.num_elite}) <= num_samples "
                             f"({self.num_samples})")
        steps = self.num_samples * self.num_particles * self.horizon_steps  # rollout states held per iteration
        if steps > MAX_ROLLOUT_STEPS:
            raise ValueError(f"PETSSettings needs num_samples · num_particles · horizon_steps <= "
                             f"{MAX_ROLLOUT_STEPS:.0e} (the states one CEM iteration holds), got {self.num_samples} · "
                             f"{self.num_particles} · {self.horizon_steps} = {steps}")


def pets_plan(model, settings: PETSSettings, key, x0, t0, mean0):
    """One PETS solve: mean0 (T, m) warm start -> (mean (T, m), best sampled cost)."""
    s = settings
    low, high = jnp.asarray(model.action_low), jnp.asarray(model.action_high)
    dt = float(model.dt)
    var0 = jnp.broadcast_to((s.init_std_fraction * (high - low)) ** 2, mean0.shape)

    def sequence_cost(U, noise):
        def one(w):
            X = rollout(model.dynamics, x0, U, t0, dt, w)
            return trajectory_cost(model.cost, model.terminal_cost, X, U, t0, dt)

        return jnp.mean(jax.vmap(one)(noise))

    def iteration(carry, key):
        mean, var, best_cost, best_U = carry
        k_u, k_w = jax.random.split(key)
        U = mean + jnp.sqrt(var) * jax.random.normal(k_u, (s.num_samples, *mean.shape))
        U = jnp.clip(U, low, high)
        noise = model.sample_true_noise(k_w, (s.num_particles, mean.shape[0]))
        costs = jax.vmap(sequence_cost, in_axes=(0, None))(U, noise)
        costs = jnp.where(jnp.isfinite(costs), costs, jnp.inf)
        _, elite_idx = jax.lax.top_k(-costs, s.num_elite)
        elite = U[elite_idx]
        mean = (1 - s.smoothing) * elite.mean(0) + s.smoothing * mean
        var = (1 - s.smoothing) * elite.var(0, ddof=1) + s.smoothing * var
        i = jnp.argmin(costs)
        better = costs[i] < best_cost
        return (mean, var, jnp.where(better, costs[i], best_cost), jnp.where(better, U[i], best_U)), None

    keys = jax.random.split(key, s.cem_iterations)
    init = (mean0, var0, jnp.asarray(jnp.inf, mean0.dtype), mean0)
    (mean, _, best_cost, _), _ = jax.lax.scan(iteration, init, keys)
    return jnp.clip(mean, low, high), best_cost


class PETS(MPCAgent):
    """PETS baseline: executes the first control of the final CEM mean, replanning every step."""

    Settings = PETSSettings
    Model = SampledNoiseModel
    _compiled_attributes = ("_solve",)

    def _build(self) -> None:
        self._solve = shared_jit(pets_plan, self.model, self.settings)

    def plan(self, x, t, warm_start):
        mean, best_cost = self._solve(self.next_key(), x, np.float32(t), warm_start)
        info = {"best_sampled_cost": float(best_cost)}
        if not np.isfinite(info["best_sampled_cost"]):
            info["failure"] = f"every sampled cost was non-finite (best_sampled_cost {info['best_sampled_cost']})"
        return np.asarray(mean), info
