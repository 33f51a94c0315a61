"""The model's own nominal policy as an agent: ``nominal_policy(r, belief) -> u`` of a
``cagefree.protocols.BeliefModel`` held over one step (SACBP's nominal and MCTS-DPW's rollout policy run
alone, e.g. a position controller on the belief mean)."""
from __future__ import annotations

from typing import Any

import numpy as np

from cagefree.agents.base import BeliefAgent
from cagefree.jax_setup import shared_jit


class NominalPolicyAgent(BeliefAgent):
    """Acts with ``model.nominal_policy`` on the current belief; ValueError if the model has none."""

    _compiled_attributes = ("_policy",)

    def __init__(self, model, action_space, observation_space):
        if model is not None and not hasattr(model, "nominal_policy"):
            raise ValueError(f"NominalPolicyAgent needs a model with nominal_policy(robot, belief) -> action; "
                             f"{type(model).__name__} has none")
        super().__init__(model, action_space, observation_space)

    def _build(self) -> None:
        self._policy = shared_jit(type(self.model).nominal_policy, self.model)

    def decide(self, robot, belief, t) -> tuple[np.ndarray, dict[str, Any]]:
        return np.asarray(self._policy(robot, belief)), {}
