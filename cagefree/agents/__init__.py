"""Agents behind one API: ``agent.reset(seed)``, ``agent.act(obs, info) -> action``, ``agent.last_info``.

``make(name, env, **overrides)`` builds a registered agent from an env, with defaults from the scenario's
``configs/<scenario>.yaml`` (the thesis' settings) and ``overrides`` on top; unknown keys and bad values raise
``ValueError``, and so does an env whose model does not satisfy the protocol the agent declares
(``cagefree.protocols``).
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym

from cagefree import SCENARIO_AGENTS
from cagefree.agents.base import Agent, BaseAgent, BeliefAgent, MPCAgent, RandomAgent, SampledCostAgent
from cagefree.config import load_entry_point, load_yaml, merge_config

# name -> an Agent class (``from_env`` and ``Settings``), a factory(env, **settings) -> Agent, or the
# ``"module:attribute"`` string of either (imported on first use, so ``import cagefree.agents`` imports no planner)
REGISTRY: dict[str, Callable[..., Agent] | str] = {}
SUMMARIES: dict[str, str] = {}  # name -> what the agent is, one line (the README's agent table)


def register(name: str, factory: Callable[..., Agent] | str, overwrite: bool = False, summary: str = "") -> None:
    """Register an Agent class (built with ``from_env``), ``factory(env, **settings) -> Agent``, or the
    ``"module:attribute"`` entry point of either (imported when first used), under ``name`` (e.g. a user's own
    planner), with a one-line ``summary``. A name registered already raises unless ``overwrite``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"an agent name must be a non-empty string, got {name!r}")
    if name in REGISTRY and not overwrite:
        raise ValueError(f"agent {name!r} is registered already (pass overwrite=True to replace it)")
    if isinstance(factory, str):
        if not all(factory.partition(":")[::2]):
            raise ValueError(f"agent {name!r}: an entry point is 'module:attribute', got {factory!r}")
        REGISTRY[name], SUMMARIES[name] = factory, summary
        return
    if not (hasattr(factory, "from_env") if isinstance(factory, type) else callable(factory)):
        raise ValueError(f"agent {name!r}: expected an Agent class with from_env or a factory(env, **settings), "
                         f"got {factory!r}")
    REGISTRY[name], SUMMARIES[name] = factory, summary


def factory_of(name: str) -> Callable[..., Agent]:
    """The Agent class or factory registered as ``name``, importing its module if it was registered by entry
    point (ValueError for an unknown name or an entry point that does not import)."""
    if name not in REGISTRY:
        raise ValueError(f"unknown agent {name!r}; registered agents are {sorted(REGISTRY)}")
    entry = REGISTRY[name]
    if isinstance(entry, str):
        REGISTRY[name] = entry = load_entry_point(entry, f"agent {name!r}")
    return entry


def _settings_class(factory: Callable) -> type | None:
    return getattr(factory, "Settings", None)


