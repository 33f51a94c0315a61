"""The one seeded evaluation loop used by every script and test.

``evaluate(agent, env, episodes, seed)`` runs episodes with seeds ``seed, seed + 1, …`` (env and agent are
both reset with the episode's seed) and returns one dict per episode, sorted by seed:

- ``seed``, ``return``, ``length``, ``is_success`` (when the env reports it);
- the env's episode metrics: ``env.unwrapped.episode_metrics`` maps a row name to (info key, reduction), see
  ``reduce_metric`` (e.g. min over steps, mean, 1 if any step had a positive value, the value at ``at:50s``
  of simulated time with ``env.unwrapped.dt`` s per step, or the per-step curve);
- planner wall time per ``act`` call: ``step_time_median``, ``step_time_p95`` (the first call of each
  process, which includes compilation, is left out and reported as ``first_step_time``);
- every scalar number the agent reports in ``last_info``, averaged over the episode as ``<key>_mean``.

Episodes can run in ``n_jobs`` spawned processes, one episode per task; then ``env`` must be an id and
``agent`` a registry name or a picklable factory ``factory(env) -> Agent``. Workers exit when their parent
dies. Ctrl-C (``KeyboardInterrupt``) stops a run at once and raises ``EvaluationInterrupted``, which carries
the rows of the episodes that had finished.
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
import weakref
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from numbers import Number
from typing import Any

import gymnasium as gym
import numpy as np

AgentSpec = Any  # an Agent, a registry name, or a factory(env) -> Agent

_compiled: weakref.WeakSet = weakref.WeakSet()  # agents whose first (compiling) call has been made


class EvaluationInterrupted(KeyboardInterrupt):
    """Raised by ``evaluate`` on Ctrl-C; ``rows`` holds the finished episodes' rows, sorted by seed."""

    def __init__(self, rows: list[dict[str, Any]]):
        self.rows = sorted(rows, key=lambda r: r["seed"])
        super().__init__(f"evaluation interrupted after {len(self.rows)} finished episode(s)")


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


MAX_EPISODE_STEPS = 10_000_000  # run_episode's bound for envs that never end by themselves


def run_episode(agent, env: gym.Env, seed: int, record: bool = False,
                max_steps: int = MAX_EPISODE_STEPS) -> dict[str, Any]:
    """One seeded episode of at most ``max_steps`` steps; ``record=True`` adds ``states`` (T+1, n), each
    step's ``last_info`` (``agent_infos``) and env ``info`` (``env_infos``), and the last one (``final_info``).
    An agent with ``check_compatible(env)`` is checked first (it raises ``ValueError`` if it was built for
    another env configuration)."""
    if hasattr(agent, "check_compatible"):
        agent.check_compatible(env)
    metrics: dict[str, tuple[str, str]] = dict(getattr(env.unwrapped, "episode_metrics", {}))
    dt = getattr(env.unwrapped, "dt", None)
    for _, how in metrics.values():  # reject bad declarations before running the episode
        reduce_metric([], how, dt)
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    values: dict[str, list[float]] = {key: [] for key, _ in metrics.values()}
    diagnostics: dict[str, list[float]] = {}
    step_times: list[float] = []
    first_step_time = np.nan
    total, length, done = 0.0, 0, False
    states, infos, env_infos = [info.get("state")], [], []
    while not done and length < max_steps:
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
            env_infos.append(info)
    row: dict[str, Any] = {"seed": seed, "return": total, "length": length}
    if "is_success" in info:
        row["is_success"] = float(info["is_success"])
    for name, (key, how) in metrics.items():
        row[name] = reduce_metric(values[key], how, dt)
    row["step_time_median"] = float(np.median(step_times)) if step_times else np.nan
    row["step_time_p95"] = float(np.percentile(step_times, 95)) if step_times else np.nan
    row["first_step_time"] = float(first_step_time)
    for key, vals in diagnostics.items():
        row[f"{key}_mean"] = float(np.mean(vals))
    if record:
        row["states"] = np.asarray(states)
        row["agent_infos"] = infos
        row["env_infos"] = env_infos
        row["final_info"] = info
    return row


