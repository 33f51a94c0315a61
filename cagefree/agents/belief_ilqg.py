"""Belief iLQG (van den Berg, Patil & Alterovitz 2012): an offline time-varying affine feedback policy in belief space.

The belief (a Gaussian's mean and covariance, flat: ``cagefree.protocols.FlatBeliefModel``) evolves by the
filter, ``b⁺ = step(b, u, z)`` with the observation drawn by z ~ N(0, I). As in the paper, this is expanded to
``b⁺ = g(b, u) + N(b, u) w``, w ~ N(0, I): g is the filter with the most likely observation (z = 0; the mean
moves by the model, the covariance by the EKF recursion, which does not depend on the observation) and
``N = ∂step/∂z`` at z = 0 is the spread of the updated mean that the not yet received observation causes
(``K·chol(HΓHᵀ + R)``, whose square ``KHΓ`` is the paper's W(b, u)Wᵀ). The paper's iLQG takes the expectation of
the quadratic value model over w through N's first-order expansion in (b, u), so the cost it minimises is the
expected cost including the mean's spread (not the deterministic maximum-likelihood-observation belief
dynamics alone): this is ``cagefree.agents.ileqg.ileqg_solve`` at θ = 0 with ``noise_factor`` = N on the
mean's entries (``flat_stochastic_dims``), the same solver, line search and regularisation as iLQG/iLEQG.

Offline: the whole episode (``horizon_steps`` steps of ``dt``) is solved once from the first belief of an episode,
initialised with the closed-loop roll-out of the model's nominal controller (``flat_nominal_policy``) through g;
then each step applies ``u = clip(ū_k + l_k + L_k (b ⊖ b̄_k))`` held over dt (the authors' policy file: L_k,
l_k, ū_k; l_k is the last backward pass's feed-forward, ≈ 0 once converged; ⊖ is ``flat_belief_error``).
The belief comes from the belief-env observation (``split_belief_observation``), never the true state.

The stage cost is the model's ``flat_belief_cost`` (one step), with ∞ where the belief is not valid
(``flat_belief_is_valid``: e.g. a covariance that is not positive definite), so that the line search never
accepts such a candidate. A solve whose result is non-finite or leaves the valid beliefs is a failure: the
agent then acts with the nominal controller and says so in ``last_info`` (``failed``, ``failure``); nothing
raises. A solve is kept in memory for the next episode that starts from the same belief and, unless
``cache="off"``, on disk (``<cache>/belief_ilqg/<key>.npz``, key: the settings, the model (its dataclass
fields: the env parameters), the first belief and time, the package version; written atomically).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.agents.base import BeliefAgent
from cagefree.agents.ileqg import (LINE_SEARCH_VALUES, ILEQGOptions, ILEQGSolution, ileqg_solve, option_param,
                                   options_of)
from cagefree.config import Validated, param
from cagefree.jax_setup import shared_jit
from cagefree.protocols import FlatBeliefModel


@dataclass(frozen=True)
class BeliefILQGSettings(Validated):
    """Belief iLQG settings; defaults: the authors' offline 20 s solve (100 steps of 0.2 s), iLQG's solver
    defaults (``cagefree.agents.ileqg.ILEQGOptions``) and an evaluation cap that bounds the solve's time."""

    renamed = {"horizon": "horizon_steps"}

    horizon_steps: int = param(100, ge=1, le=1000,
        doc="steps solved offline from the episode's first belief", unit='env steps', thesis='100 (20 s)')
    max_iterations: int = option_param("max_iterations", ge=1, le=1000,
        doc="accepted iLQG iterations")
    max_evaluations: int | None = option_param("max_evaluations", ge=1, le=100_000,
        doc="linearisations per solve, line-search trials included (None: no cap)",
        unit="evaluations", thesis="(the authors' converged in 167; 400 here)")
    tolerance: float = option_param("tolerance", gt=0, le=1e3,
        doc="converged when no control moves by more", unit="control units")
    mu_min: float = option_param("mu_min", gt=0, le=1e6,
        doc="smallest regularisation of the backward pass")
    delta0: float = option_param("delta0", gt=1, le=100,
        doc="growth factor of the regularisation")
    eps_min: float = option_param("eps_min", ge=1e-12, lt=1,
        doc="smallest line-search step before a solve gives up")
    # The exact cost Hessians (the paper assumes a cost convex in the belief; the shipped model's is: quadratic in the
    # mean, linear in Σ). True projects them onto the PSD cone by a batched eigendecomposition (LAPACK).
    psd_cost_hessian: bool = param(False,
        doc="project cost Hessians onto the PSD cone (LAPACK eigendecomposition)")
    # The line search accepts a candidate whose expected cost (Σ c + the mean-spread terms) is not larger
    # ("expected_cost", standard iLQG), or, as iLQG/iLEQG here, whose backward-pass cost-to-go is not larger
    # ("cost_to_go": from the nominal controller it accepted no step in the test case of docs/agents.md)
    line_search_value: str = param("expected_cost", choices=LINE_SEARCH_VALUES,
        doc="what the line search compares: 'expected_cost' or the backward pass's 'cost_to_go'")
    linearize_batch: int | None = param(5, ge=1, le=1000,
        doc="knots per batch of Jacobians (None: one vmap over all)", unit="knots")
    float64: bool = param(True,
        doc="solve in double precision")
    cache: str = param("auto",
        doc="solve cache: 'auto' ($CAGEFREE_POLICY_CACHE or ~/.cache/cagefree/policies), 'off', or a folder")

    def options(self) -> ILEQGOptions:
        return options_of(self)


