"""Exhaustive tree search over motion primitives (the thesis' chapter-4 baseline, after Schmerling et al.).

Every sequence of ``depth`` constant controls from the set {0} ∪ {a·(cos b, sin b)} (``directions`` angles),
each held for one ``dto`` interval, is scored by the entropic risk of its sampled costs
(``SampledCostModel.sample_costs``, the same objective as RSSAC) over ``depth · dto`` seconds; the best
sequence's first interval is executed and the search is repeated every ``replan_interval`` seconds
(dto by default). With 9 controls and depth 4 that is 6561 sequences per replan, scored one after another
(``jax.lax.map``) so that memory stays bounded. Planning is synchronous: the plan starts now.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import SampledCostAgent, steps
from cagefree.agents.rssac import entropic_risk
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit


MAX_SCORED_COSTS = 10**7  # sequences · num_samples sampled costs per replan


@dataclass(frozen=True)
class ExhaustiveSearchSettings(Validated):
    depth: int = param(4, ge=1, le=8,
        doc="tree depth: primitives of dto each", unit="intervals of dto", thesis="4")
    amplitude: float = param(3.0, ge=0, le=1000,
        doc="control magnitude of the primitives", unit="m/s²", thesis="3")
    directions: int = param(8, ge=1, le=360,
        doc="primitive directions (plus the zero control)", thesis="8")
    num_samples: int = param(30, ge=1, le=10_000,
        doc="world samples scoring every sequence", thesis="30")
    theta: float = param(0.0, ge=0, le=1e6,
        doc="risk sensitivity of the score (entropic risk)", thesis="0")
    replan_interval: float | None = param(None, gt=0,
        doc="time between replans (None: the model's dto, at most depth · dto)", unit='s', thesis='0.4 (dto)')

    def check(self) -> None:
        sequences = (self.directions + 1) ** self.depth
        if sequences > 10**6:
            raise ValueError(f"(directions + 1)^depth = {sequences} sequences is too many (at most 10^6)")
        if sequences * self.num_samples > MAX_SCORED_COSTS:
            raise ValueError(f"ExhaustiveSearchSettings needs (directions + 1)^depth · num_samples <= "
                             f"{MAX_SCORED_COSTS:.0e} sampled costs per replan, got {sequences} · {self.num_samples}")


def primitive_sequences(settings: ExhaustiveSearchSettings) -> np.ndarray:
    """(S, depth, 2) every sequence of primitives: S = (directions + 1)^depth."""
    angles = 2 * np.pi * np.arange(settings.directions) / settings.directions
    controls = np.concatenate([np.zeros((1, 2)), settings.amplitude * np.stack([np.cos(angles), np.sin(angles)], 1)])
    index = np.array(list(itertools.product(range(len(controls)), repeat=settings.depth)))
    return np.round(controls[index], 5).astype(np.float32)


def search_step(model, settings: ExhaustiveSearchSettings, x, t, context, samples, sequences):
    """-> (best schedule (depth·dto/dtc, m), its risk, every sequence's risk (S,))."""
    per = steps(model.dto, model.dtc)

    def risk(seq):
        U = jnp.repeat(seq, per, axis=0)
        return entropic_risk(model.sample_costs(x, t, U, context, samples), settings.theta)

    risks = jax.lax.map(risk, sequences)
    best = jnp.argmin(risks)
    return jnp.repeat(sequences[best], per, axis=0), risks[best], risks


class ExhaustiveSearch(SampledCostAgent):
    """Exhaustive search on a ``SampledCostModel`` env; ``act(observation, info)``. ``last_info``:
    ``compute_time`` (long on replanning steps, ~0 in between), ``replanned``, ``risk``, ``failed`` (a
    non-finite plan or risk: the old plan goes on, zero control once it runs out; ``failure`` gives the
    reason). Non-finite planner inputs (``plan_inputs``) raise ValueError naming the field."""

    Settings = ExhaustiveSearchSettings
    _compiled_attributes = ("_search",)

    def __init__(self, model, action_space, observation_space, settings: ExhaustiveSearchSettings | None = None):
        s = settings or ExhaustiveSearchSettings()
        self._sequences = jnp.asarray(primitive_sequences(s))
        super().__init__(model, action_space, observation_space, s,  # checks replan_interval against the schedule
                         schedule_cells=s.depth * steps(model.dto, model.dtc),
                         replan_cells=steps(s.replan_interval or model.dto, model.dtc))

    def _build(self) -> None:
        self._search = shared_jit(search_step, self.model, self.settings)

    def replan(self, x, t, context, samples, warm_start):
        plan, risk, _ = self._search(x, t, context, samples, self._sequences)
        risk = float(risk)
        return np.asarray(plan), {"risk": risk} if np.isfinite(risk) else {"failure": f"non-finite risk {risk}"}