_REDUCERS: dict[str, Callable[[list[float]], float]] = {
    "min": np.min, "max": np.max, "mean": np.mean, "sum": np.sum, "final": lambda v: v[-1],
    "any": lambda v: float(np.any(np.asarray(v) > 0))}


def reduce_metric(values: list[float], how: str, dt: float | None = None):
    """Episode reduction of a per-step info value: min, max, mean, sum, final, any (1.0 if any is > 0),
    curve (the whole list), or ``at:<seconds>s`` (the value after round(seconds / dt) steps, nan if the episode
    was shorter; ``dt`` = the env's seconds per step). nan for min … any on an empty list."""
    if how.startswith("at:"):
        if not how.endswith("s"):
            raise ValueError(f"metric reduction {how!r}: give a time in seconds of simulated time, e.g. 'at:50s'")
        if dt is None:
            raise ValueError(f"metric reduction {how!r} needs the env's step duration: add a `dt` property "
                             "(seconds per env step) to the env")
        k = round(float(how[3:-1]) / dt)
        if k < 1:
            raise ValueError(f"metric reduction {how!r}: the time must be at least one step ({dt} s)")
        return float(values[k - 1]) if len(values) >= k else np.nan
    if how == "curve":
        return list(values)
    if how not in _REDUCERS:
        raise ValueError(f"unknown metric reduction {how!r}; use one of {sorted(_REDUCERS)}, at:<seconds>s or curve")
    return float(_REDUCERS[how](values)) if values else np.nan


def _run_seeds(agent: AgentSpec, env: str | gym.Env, config: dict | None, seeds: Sequence[int],
               progress: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    try:
        env_ = _make_env(env, config)
        agent_ = _make_agent(agent, env_)
        for s in seeds:
            rows.append(run_episode(agent_, env_, int(s)))
            if progress is not None:
                progress()
    except KeyboardInterrupt:
        raise EvaluationInterrupted(rows) from None
    return rows


_worker: dict[str, Any] = {}  # in a worker process: the run's (agent, env, config) spec, then its env and agent

PARENT_POLL_S = 0.2  # how often a worker checks that its parent is alive


def _init_worker(parent_pid: int, agent: AgentSpec, env: str, config: dict | None) -> None:
    """Pool initializer: ignore Ctrl-C (the parent stops the workers) and exit when the parent dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Linux: SIGKILL at once when the thread that started this worker ends; that is the thread running
    # evaluate (ProcessPoolExecutor spawns in submit), which outlives the pool. The poll also covers other
    # systems and a parent that died before prctl.
    if sys.platform == "linux":
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="cagefree-parent-watch", daemon=True).start()
    _worker["spec"] = (agent, env, config)


def _worker_episode(seed: int) -> dict[str, Any]:
    if "agent" not in _worker:
        agent, env, config = _worker["spec"]
        _worker["env"] = _make_env(env, config)
        _worker["agent"] = _make_agent(agent, _worker["env"])
    return run_episode(_worker["agent"], _worker["env"], seed)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel pending episodes and kill the workers without waiting for running ones."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # no public API before Python 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        p.kill()
    for p in processes:
        p.join(timeout=1.0)


def evaluate(agent: AgentSpec, env: str | gym.Env, episodes: int, seed: int = 0, config: dict | None = None,
             n_jobs: int = 1, progress: bool | str = False) -> list[dict[str, Any]]:
    """Run ``episodes`` seeded episodes; one result dict per episode, sorted by seed (see module docstring).

    ``progress``: show a tqdm bar (a string is used as its label). On Ctrl-C raises ``EvaluationInterrupted``
    (a ``KeyboardInterrupt``) with the finished rows.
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
        rows: list[dict[str, Any]] = []
        pool = ProcessPoolExecutor(min(n_jobs, episodes), mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker, initargs=(os.getpid(), agent, env, config))
        try:
            futures = [pool.submit(_worker_episode, s) for s in seeds]
            for future in as_completed(futures):
                rows.append(future.result())
                if bar:
                    bar.update()
        except KeyboardInterrupt:
            _stop(pool)
            raise EvaluationInterrupted(rows) from None
        except BaseException:
            _stop(pool)
            raise
        pool.shutdown()
        return sorted(rows, key=lambda r: r["seed"])
    finally:
        if bar:
            bar.close()