def belief_problem(model):
    """The belief iLQG problem of a ``FlatBeliefModel`` in ``ileqg_solve``'s terms: (dynamics g, noise factor N,
    stage cost, terminal cost), trajax-style functions of (b, u, t)."""
    z0 = jnp.zeros(tuple(model.observation_noise_shape))

    def dynamics(b, u, t):
        return model.flat_belief_step(b, u, z0.astype(b.dtype))

    def noise_factor(b, u, t):
        N = jax.jacfwd(model.flat_belief_step, argnums=2)(b, u, z0.astype(b.dtype))
        return N.reshape(b.shape[0], -1)

    def cost(b, u, t):
        return jnp.where(model.flat_belief_is_valid(b), model.flat_belief_cost(b, u), jnp.inf)

    def terminal_cost(b, t):
        return jnp.where(model.flat_belief_is_valid(b), model.flat_terminal_cost(b), jnp.inf)

    return dynamics, noise_factor, cost, terminal_cost


def nominal_controls(model, b0, horizon: int):
    """The nominal controller's closed-loop roll-out through g (the most likely observations): U (horizon, m)."""
    dynamics = belief_problem(model)[0]
    low, high = jnp.asarray(model.action_low, b0.dtype), jnp.asarray(model.action_high, b0.dtype)

    def step(b, _):
        u = jnp.clip(model.flat_nominal_policy(b), low, high).astype(b0.dtype)
        return dynamics(b, u, 0.0), u

    return jax.lax.scan(step, b0, None, length=horizon)[1]


def belief_ilqg_solve(model, options: ILEQGOptions, horizon: int, b0, U0=None) -> ILEQGSolution:
    """Solve belief iLQG from the flat belief b0 (d,) over ``horizon`` steps (jit-able); U0 (horizon, m): the
    initial controls (default ``nominal_controls``). The solution's X are the nominal beliefs b̄_k, U the ū_k,
    L the gains (horizon, m, d), dl the l_k, value the expected cost (with the mean's spread)."""
    dynamics, noise_factor, cost, terminal_cost = belief_problem(model)
    U0 = nominal_controls(model, b0, horizon) if U0 is None else U0
    return ileqg_solve(dynamics, cost, terminal_cost, None, b0, U0, 0.0, 0.0, float(model.dt), options,
                       jnp.asarray(model.action_low, b0.dtype), jnp.asarray(model.action_high, b0.dtype),
                       noise_factor=noise_factor, noise_rows=tuple(model.flat_stochastic_dims),
                       state_difference=model.flat_belief_error)


def _belief_valid_all(model, X):
    return jax.vmap(model.flat_belief_is_valid)(X)


class Policy(NamedTuple):
    """A solved policy (NumPy, float64): u_k = clip(U_k + dl_k + L_k (b ⊖ X_k)) for t = t0 + k·dt."""

    t0: float
    X: np.ndarray           # (T+1, d) nominal beliefs
    U: np.ndarray           # (T, m)
    L: np.ndarray           # (T, m, d)
    dl: np.ndarray          # (T, m)
    value: float            # expected cost of the nominal (Σ c + the mean-spread terms, iLQG's model of it)
    iterations: int
    evaluations: int
    converged: bool
    solve_time: float       # s, wall clock of the solve (compilation included)
    solve_cpu_time: float   # s, CPU time of this process during the solve (all threads)
    failure: str | None     # why the policy must not be applied (then the nominal controller acts)


_ARRAYS = ("X", "U", "L", "dl")
_SCALARS = ("t0", "value", "iterations", "evaluations", "converged", "solve_time", "solve_cpu_time")


