"""RSSAC (thesis Algorithm 4.1): risk-sensitive sequential action control, and nominal search only.

The world is known through M samples (``SampledCostModel.sample_world``), so a control schedule U (T, m)
on the ``dtc`` grid has costs J_j(U), j = 1..M, and RSSAC minimises their entropic risk

    R_θ(U) = (1/θ) log( (1/M) Σ_j exp(θ J_j(U)) )      (θ > 0; the mean of J_j for θ = 0).

Each replanning step (every env step):

1. **Nominal search**: the previous schedule, and 16 copies with the window [t0 + tcalc, t0 + tcalc + dto)
   overwritten by a constant ``a·(cos b, sin b)`` (a ∈ ``amplitudes``, b on ``directions`` angles), scored
   by R_θ; the best is the nominal U_n.
2. **Risk-weighted adjoint**: ρ̄ = Σ_j w_j ρ_j / Σ_j w_j with w_j ∝ exp(θ J_j); it is the gradient of R_θ,
   so it is computed by reverse-mode autodiff of R_θ(U_n) (``risk_adjoint``; the test checks it against
   the per-sample formula and finite differences).
3. **Perturbation**: SAC's optimal value v*(τ) (``cagefree.agents.sac``), projected onto the control set,
   and τ minimising the mode insertion gradient over [t0 + tcalc + max ε, t0 + horizon].
4. **ε search**: v* inserted on the grid points (τ − ε, τ] for each ε in ``epsilons`` (for 0 < ε < dtc the
   one grid value at τ is replaced by v*·ε/dtc, as in the authors' code); every candidate is re-scored with
   the same samples and the best is kept only if it lowers R_θ below the nominal's.

The env executes the mean of the schedule over its step; the schedule then shifts by one step with zeros
appended. With ``perturb=False`` (``NominalSearch``) steps 2-4 are skipped and the first nominal candidate
is all zeros (the authors' "nominal search only" baseline).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents import sac
from cagefree.agents.base import SampledCostAgent, steps
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit

EPSILONS = (0.0, 0.001, 0.002, 0.004, 0.008, 0.016, 0.02, 0.04, 0.08)
MAX_EPSILONS, MAX_AMPLITUDES = 64, 16  # ε candidates; nominal candidates 1 + amplitudes · directions <= 1025
MAX_CELLS = 10_000                     # horizon / dtc
MAX_SAMPLE_CELLS = 10**7               # num_samples · horizon / dtc: the sampled costs of one candidate


@dataclass(frozen=True)
class RSSACSettings(Validated):
    renamed = {"horizon": "horizon_s"}

    horizon_s: float = param(4.8, gt=0, le=1000,
        doc="planning horizon of the control schedule", unit="s", thesis="4.8")
    num_samples: int = param(30, ge=1, le=10_000,
        doc="world samples (predicted futures) per replan (M)", thesis="30")
    theta: float = param(0.0, ge=0, le=1e6,
        doc="risk sensitivity θ of the entropic risk; 0 is risk neutral", thesis="0, 1, 2.5, 5")
    tcalc: float = param(0.1, ge=0,
        doc="computation time the nominal window and τ skip", unit="s", thesis="0.1")
    epsilons: tuple[float, ...] = param(EPSILONS, ge=0,
        doc="perturbation durations searched (1 to 64)", unit="s", thesis="0, 0.001, …, 0.08")
    amplitudes: tuple[float, ...] = param((2.0, 4.0), ge=0, le=1000,
        doc="nominal-search control magnitudes a of a·(cos b, sin b) (at most 16)", unit="m/s²", thesis="2, 4")
    directions: int = param(8, ge=1, le=64,
        doc="nominal-search directions b = 0, 360°/directions, …", thesis="8")
    perturb: bool = param(True,
        doc="insert the SAC perturbation (False: nominal search only)")

    def check(self) -> None:
        if not 1 <= len(self.epsilons) <= MAX_EPSILONS:
            raise ValueError(f"epsilons must hold 1 to {MAX_EPSILONS} durations, got {len(self.epsilons)}")
        if len(self.amplitudes) > MAX_AMPLITUDES:
            raise ValueError(f"amplitudes must hold at most {MAX_AMPLITUDES} values, got {len(self.amplitudes)}")
        if self.tcalc + max(self.epsilons) >= self.horizon_s:
            raise ValueError(f"tcalc + max(epsilons) = {self.tcalc + max(self.epsilons)} s must be below the "
                             f"horizon_s {self.horizon_s} s")


@dataclass(frozen=True)
class NominalSearchSettings(RSSACSettings):
    perturb: bool = param(False,
        doc="insert the SAC perturbation (False: nominal search only)")


def entropic_risk(costs, theta: float):
    """(1/θ) log mean exp(θ J) of costs (..., M) -> (...); the mean for θ = 0 (stable for any θ)."""
    if theta == 0:
        return jnp.mean(costs, axis=-1)
    top = jax.lax.stop_gradient(jnp.max(costs, axis=-1, keepdims=True))
    log_mean = jax.scipy.special.logsumexp(theta * (costs - top), axis=-1) - math.log(costs.shape[-1])
    return top[..., 0] + log_mean / theta


def nominal_candidates(U, settings: RSSACSettings, dtc: float, dto: float):
    """(C, T, m) nominal candidates: U (zeros for nominal search only), then U with the window
    [tcalc, tcalc + dto) set to each constant control (the controls are rounded to 5 digits)."""
    angles = 2 * np.pi * np.arange(settings.directions) / settings.directions
    consts = np.round([[a * np.cos(b), a * np.sin(b)] for a in settings.amplitudes for b in angles], 5)
    first = U if settings.perturb else jnp.zeros_like(U)
    if consts.size == 0:
        return first[None]
    idx = jnp.arange(U.shape[0])
    lo = steps(settings.tcalc, dtc)
    window = (idx >= lo) & (idx < lo + steps(dto, dtc))
    overwritten = jnp.where(window[None, :, None], jnp.asarray(consts, U.dtype)[:, None, :], U[None])
    return jnp.concatenate([first[None], overwritten])


def risk_adjoint(risk, U, control_cost_diag, dtc: float):
    """(R(U), ρ̄ (T, m)): the risk-weighted Hᵀρ just after each grid cell, from the gradient of R.

    With explicit Euler, ∂R/∂u_k = dtc·(C u_k + Hᵀρ̄_{k+1}), so Hᵀρ̄ = ∂R/∂u_k / dtc − C u_k."""
    value, grad = jax.value_and_grad(risk)(U)
    return value, grad / dtc - control_cost_diag * U


def epsilon_candidates(U, value, tau_index, epsilons: tuple[float, ...], dtc: float):
    """(E, T, m): U with ``value`` on the grid points (τ − ε, τ] for each ε (ε < dtc: the point at τ
    replaced by value·ε/dtc; ε = 0: U unchanged)."""
    idx = jnp.arange(U.shape[0])
    out = []
    for eps in epsilons:
        n = steps(eps, dtc)
        if eps == 0:
            out.append(U)
        elif n < 1:
            out.append(jnp.where((idx == tau_index)[:, None], value * (eps / dtc), U))
        else:
            on = (idx > tau_index - n) & (idx <= tau_index)
            out.append(jnp.where(on[:, None], value, U))
    return jnp.stack(out)


def rssac_step(model, settings: RSSACSettings, x, t, U, context, samples):
    """One replan: U (T, m), the world samples -> (new U, diagnostics dict of scalars)."""
    dtc, c = model.dtc, jnp.asarray(model.control_cost_diag, U.dtype)

    def risk(U_):
        return entropic_risk(model.sample_costs(x, t, U_, context, samples), settings.theta)

    candidates = nominal_candidates(U, settings, dtc, model.dto)
    risks = jax.lax.map(risk, candidates)  # sequential: faster than vmap on CPU (cache-sized temporaries)
    best = jnp.argmin(risks)
    U_nominal, risk_nominal = candidates[best], risks[best]
    info = {"nominal_candidate": best, "risk_nominal": risk_nominal}
    if not settings.perturb:
        return U_nominal, {**info, "risk": risk_nominal, "epsilon": jnp.zeros(()), "tau": jnp.zeros(())}
    _, rho_bar = risk_adjoint(risk, U_nominal, c, dtc)
    v = model.project_control(-rho_bar / c)
    scores = sac.mode_insertion_gradient(rho_bar, v, U_nominal, c)
    k = jnp.arange(U.shape[0])
    window = k >= steps(settings.tcalc + max(settings.epsilons), dtc)
    tau = jnp.argmin(jnp.where(window, scores, jnp.inf))
    perturbed = epsilon_candidates(U_nominal, v[tau], tau, settings.epsilons, dtc)
    eps_risks = jax.lax.map(risk, perturbed)
    j = jnp.argmin(eps_risks)
    improved = eps_risks[j] < risk_nominal
    U_new = jnp.where(improved, perturbed[j], U_nominal)
    eps = jnp.asarray(settings.epsilons, U.dtype)[j]
    return U_new, {**info, "risk": jnp.where(improved, eps_risks[j], risk_nominal),
                   "epsilon": jnp.where(improved, eps, 0.0), "tau": tau * dtc, "score": scores[tau]}


class RSSAC(SampledCostAgent):
    """RSSAC on an env whose model is a ``SampledCostModel``; ``act(observation, info)`` (the model may need
    ``info``, e.g. for measured histories), replanning every env step (``SampledCostAgent``). ``last_info``:
    ``compute_time``, ``risk`` (after), ``risk_nominal``, ``epsilon`` (s, 0 if the nominal was kept), ``tau``
    (s after now), ``inserted``, ``nominal_candidate``, ``predictions`` (the first 5 world samples, for
    rendering) and ``failed`` (a non-finite schedule or risk: the previous schedule goes on; ``failure`` gives
    the reason)."""

    Settings = RSSACSettings
    _compiled_attributes = ("_plan",)

    def __init__(self, model, action_space, observation_space, settings: RSSACSettings | None = None):
        s = settings or self.Settings()
        cells = steps(s.horizon_s, model.dtc)
        if cells > MAX_CELLS or s.num_samples * cells > MAX_SAMPLE_CELLS:
            raise ValueError(f"{type(self).__name__} needs horizon_s / dtc <= {MAX_CELLS} cells and num_samples · "
                             f"horizon_s / dtc <= {MAX_SAMPLE_CELLS:.0e}, got {cells} cells (horizon_s {s.horizon_s} "
                             f"s, dtc {model.dtc} s) and num_samples {s.num_samples}")
        super().__init__(model, action_space, observation_space, s, schedule_cells=cells,
                         replan_cells=steps(model.dt, model.dtc))

    def _build(self) -> None:
        self._plan = shared_jit(rssac_step, self.model, self.settings)

    def replan(self, x, t, context, samples, warm_start):
        U, diagnostics = self._plan(x, t, warm_start, context, samples)
        diag = {key: float(value) for key, value in diagnostics.items()}
        if not np.isfinite(diag["risk"]):  # no non-finite number reported
            diag = {k: v for k, v in diag.items() if np.isfinite(v)}
            diag["failure"] = f"non-finite risk {float(diagnostics['risk'])}"
        diag["nominal_candidate"] = int(diag["nominal_candidate"])
        return np.asarray(U), diag

    def _act(self, observation, info):
        action, diag = super()._act(observation, info)
        diag.pop("replanned")  # every step
        failed = "failure" in diag
        if failed:
            diag = {k: v for k, v in diag.items() if k not in ("epsilon", "tau", "score")}
        return action, {**diag, "inserted": not failed and diag.get("epsilon", 0.0) > 0,
                        "predictions": np.asarray(jax.tree_util.tree_leaves(self.world_samples)[0][:5])}


class NominalSearch(RSSAC):
    """RSSAC without the perturbation (``perturb=False``): the best of the nominal candidates."""

    Settings = NominalSearchSettings
