"""Fill JAX's persistent compilation cache ahead: build an env and its planners, one ``act`` each.

    python -m cagefree.precompile --env ENV_ID [--agents ilqg,rat_ilqr] [--config K=V ...]

A planner's first ``act`` in a process compiles its JAX program (seconds to a minute on two cores); with the
persistent cache (``cagefree.jax_setup.configure_jax``: ``$CAGEFREE_JAX_CACHE`` or ``~/.cache/cagefree/jax``)
later processes load it instead. Agents are built from the scenario's defaults (``configs/<scenario>.yaml``),
as ``cagefree.agents.make`` does; an env config or agent settings that change array shapes (a horizon, the
number of vehicles or samples) compile a program of their own.
"""
from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence
from typing import Any

from cagefree.jax_setup import use_single_threaded_xla

__all__ = ["precompile", "main"]


def scenario_agents(env) -> list[str]:
    """The agent names of the env's scenario file (its ``agents:`` section), in file order."""
    from cagefree.config import load_yaml

    scenario = getattr(env.unwrapped, "config_name", "")
    return list((load_yaml(scenario).get("agents") or {}) if scenario else {})


def precompile(env_id: str, agent_names: Sequence[str] | None = None, config: Mapping[str, Any] | None = None,
               seed: int = 0, cache_dir: str | None = None, verbose: bool = True) -> dict[str, float]:
    """Build ``env_id`` (``gym.make(env_id, config=config)``) and each agent of ``agent_names`` (default: the
    scenario's agents) with its scenario defaults, and run one ``act`` per agent on the env's first
    observation (reset with ``seed``) so that its compiled programs land in the persistent cache
    (``cache_dir``: see ``configure_jax``). Returns {agent name: seconds of its first act}; ``verbose``
    prints each. Unknown env ids and agent names raise ``ValueError`` before anything is compiled."""
    use_single_threaded_xla()
    import gymnasium as gym

    import cagefree  # noqa: F401  (registers the env ids)
    from cagefree import agents, jax_setup

    if env_id not in gym.registry:
        known = sorted(k for k in gym.registry if k.startswith("cagefree/"))
        raise ValueError(f"unknown env id {env_id!r}; cagefree's env ids are {known}")
    names = list(agent_names) if agent_names is not None else None
    unknown = sorted(set(names or ()) - set(agents.REGISTRY))
    if unknown:
        raise ValueError(f"unknown agent(s) {unknown}; registered agents are {sorted(agents.REGISTRY)}")
    jax_setup.configure_jax(cache_dir)
    env = gym.make(env_id, config=dict(config)) if config else gym.make(env_id)
    try:
        names = scenario_agents(env) if names is None else names
        if not names:
            raise ValueError(f"{env_id} has no scenario agents; pass agent_names")
        built = {name: agents.make(name, env) for name in names}  # every agent's settings checked first
        if verbose:
            where = jax_setup.active_cache_dir or "off (CAGEFREE_JAX_CACHE=off): only this process gains"
            print(f"{env_id}: persistent compilation cache {where}", flush=True)
        times = {}
        for name, agent in built.items():
            obs, info = env.reset(seed=seed)
            agent.reset(seed=seed)
            start = time.perf_counter()
            agent.act(obs, info)
            times[name] = time.perf_counter() - start
            if verbose:
                print(f"  {name}: first act {times[name]:.1f} s", flush=True)
        return times
    finally:
        env.close()


def _parse_config(items: Sequence[str]) -> dict[str, Any]:
    """['key=value', ...] -> {key: YAML-parsed value}."""
    import yaml

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--config takes KEY=VALUE, got {item!r}")
        out[key] = yaml.safe_load(value)
    return out


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m cagefree.precompile", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True, help="env id, as gym.make takes it")
    parser.add_argument("--agents", default=None, help="comma-separated agent names (default: the scenario's)")
    parser.add_argument("--config", nargs="*", default=[], metavar="KEY=VALUE", help="env config entries")
    parser.add_argument("--cache-dir", default=None, help="persistent cache folder (default: $CAGEFREE_JAX_CACHE "
                        "or ~/.cache/cagefree/jax)")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.agents.split(",") if n.strip()] if args.agents else None
    try:
        precompile(args.env, names, _parse_config(args.config), cache_dir=args.cache_dir)
    except ValueError as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