def cache_folder(setting: str) -> Path | None:
    """The folder of cached solves for the ``cache`` setting, or None when off."""
    if setting == "off":
        return None
    if setting == "auto":
        env = os.environ.get("CAGEFREE_POLICY_CACHE", "")
        if env == "off":
            return None
        root = Path(env) if env else Path.home() / ".cache" / "cagefree" / "policies"
    else:
        root = Path(setting)
    return root / "belief_ilqg"


def _describe_model(model) -> Any:
    if dataclasses.is_dataclass(model):
        return json.loads(json.dumps(dataclasses.asdict(model), default=repr))
    return repr(model)


def cache_key(model, settings: BeliefILQGSettings, b0: np.ndarray, t0: float) -> str:
    """sha256 of what changes a solve (as the benchmark cache key: the settings, the env parameters through the
    model's fields, the package version) and the first belief and time."""
    import cagefree

    solver = {k: v for k, v in dataclasses.asdict(settings).items() if k != "cache"}
    payload = {"agent": "belief_ilqg", "settings": solver, "model": [type(model).__module__,
               type(model).__qualname__, _describe_model(model)], "b0": [float(v) for v in np.asarray(b0).ravel()],
               "t0": float(t0), "version": cagefree.__version__}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def write_policy(path: Path, policy: Policy, key: str) -> None:
    """Atomically: a temp file in the same folder, then ``os.replace``. Only valid (``failure`` None) policies."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("wb", dir=path.parent, suffix=".tmp", delete=False) as f:
        np.savez(f, key=np.asarray(key), **{k: getattr(policy, k) for k in _ARRAYS},
                 **{k: np.asarray(getattr(policy, k), np.float64) for k in _SCALARS})
    os.replace(f.name, path)


def read_policy(path: Path, key: str, shapes: dict[str, tuple[int, ...]]) -> Policy | None:
    """The cached policy at ``path``, or None if absent or invalid (then with a warning)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                raise ValueError("its key differs")
            arrays = {k: np.asarray(data[k], np.float64) for k in _ARRAYS}
            scalars = {k: float(data[k]) for k in _SCALARS}
        for k, shape in shapes.items():
            if arrays[k].shape != shape or not np.all(np.isfinite(arrays[k])):
                raise ValueError(f"{k} has shape {arrays[k].shape} (expected {shape}) or non-finite entries")
    except (OSError, ValueError, KeyError) as exc:
        warnings.warn(f"ignoring invalid belief iLQG cache entry {path} ({exc}); solving again", stacklevel=3)
        return None
    return Policy(scalars["t0"], *(arrays[k] for k in _ARRAYS), scalars["value"], int(scalars["iterations"]),
                  int(scalars["evaluations"]), bool(scalars["converged"]), scalars["solve_time"],
                  scalars["solve_cpu_time"], None)


def policy_failure(sol, valid) -> str | None:
    """Why a solution must not be applied, or None."""
    if not (np.isfinite(float(sol.value)) and np.isfinite(float(sol.expected_cost))):
        return "the belief iLQG solve diverged: non-finite expected cost (a non-finite or invalid belief, e.g. a " \
               "covariance that is not positive definite, along every candidate)"
    for name in _ARRAYS:
        if not np.all(np.isfinite(np.asarray(getattr(sol, name)))):
            return f"the belief iLQG solve diverged: non-finite {name}"
    bad = np.flatnonzero(~np.asarray(valid))
    if bad.size:
        return f"the belief iLQG solution leaves the valid beliefs (e.g. a covariance that is not positive " \
               f"definite) at step {int(bad[0])}"
    return None


