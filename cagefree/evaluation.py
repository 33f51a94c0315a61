"""The one seeded evaluation loop used by every script and test.

``evaluate(agent, env, episodes, seed)`` runs episodes with seeds ``seed, seed + 1, …`` (env and agent are
both reset with the episode's seed) and returns one dict per episode:

- ``seed``, ``return``, ``length``, ``is_success`` (when the env reports it);
- the env's episode metrics: ``env.unwrapped.episode_metrics`` maps a row name to (info key, reduction), see
  ``reduce_metric`` (pedestrian crossing: ``min_separation`` = min over steps, ``tracking_error`` = mean,
  ``collision`` = 1 if any step had cost; tracking: ``worst_entropy_final``, at t = 50/100/150 s, and the
  per-step ``worst_entropy_curve``);
- planner wall time per ``act`` call: ``step_time_median``, ``step_time_p95`` (the first call of each
  process, which includes compilation, is left out and reported as ``first_step_time``);
- every scalar number the agent reports in ``last_info``, averaged over the episode as ``<key>_mean``
  (RAT iLQR: ``theta_ratio_mean`` is the time-averaged θ*/θ_max).

Episodes can run in ``n_jobs`` processes; then ``env`` must be an id and ``agent`` a registry name or a
picklable factory ``factory(env) -> Agent``.
"""
from __future__ import annotations

import multiprocessing
import time
import weakref
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from numbers import Number
from typing import Any

import gymnasium as gym
import numpy as np

AgentSpec = Any  # an Agent, a registry name, or a factory(env) -> Agent

_compiled: weakref.WeakSet = weakref.WeakSet()  # agents whose first (compiling) call has been made


def _make_env(env: str | gym.Env, config: dict | None) -> gym.Env:
    if isinstance(env, str):
        import cagefree  # noqa: F401  (registers the ids)

        return gym.make(env, config=config) if config else gym.make(env)
    if config:
        raise ValueError("config can only be given together with an env id, not an env instance")
    return env


def _make_agent(agent: AgentSpec, env: gym.Env):
    if isinstance(agent, str):
        from cagefree import agents

        return agents.make(agent, env)
    if hasattr(agent, "act"):
        return agent
    if callable(agent):
        return agent(env)
    raise TypeError(f"agent must be an Agent, a registry name or a factory(env) -> Agent, got {type(agent)}")


def run_episode(agent, env: gym.Env, seed: int, record: bool = False) -> dict[str, Any]:
    """One seeded episode; ``record=True`` adds ``states`` (T+1, n), each step's ``last_info`` and the last
    step's env ``info`` (``final_info``)."""
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    metrics: dict[str, tuple[str, str]] = dict(getattr(env.unwrapped, "episode_metrics", {}))
    values: dict[str, list[float]] = {key: [] for key, _ in metrics.values()}
    diagnostics: dict[str, list[float]] = {}
    step_times: list[float] = []
    first_step_time = np.nan
    total, length, done = 0.0, 0, False
    states, infos = [info.get("state")], []
    while not done:
        start = time.perf_counter()
        action = agent.act(obs, info)
        elapsed = time.perf_counter() - start
        if agent in _compiled:
            step_times.append(elapsed)
        else:
            _compiled.add(agent)
            first_step_time = elapsed
        last = getattr(agent, "last_info", {}) or {}
        for key, value in last.items():
            if isinstance(value, Number | np.number | np.bool_) and key != "compute_time":
                diagnostics.setdefault(key, []).append(float(value))
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        length += 1
        done = terminated or truncated
        for key in values:
            if key in info:
                values[key].append(float(info[key]))
        if record:
            states.append(info.get("state"))
            infos.append(dict(last))
    row: dict[str, Any] = {"seed": seed, "return": total, "length": length}
    if "is_success" in info:
        row["is_success"] = float(info["is_success"])
    for name, (key, how) in metrics.items():
        row[name] = reduce_metric(values[key], how)
    row["step_time_median"] = float(np.median(step_times)) if step_times else np.nan
    row["step_time_p95"] = float(np.percentile(step_times, 95)) if step_times else np.nan
    row["first_step_time"] = float(first_step_time)
    for key, vals in diagnostics.items():
        row[f"{key}_mean"] = float(np.mean(vals))
    if record:
        row["states"] = np.asarray(states)
        row["agent_infos"] = infos
        row["final_info"] = info
    return row


def reduce_metric(values: list[float], how: str):
    """Episode reduction of a per-step info value: min, max, mean, sum, final, any (1.0 if any is > 0),
    at:<step> (the value after that many steps, 1-based), or curve (the whole list)."""
    if how == "curve":
        return list(values)
    if not values:
        return np.nan
    if how.startswith("at:"):
        k = int(how[3:])
        return float(values[k - 1]) if len(values) >= k else np.nan
    reducers = {"min": np.min, "max": np.max, "mean": np.mean, "sum": np.sum, "final": lambda v: v[-1],
                "any": lambda v: float(np.any(np.asarray(v) > 0))}
    if how not in reducers:
        raise ValueError(f"unknown metric reduction {how!r}; use one of {sorted(reducers)}, at:<step> or curve")
    return float(reducers[how](values))


def _run_seeds(agent: AgentSpec, env: str | gym.Env, config: dict | None, seeds: Sequence[int],
               progress: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    env_ = _make_env(env, config)
    agent_ = _make_agent(agent, env_)
    rows = []
    for s in seeds:
        rows.append(run_episode(agent_, env_, int(s)))
        if progress is not None:
            progress()
    return rows


def evaluate(agent: AgentSpec, env: str | gym.Env, episodes: int, seed: int = 0, config: dict | None = None,
             n_jobs: int = 1, progress: bool | str = False) -> list[dict[str, Any]]:
    """Run ``episodes`` seeded episodes; one result dict per episode (see module docstring).

    ``progress``: show a tqdm bar (a string is used as its label).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    seeds = [seed + i for i in range(episodes)]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        label = progress if isinstance(progress, str) else type(agent).__name__ if hasattr(agent, "act") else str(agent)
        bar = tqdm(total=episodes, desc=label[:40], leave=False)
    try:
        if n_jobs <= 1:
            return _run_seeds(agent, env, config, seeds, bar.update if bar else None)
        if not isinstance(env, str) or hasattr(agent, "act"):
            raise ValueError("n_jobs > 1 needs an env id and an agent name or picklable factory, not instances")
        chunks = [seeds[i::n_jobs] for i in range(n_jobs) if seeds[i::n_jobs]]
        rows: list[dict[str, Any]] = []
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(len(chunks), mp_context=ctx) as pool:
            for chunk_rows in pool.map(_run_seeds, *zip(*[(agent, env, config, c) for c in chunks])):
                rows.extend(chunk_rows)
                if bar:
                    bar.update(len(chunk_rows))
        return sorted(rows, key=lambda r: r["seed"])
    finally:
        if bar:
            bar.close()
