"""The greedy information-gathering baseline (thesis §3.4.1): a fixed-speed step down the gradient of the
belief's terminal cost (the information cost) after one filter update, on any
``cagefree.protocols.BeliefModel``."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BeliefAgent
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit


@dataclass(frozen=True)
class GreedySettings(Validated):
    speed: float = param(1.0, gt=0)   # norm of the action (m/s for a velocity-controlled robot)


def greedy_gradient(model, robot, belief):
    """∂/∂u of the terminal cost after holding u for dto from u = 0 and one update with the observation
    expected under the prediction (z = 0), (m,)."""
    z0 = jnp.zeros(model.observation_noise_shape)
    cells = int(round(model.dto / model.dtc))

    def cost_after(u):
        r, b = jax.lax.fori_loop(0, cells, lambda _, rb: model.belief_flow(*rb, u), (robot, belief))
        return model.terminal_cost(model.belief_update(b, r, model.sample_observation(b, r, z0)))

    return jax.grad(cost_after)(jnp.zeros(jnp.shape(model.action_low)))


class Greedy(BeliefAgent):
    """The greedy baseline: the action of norm ``speed`` down the gradient of the terminal cost."""

    Settings = GreedySettings
    _compiled_attributes = ("_gradient",)

    def __init__(self, model, action_space, observation_space, settings: GreedySettings | None = None):
        self.settings = settings or GreedySettings()
        super().__init__(model, action_space, observation_space)

    def _build(self) -> None:
        self._gradient = shared_jit(greedy_gradient, self.model)

    def decide(self, robot, belief, t) -> tuple[np.ndarray, dict[str, Any]]:
        g = np.asarray(self._gradient(robot, belief), np.float64)
        return -self.settings.speed * g / (np.linalg.norm(g) + 1e-10), {}