class BeliefILQG(BeliefAgent):
    """Belief iLQG on a ``FlatBeliefModel``: solved once per episode at its first ``act`` (or loaded), then
    ``u = clip(ū_k + l_k + L_k (b ⊖ b̄_k))``. ``last_info``: ``policy`` ("belief_ilqg", "nominal (fallback)",
    "nominal (beyond the horizon)"), ``step``; at the first step of an episode ``source`` ("solved", "memory",
    "disk cache"), ``solve_time``/``solve_cpu_time`` (s; of the cached solve where loaded), ``iterations``,
    ``evaluations``, ``converged``, ``expected_cost``; ``failed``/``failure`` when the solve failed."""

    Settings = BeliefILQGSettings
    Model = FlatBeliefModel
    _compiled_attributes = ("_solve", "_valid", "_flat", "_error", "_nominal")

    def __init__(self, model, action_space, observation_space, settings: BeliefILQGSettings | None = None):
        self.settings = settings = settings or BeliefILQGSettings()
        self._policy: Policy | None = None   # the last solve, kept for episodes that start from the same belief
        self._policy_key: str | None = None
        self._episode: Policy | None = None  # this episode's policy (None until the first act)
        self._fallback = False
        super().__init__(model, action_space, observation_space, settings)

    def _build(self) -> None:
        model, s = self.model, self.settings
        self._solve = shared_jit(belief_ilqg_solve, model, s.options(), s.horizon_steps)
        self._valid = shared_jit(_belief_valid_all, model)
        self._flat = shared_jit(type(model).flat_belief, model)
        self._error = shared_jit(type(model).flat_belief_error, model)
        self._nominal = shared_jit(type(model).flat_nominal_policy, model)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._episode = None
        self._fallback = False

    # -- the offline solve -----------------------------------------------------------------------
    def solve(self, b0: np.ndarray, t0: float) -> Policy:
        """Solve from the flat belief b0 (d,) at time t0 (no cache); a failed solve has ``failure`` set."""
        start, cpu = time.perf_counter(), time.process_time()
        with jax.enable_x64(self.settings.float64):
            dtype = np.float64 if self.settings.float64 else np.float32
            sol = self._solve(np.asarray(b0, dtype))
            valid = self._valid(sol.X)
            sol = jax.tree_util.tree_map(np.asarray, jax.block_until_ready(sol))
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        failure = policy_failure(sol, valid)
        arrays = {k: np.asarray(getattr(sol, k), np.float64) for k in _ARRAYS}
        return Policy(float(t0), *(arrays[k] for k in _ARRAYS), float(sol.expected_cost), int(sol.iterations),
                      int(sol.evaluations), bool(sol.converged), wall, cpu, failure)

    def _shapes(self, d: int) -> dict[str, tuple[int, ...]]:
        T, m = self.settings.horizon_steps, int(np.prod(self.action_space.shape))
        return {"X": (T + 1, d), "U": (T, m), "L": (T, m, d), "dl": (T, m)}

    def policy_for(self, b0: np.ndarray, t0: float) -> tuple[Policy, str]:
        """The policy from b0 at t0 and where it came from: "memory", "disk cache" or "solved"."""
        key = cache_key(self.model, self.settings, b0, t0)
        if self._policy is not None and key == self._policy_key:
            return self._policy, "memory"
        folder = cache_folder(self.settings.cache)
        path = None if folder is None else folder / f"{key}.npz"
        policy = None if path is None else read_policy(path, key, self._shapes(b0.shape[0]))
        source = "disk cache"
        if policy is None:
            policy, source = self.solve(b0, t0), "solved"
            if path is not None and policy.failure is None:
                try:
                    write_policy(path, policy, key)
                except OSError as exc:
                    warnings.warn(f"could not cache the belief iLQG solve at {path} ({exc})", RuntimeWarning,
                                  stacklevel=2)
        self._policy, self._policy_key = policy, key
        return policy, source

    # -- acting ----------------------------------------------------------------------------------
    def decide(self, robot, belief, t: float) -> tuple[np.ndarray, dict[str, Any]]:
        b = np.asarray(self._flat(robot, belief), np.float64)
        info: dict[str, Any] = {}
        if self._episode is None:
            policy, source = self.policy_for(b, t)
            self._episode = policy
            info = {"source": source, "solve_time": policy.solve_time, "solve_cpu_time": policy.solve_cpu_time,
                    "iterations": policy.iterations, "evaluations": policy.evaluations,
                    "converged": policy.converged, "expected_cost": policy.value}
        policy = self._episode
        k = int(round((t - policy.t0) / float(self.model.dt)))
        self._fallback = policy.failure is not None
        if self._fallback or not 0 <= k < policy.U.shape[0]:
            what = "nominal (fallback)" if self._fallback else "nominal (beyond the horizon)"
            info.update(policy=what, step=k, **({"failure": f"{policy.failure}: acted with the nominal controller"}
                                                if self._fallback else {}))
            return np.asarray(self._nominal(b), np.float64), info
        error = np.asarray(self._error(b, policy.X[k]), np.float64)
        u = policy.U[k] + policy.dl[k] + policy.L[k] @ error
        info.update(policy="belief_ilqg", step=k)
        return u, info

    def act(self, observation, info=None) -> np.ndarray:
        action = super().act(observation, info)
        if self._fallback:
            self.last_info["failed"] = True
        return action


__all__ = ["BeliefILQG", "BeliefILQGSettings", "Policy", "belief_ilqg_solve", "belief_problem", "cache_folder",
           "cache_key", "nominal_controls"]
