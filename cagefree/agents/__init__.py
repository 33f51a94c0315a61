"""Agents behind one API: ``agent.reset(seed)``, ``agent.act(obs, info) -> action``, ``agent.last_info``.

``make(name, env, **overrides)`` builds a registered agent from an env, with defaults from the scenario's
``configs/<scenario>.yaml`` (the thesis' settings) and ``overrides`` on top; unknown keys raise ValueError.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from cagefree.agents.base import Agent, BaseAgent, MPCAgent, RandomAgent
from cagefree.agents.mcts_dpw import MCTSDPW
from cagefree.agents.pets import PETS
from cagefree.agents.rat_ilqr import ILEQGAgent, RATiLQR
from cagefree.agents.sacbp import SACBP, Greedy
from cagefree.agents.sb3 import SB3Agent
from cagefree.config import load_yaml, merge_config


def _sb3(env: gym.Env, path: str, algo: str | None = None, deterministic: bool = True) -> SB3Agent:
    return SB3Agent.load(path, algo=algo, deterministic=deterministic)


REGISTRY: dict[str, Callable[..., Agent]] = {
    "ilqg": ILEQGAgent.from_env,          # iLEQG at θ = 0
    "ileqg": ILEQGAgent.from_env,         # iLEQG at a fixed θ
    "rat_ilqr": RATiLQR.from_env,         # use_theta_max=True: iLEQG with θ_max
    "pets": PETS.from_env,
    "sacbp": SACBP.from_env,              # belief envs (…Belief-v0)
    "greedy": Greedy.from_env,            # belief envs: gradient step on h after one filter update
    "mcts_dpw": MCTSDPW.from_env,         # belief envs: MCTS with double progressive widening
    "random": RandomAgent.from_env,
    "sb3": _sb3,                          # path=<model.zip>, algo=ppo|sac|...
}


def agent_defaults(name, env, agent_configs=None) -> dict:
    """settings of agent `name` from agent_configs (a config's `agents:` section) or, when None, from configs/<env.unwrapped.config_name>.yaml"""
    if agent_configs is None:
        scenario = getattr(env.unwrapped, "config_name", None)
        agent_configs = (load_yaml(scenario).get("agents") or {}) if scenario else {}
    return dict(agent_configs.get(name) or {})


def resolve_settings(name, env, overrides=None, agent_configs=None) -> dict:
    """Every setting agent `name` would run with on `env`: dataclass defaults, then config, then overrides; validated."""
    if name not in REGISTRY:
        raise ValueError(f"unknown agent {name!r}; registered agents are {sorted(REGISTRY)}")
    merged = {**agent_defaults(name, env, agent_configs), **(overrides or {})}
    settings_cls = getattr(REGISTRY[name], "__self__", None) and getattr(REGISTRY[name].__self__, "Settings", None)
    if settings_cls is None:
        return merged
    return dataclasses.asdict(merge_config(settings_cls(), merged, what=f"{name} setting"))


def make(name: str, env: gym.Env, **overrides: Any) -> Agent:
    """Build the registered agent ``name`` for ``env``: scenario defaults, then ``overrides``."""
    if name not in REGISTRY:
        raise ValueError(f"unknown agent {name!r}; registered agents are {sorted(REGISTRY)}")
    return REGISTRY[name](env, **{**agent_defaults(name, env), **overrides})


def register(name: str, factory: Callable[..., Agent]) -> None:
    """Register ``factory(env, **settings) -> Agent`` under ``name`` (e.g. a user's own planner)."""
    REGISTRY[name] = factory


__all__ = ["Agent", "BaseAgent", "MPCAgent", "RandomAgent", "ILEQGAgent", "RATiLQR", "PETS", "SB3Agent",
           "SACBP", "Greedy", "MCTSDPW",
           "REGISTRY", "make", "register", "agent_defaults", "resolve_settings"]
