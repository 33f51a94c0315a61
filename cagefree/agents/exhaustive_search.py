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
import time
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BaseAgent, check_finite_inputs
from cagefree.agents.rssac import entropic_risk
from cagefree.agents.sac import steps
from cagefree.config import Validated, param
from cagefree.jax_setup import configure_jax, shared_jit
from cagefree.protocols import SampledCostModel


MAX_SCORED_COSTS = 10**7  # sequences · num_samples sampled costs per replan


@dataclass(frozen=True)
class ExhaustiveSearchSettings(Validated):
    depth: int = param(4, ge=1, le=8)                 # tree depth (intervals of dto)
    amplitude: float = param(3.0, ge=0, le=1000)      # control magnitude of the primitives
    directions: int = param(8, ge=1, le=360)
    num_samples: int = param(30, ge=1, le=10_000)
    theta: float = param(0.0, ge=0, le=1e6)           # risk sensitivity of the score
    replan_interval: float | None = param(None, gt=0)  # s; None: the model's dto (at most depth · dto)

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


class ExhaustiveSearch(BaseAgent):
    """Exhaustive search on a ``SampledCostModel`` env; ``act(observation, info)``. ``last_info``:
    ``compute_time`` (long on replanning steps, ~0 in between), ``replanned``, ``risk``, ``failed`` (a
    non-finite plan or risk: the old plan goes on; ``failure`` gives the reason). Non-finite planner inputs
    (``plan_inputs``) raise ValueError naming the field."""

    Settings = ExhaustiveSearchSettings
    Model = SampledCostModel
    _compiled_attributes = ("_search",)

    def __init__(self, model, action_space, observation_space, settings: ExhaustiveSearchSettings | None = None):
        self.settings = s = settings or ExhaustiveSearchSettings()
        super().__init__(action_space, observation_space, model)
        configure_jax()
        self._per_step = steps(model.dt, model.dtc)
        self._interval = steps(s.replan_interval or model.dto, model.dtc)
        if (self._per_step < 1 or self._interval < self._per_step or self._interval % self._per_step
                or self._interval > s.depth * steps(model.dto, model.dtc)):
            raise ValueError(f"ExhaustiveSearch needs replan_interval a positive multiple of the env step ({model.dt} s) "
                             f"and at most depth · dto ({s.depth * model.dto} s), got {s.replan_interval} s")
        self._sequences = jnp.asarray(primitive_sequences(s))
        self._build()
        self.reset()

    def _build(self) -> None:
        self._search = shared_jit(search_step, self.model, self.settings)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._plan: np.ndarray | None = None
        self._cursor = 0

    def act(self, observation, info=None) -> np.ndarray:
        start = time.perf_counter()
        x, t, context = self.model.plan_inputs(self.check_observation(observation), info)
        check_finite_inputs({"x": x, "t": t, "context": context}, "ExhaustiveSearch: plan_inputs ", info)
        replanned = self._plan is None or self._cursor >= self._interval
        diagnostics: dict[str, Any] = {"failed": False}
        if replanned:
            key = jax.random.PRNGKey(self._rng.integers(2**31))
            samples = self.model.sample_world(key, context, self.settings.num_samples)
            plan, risk, _ = self._search(x, t, context, samples, self._sequences)
            plan, risk = np.asarray(plan), float(risk)
            if np.all(np.isfinite(plan)) and np.isfinite(risk):
                self._plan, self._cursor = plan, 0
                diagnostics["risk"] = risk
            else:  # numerical failure: keep executing the old plan, or stop accelerating
                diagnostics["failed"] = True
                diagnostics["failure"] = (f"non-finite {'plan' if np.isfinite(risk) else f'risk {risk}'}: "
                                          f"kept the old plan (zero control once it runs out)")
                if self._plan is None:
                    self._plan, self._cursor = np.zeros((self._interval, 2), np.float32), 0
        cells = self._plan[self._cursor:self._cursor + self._per_step]
        if len(cells) < self._per_step:  # the plan ran out (repeated failures): no acceleration
            cells = np.zeros((self._per_step, 2), np.float32)
        self._cursor += self._per_step
        action = np.asarray(self.model.project_control(cells.mean(axis=0)), np.float32)
        self.last_info = {**diagnostics, "replanned": replanned, "compute_time": time.perf_counter() - start}
        return action
