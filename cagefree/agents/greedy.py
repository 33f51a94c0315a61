"""The greedy baselines: the best action for the next belief update only, on a belief env.

* Box actions (thesis §3.4.1, a ``cagefree.protocols.BeliefModel``): a fixed-speed step down the gradient of
  the belief's terminal cost (the information cost) after one filter update.
* Discrete actions (thesis §2.6, a ``cagefree.protocols.BeliefTransitionModel``): every action scored by the
  mean reward of ``samples_per_action`` draws of the model's generative ``belief_transition``, all in one
  compiled call; ties are broken at random (seeded).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BeliefAgent
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit
from cagefree.protocols import BeliefModel, BeliefTransitionModel, check_model


@dataclass(frozen=True)
class GreedySettings(Validated):
    speed: float = param(1.0, gt=0, le=1000,
        doc="Box actions: norm of the action down the information-cost gradient",
        unit="action units (m/s)", thesis="1")
    samples_per_action: int = param(10, ge=1, le=10_000,
        doc="Discrete actions: generative belief draws scoring each action", thesis="10")


MAX_DRAWS = 10**6  # Discrete actions: actions · samples_per_action belief_transition draws per step


def greedy_gradient(model, robot, belief):
    """∂/∂u of the terminal cost after holding u for dt from u = 0 and one update with the observation
    expected under the prediction (z = 0), (m,)."""
    z0 = jnp.zeros(model.observation_noise_shape)
    cells = int(round(model.dt / model.dtc))

    def cost_after(u):
        r, b = jax.lax.fori_loop(0, cells, lambda _, rb: model.belief_flow(*rb, u), (robot, belief))
        return model.terminal_cost(model.belief_update(b, r, model.sample_observation(b, r, z0)))

    return jax.grad(cost_after)(jnp.zeros(jnp.shape(model.action_low)))


def sampled_action_values(model, robot, belief, actions, z):
    """Mean ``belief_transition`` reward of each action: actions (A,), z (A, N, *noise shape) -> (A,)."""

    def value(a, draws):
        return jnp.mean(jax.vmap(lambda zi: model.belief_transition(robot, belief, a, zi)[2])(draws))

    return jax.vmap(value)(actions, z)


class Greedy(BeliefAgent):
    """The greedy baseline: sampled one-step lookahead over a ``Discrete`` action space, otherwise the
    action of norm ``speed`` down the gradient of the terminal cost."""

    Settings = GreedySettings
    Model = BeliefTransitionModel
    _compiled_attributes = ("_gradient", "_values")

    def __init__(self, model, action_space, observation_space, settings: GreedySettings | None = None):
        self.settings = settings = settings or GreedySettings()
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        if not self.discrete:
            check_model(model, BeliefModel, "Greedy (Box actions)")
        elif action_space.n * self.settings.samples_per_action > MAX_DRAWS:
            raise ValueError(f"Greedy needs actions · samples_per_action <= {MAX_DRAWS:.0e} draws per step, got "
                             f"{action_space.n} · {self.settings.samples_per_action}")
        super().__init__(model, action_space, observation_space, settings)

    def _build(self) -> None:
        self._gradient = None if self.discrete else shared_jit(greedy_gradient, self.model)
        self._values = shared_jit(sampled_action_values, self.model) if self.discrete else None

    def decide(self, robot, belief, t) -> tuple[Any, dict[str, Any]]:
        if self.discrete:
            space = self.action_space
            z = self._rng.standard_normal((space.n, self.settings.samples_per_action,
                                           *self.model.observation_noise_shape)).astype(np.float32)
            actions = np.arange(space.start, space.start + space.n, dtype=np.int32)
            values = np.asarray(self._values(robot, belief, actions, z))
            if not np.all(np.isfinite(values)):
                return np.nan, {"best_value": float("nan")}
            best = self._rng.choice(np.flatnonzero(values >= values.max() - 1e-9))
            return np.int64(space.start + best), {"best_value": float(values[best])}
        g = np.asarray(self._gradient(robot, belief), np.float64)
        return -self.settings.speed * g / (np.linalg.norm(g) + 1e-10), {}