def _check_factory_settings(name: str, factory: Callable, settings: Mapping[str, Any]) -> None:
    """Settings of an agent without a ``Settings`` class: none for an Agent class; for a factory function
    the keyword parameters after ``env`` (any with ``**kwargs``), its required ones included."""
    if isinstance(factory, type):
        if settings:
            raise ValueError(f"agent {name!r} takes no settings (it has no Settings class), got {sorted(settings)}")
        return
    params = list(inspect.signature(factory).parameters.values())[1:]  # after env
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return
    named = [p for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    allowed = [p.name for p in named]
    unknown = sorted(set(settings) - set(allowed), key=str)
    if unknown:
        raise ValueError(f"unknown {name} setting key(s) {unknown}; allowed keys are {sorted(allowed)}"
                         if allowed else f"agent {name!r} takes no settings, got {sorted(settings)}")
    missing = [p.name for p in named if p.default is p.empty and p.name not in settings]
    if missing:
        raise ValueError(f"agent {name!r} needs the setting(s) {missing}")


def agent_defaults(name: str, env: gym.Env, agent_configs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The settings of agent ``name`` from ``agent_configs`` (a config's ``agents:`` section) or, when None,
    from the env's scenario file ``configs/<env.unwrapped.config_name>.yaml``."""
    if agent_configs is None:
        scenario = getattr(env.unwrapped, "config_name", None)
        agent_configs = (load_yaml(scenario).get("agents") or {}) if scenario else {}
    defaults = agent_configs.get(name) or {}
    if not isinstance(defaults, Mapping):
        raise ValueError(f"the settings of agent {name!r} must be a mapping, got {defaults!r}")
    return dict(defaults)


def resolve_settings(name: str, env: gym.Env, overrides: Mapping[str, Any] | None = None,
                     agent_configs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Every setting agent ``name`` would run with on ``env``: its dataclass defaults, then the config's
    (``agent_defaults``), then ``overrides``; validated. An agent without a settings class returns the merge
    after checking its keys: an Agent class takes none (ValueError on any), a factory function the keyword
    parameters of its signature."""
    factory = factory_of(name)
    merged = {**agent_defaults(name, env, agent_configs), **(overrides or {})}
    settings_cls = _settings_class(factory)
    if settings_cls is None:
        _check_factory_settings(name, factory, merged)
        return merged
    return dataclasses.asdict(merge_config(settings_cls(), merged, what=f"{name} setting"))


def build(name: str, env: gym.Env, settings: Mapping[str, Any]) -> Agent:
    """Build the registered agent ``name`` for ``env`` from settings resolved already (``resolve_settings``,
    as the benchmark stores them): no config file is read again, so the agent runs with exactly these."""
    factory = factory_of(name)
    construct = factory.from_env if isinstance(factory, type) else factory
    return construct(env, **settings)


def make(name: str, env: gym.Env, **overrides: Any) -> Agent:
    """Build the registered agent ``name`` for ``env``: scenario defaults, then ``overrides``."""
    return build(name, env, resolve_settings(name, env, overrides))


for _name, _factory, _summary in (
    ("ilqg", "cagefree.agents.rat_ilqr:ILEQGAgent",
     "iLQG: iLEQG at θ = 0 on a TrajectoryModel (the configs set theta 0)"),
    ("ileqg", "cagefree.agents.rat_ilqr:ILEQGAgent",
     "iLEQG at a fixed risk sensitivity θ"),
    ("rat_ilqr", "cagefree.agents.rat_ilqr:RATiLQR",
     "RAT iLQR (Algorithm 5.1): cross-entropy over θ of iLEQG's cost-to-go + d/θ (use_theta_max: iLEQG at θ_max)"),
    ("pets", "cagefree.agents.pets:PETS",
     "PETS: cross-entropy over control sequences scored on samples of the true noise mixture"),
    ("sacbp", "cagefree.agents.sacbp:SACBP",
     "SACBP (Algorithms 3.1, 3.2) on a belief env: SAC perturbations from autodiff adjoints of the belief flow"),
    ("greedy", "cagefree.agents.greedy:Greedy",
     "belief envs: a step down the information-cost gradient (Box) or the best sampled one-step value (Discrete)"),
    ("mcts_dpw", "cagefree.agents.mcts_dpw:MCTSDPW",
     "belief envs: MCTS with double progressive widening over the belief MDP, batched and compiled"),
    ("tlqg", "cagefree.agents.tlqg:TLQG",
     "TLQGModel belief envs: T-LQG (Ipopt via CasADi through the EKF covariance recursion, LQR, KL replanning)"),
    ("ergodic", "cagefree.agents.ergodic:Ergodic",
     "ErgodicModel belief envs: receding-horizon ergodic exploration of the information density"),
    ("belief_ilqg", "cagefree.agents.belief_ilqg:BeliefILQG",
     "FlatBeliefModel belief envs: offline belief-space iLQG (van den Berg et al. 2012), cached"),
    ("nominal_policy", "cagefree.agents.nominal:NominalPolicyAgent",
     "belief envs whose model has a nominal_policy: that policy alone"),
    ("position_controller", "cagefree.agents.nominal:NominalPolicyAgent",
     "nominal_policy under its older name"),
    ("bic", "cagefree.agents.bic:BIC",
     "BufferedCellModel envs: buffered input cell (LQ reference follower projected onto the buffered Voronoi cell)"),
    ("rssac", "cagefree.agents.rssac:RSSAC",
     "SampledCostModel envs: risk-sensitive SAC (Algorithm 4.1; θ = 0: risk neutral)"),
    ("nominal_search", "cagefree.agents.rssac:NominalSearch",
     "SampledCostModel envs: RSSAC without the perturbation (the best nominal candidate)"),
    ("exhaustive_search", "cagefree.agents.exhaustive_search:ExhaustiveSearch",
     "SampledCostModel envs: every motion-primitive sequence scored by the entropic risk"),
    ("random", "cagefree.agents.base:RandomAgent",
     "uniformly random actions from a seeded generator"),
    ("sb3", "cagefree.agents.sb3:SB3Agent",
     "a trained Stable-Baselines3 model (path=<model.zip>), loaded without unpickling"),
):
    register(_name, _factory, summary=_summary)


def _learned(algo: str) -> Callable[..., Agent]:
    def factory(env: gym.Env, path: str | None = None, deterministic: bool = True) -> Agent:
        """The shipped ``algo`` policy of ``env``'s id (``cagefree.baselines``), or the policy at ``path``."""
        from cagefree import baselines

        return baselines.load(algo, env, path, deterministic)

    factory.__name__ = f"{algo}_baseline"
    return factory


for _name, (_entry, _summary) in SCENARIO_AGENTS.items():  # a scenario's own agents (cagefree/__init__.py)
    register(_name, _entry, summary=_summary)

for _algo in ("ppo", "sac"):  # learned baselines: the shipped policy of the env's id, or path=<model.zip>
    register(_algo, _learned(_algo), summary=f"the shipped {_algo.upper()} policy of the env's id "
                                             f"(cagefree/baselines/), or path=<policy.zip>")

# planner classes, imported on first access (PEP 562) like the registry's entries
_LAZY = {**{cls: f"cagefree.agents.{module}" for cls, module in {
    "ILEQGAgent": "rat_ilqr", "RATiLQR": "rat_ilqr", "PETS": "pets", "SACBP": "sacbp", "Greedy": "greedy",
    "MCTSDPW": "mcts_dpw", "TLQG": "tlqg", "Ergodic": "ergodic", "NominalPolicyAgent": "nominal", "BIC": "bic",
    "RSSAC": "rssac", "NominalSearch": "rssac", "ExhaustiveSearch": "exhaustive_search", "SB3Agent": "sb3",
    "MLPPolicy": "mlp_policy", "BeliefILQG": "belief_ilqg"}.items()}}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Agent", "BaseAgent", "BeliefAgent", "MPCAgent", "RandomAgent", "SampledCostAgent", *_LAZY, "REGISTRY",
           "SUMMARIES", "build", "make", "register", "factory_of", "agent_defaults", "resolve_settings"]
