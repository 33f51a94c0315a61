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

Episodes can run in ``n_jobs`` spawned processes (``backend="local"``) or as Ray tasks (``backend="ray"``,
see ``evaluate``), one episode per task; then ``env`` must be an id and ``agent`` a registry name or a
picklable factory ``factory(env) -> Agent``, and each worker process builds its own env and agent. Local
workers exit when their parent dies. Every backend gives the same rows (apart from the timing keys).

Failures: an episode that raises does not stop the others. Every episode runs, then ``evaluate`` raises
``EvaluationFailed`` (chained from the first failure), which carries the finished rows and one error record
per failed episode (seed, exception, traceback). Building the env or agent in the serial backend raises at
once (no episode ran). Ctrl-C (``KeyboardInterrupt``) stops a run at once and raises
``EvaluationInterrupted``, which carries the rows of the episodes that had finished. Bad arguments (a seed
that is not an integer >= 0, more than ``MAX_EPISODES`` episodes) raise ValueError before any episode runs.
``row_problem`` checks a row read back from elsewhere (e.g. a cache) against this schema.
"""
from __future__ import annotations

import math
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
import uuid
import warnings
import weakref
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from numbers import Number
from typing import Any

import gymnasium as gym
import numpy as np

from cagefree.seeding import check_seed

AgentSpec = Any  # an Agent, a registry name, or a factory(env) -> Agent
BACKENDS = ("local", "ray")

_compiled: weakref.WeakSet = weakref.WeakSet()  # agents whose first (compiling) call has been made


class EvaluationInterrupted(KeyboardInterrupt):
    """Raised by ``evaluate`` on Ctrl-C; ``rows`` holds the finished episodes' rows, sorted by seed."""

    def __init__(self, rows: list[dict[str, Any]]):
        self.rows = sorted(rows, key=lambda r: r["seed"])
        super().__init__(f"evaluation interrupted after {len(self.rows)} finished episode(s)")


class EvaluationFailed(RuntimeError):
    """Raised by ``evaluate`` after every episode ran when some raised. ``rows``: the finished episodes' rows,
    sorted by seed; ``errors``: one dict per failed episode, sorted by seed, with ``seed``, ``error``
    (``"Type: message"``) and ``traceback`` (text, the worker's traceback where the episode ran remotely)."""

    def __init__(self, rows: list[dict[str, Any]], errors: list[dict[str, Any]]):
        self.rows = sorted(rows, key=lambda r: r["seed"])
        self.errors = sorted(errors, key=lambda e: e["seed"])
        lines = [f"  seed {e['seed']}: {e['error']}" for e in self.errors[:10]]
        more = [f"  ... and {len(self.errors) - 10} more"] if len(self.errors) > 10 else []
        super().__init__(f"{len(self.errors)} of {len(self.rows) + len(self.errors)} episode(s) failed "
                         "(the others finished; see .rows and .errors):\n" + "\n".join(lines + more))


def _error_record(seed: int, exc: BaseException) -> dict[str, Any]:
    """The error of the episode with ``seed``; a Ray task error is reported as the exception it wraps."""
    cause = getattr(exc, "cause", None)
    shown = cause if isinstance(cause, BaseException) else exc
    return {"seed": int(seed), "error": f"{type(shown).__name__}: {shown}",
            "traceback": "".join(traceback.format_exception(exc))}


def _raise_failures(rows: list[dict[str, Any]], errors: list[dict[str, Any]],
                    first: BaseException | None) -> None:
    if errors:
        raise EvaluationFailed(rows, errors) from first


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
MAX_EPISODES = 1_000_000  # evaluate's bound on episodes per call
SEED_LIMIT = 2**32  # seeds are integers in [0, SEED_LIMIT) (NumPy's and JAX's 32-bit seeds)
ROW_KEYS = ("seed", "return", "length", "step_time_median", "step_time_p95", "first_step_time")  # in every row


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def check_seeds(seed: Any, episodes: Any) -> list[int]:
    """The seeds ``seed, seed + 1, …`` of ``episodes`` episodes (Python ints). ValueError unless ``episodes``
    is an integer in [1, MAX_EPISODES] and ``seed`` an integer >= 0 with every seed < SEED_LIMIT (NumPy
    integers are accepted)."""
    if not _is_int(episodes) or not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"episodes must be an integer from 1 to {MAX_EPISODES:_}, got {episodes!r}")
    if seed is None:
        raise ValueError("seed must be an integer >= 0, got None")
    seed = check_seed(seed)
    if seed + episodes > SEED_LIMIT:
        raise ValueError(f"seed + episodes must be at most {SEED_LIMIT} (2**32, the seed limit), got seed {seed} "
                         f"and {episodes} episodes")
    return [int(seed) + i for i in range(int(episodes))]


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def row_problem(row: Any, metrics: Mapping[str, str]) -> str | None:
    """Why ``row`` is not an episode row as ``run_episode`` returns it (None if it is): it must be a dict with
    ``ROW_KEYS`` and the env's episode metrics ``metrics`` (row name -> reduction, see ``reduce_metric``),
    ``seed`` an integer >= 0, ``length`` an integer >= 0, ``return`` a finite number or nan, a ``curve``
    metric a list of numbers and every other value a number (JSON types: a cached row)."""
    if not isinstance(row, dict):
        return f"a row is a {type(row).__name__}, not a dict"
    missing = [key for key in (*ROW_KEYS, *metrics) if key not in row]
    if missing:
        return f"row of seed {row.get('seed')!r} lacks {missing}"
    for key in ("seed", "length"):
        if not _is_int(row[key]) or row[key] < 0:
            return f"{key} {row[key]!r} is not an integer >= 0"
    if not _is_number(row["return"]) or (isinstance(row["return"], float) and math.isinf(row["return"])):
        return f"return {row['return']!r} of seed {row['seed']} is not a finite number or nan"
    for key, value in row.items():
        if metrics.get(key) == "curve":
            if not (isinstance(value, list) and all(_is_number(v) for v in value)):
                return f"{key} of seed {row['seed']} is not a list of numbers"
        elif not _is_number(value):
            return f"{key} {value!r} of seed {row['seed']} is not a number"
    return None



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
        if getattr(env.unwrapped, "wants_planner_samples", False):  # protocols.PlannerSampleSink
            env.unwrapped.take_planner_samples(getattr(agent, "world_samples", None))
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
    "final_finite": lambda v: v[-1] if np.isfinite(v[-1]) else np.nan,
    "any": lambda v: float(np.any(np.asarray(v) > 0))}


def reduce_metric(values: list[float], how: str, dt: float | None = None):
    """Episode reduction of a per-step info value: min, max, mean, sum, final,
    final_finite (the final value, nan where it is not finite: e.g. a time that is inf until an event), any (1.0 if any is > 0),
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
    errors: list[dict[str, Any]] = []
    first: BaseException | None = None
    try:
        env_ = _make_env(env, config)
        agent_ = _make_agent(agent, env_)
        for s in seeds:
            try:
                rows.append(run_episode(agent_, env_, int(s)))
            except Exception as exc:  # noqa: BLE001  (reported per episode, the others go on)
                errors.append(_error_record(s, exc))
                first = first or exc
            if progress is not None:
                progress()
    except KeyboardInterrupt:
        raise EvaluationInterrupted(rows) from None
    _raise_failures(rows, errors, first)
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


def _ray_episode(token: str, spec: tuple[AgentSpec, str, dict | None], seed: int) -> dict[str, Any]:
    """A Ray task: one episode in a Ray worker process. Workers are reused across tasks and evaluate calls,
    so the env and agent are rebuilt when the call (``token``) changes."""
    if _worker.get("token") != token:
        _worker.clear()
        _worker.update(token=token, spec=spec)
    return _worker_episode(seed)


RAY_WAIT_S = 0.5  # longest wait for a finished Ray task before checking again (and seeing Ctrl-C)


def _ray(n_jobs: int | None):
    """Import Ray and connect: to ``$RAY_ADDRESS`` if set, else to a new local Ray with ``n_jobs`` CPUs (all
    cores if None; worker output goes to Ray's log files, not to this terminal). A Ray that this process
    initialised already is used as it is."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError('backend="ray" needs Ray: pip install "cagefree[ray]"') from exc
    if not ray.is_initialized():
        env_vars = {k: os.environ[k] for k in ("XLA_FLAGS", "CAGEFREE_JAX_CACHE") if k in os.environ}
        if os.environ.get("RAY_ADDRESS"):  # the cluster's nodes have their own paths: only the XLA settings
            ray.init(runtime_env={"env_vars": env_vars} if env_vars else None)
        else:  # like spawned processes, local workers import from the driver's sys.path
            env_vars["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
            with warnings.catch_warnings():  # Ray's daemons are fork+exec'd: JAX's fork warning does not apply
                warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
                ray.init(address="local", num_cpus=n_jobs, include_dashboard=False, log_to_driver=False,
                         runtime_env={"env_vars": env_vars})
    return ray


def _evaluate_ray(agent: AgentSpec, env: str, config: dict | None, seeds: list[int], n_jobs: int | None,
                  progress: Callable[[], None] | None) -> list[dict[str, Any]]:
    """One Ray task per episode (``_ray_episode``); rows and errors as in the local backends."""
    ray = _ray(n_jobs)
    task = ray.remote(num_cpus=1)(_ray_episode)
    spec = ray.put((agent, env, config))
    token = uuid.uuid4().hex
    seed_of = {task.remote(token, spec, s): s for s in seeds}
    pending = list(seed_of)
    rows: list[dict[str, Any]] = []
    errors: list[dict[str, Any]] = []
    first: BaseException | None = None
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=RAY_WAIT_S)
            if ready and pending:  # and every other finished one, without waiting
                more, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
                ready += more
            for ref in ready:
                try:
                    rows.append(ray.get(ref))
                except Exception as exc:  # noqa: BLE001  (a task error or a lost worker: this episode only)
                    errors.append(_error_record(seed_of[ref], exc))
                    first = first or exc
                if progress is not None:
                    progress()
    except BaseException as exc:
        if os.environ.get("RAY_ADDRESS"):  # a cluster: drop the queued tasks, interrupt the running ones
            for ref in pending:  # (force=True can crash Ray 2.x)
                ray.cancel(ref)
        else:  # a local Ray: stop it, workers included (cancelling tasks as they finish can abort Ray 2.61)
            ray.shutdown()
        if isinstance(exc, KeyboardInterrupt):
            raise EvaluationInterrupted(rows) from None
        raise
    _raise_failures(rows, errors, first)
    return sorted(rows, key=lambda r: r["seed"])


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel pending episodes and kill the workers without waiting for running ones."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # no public API before Python 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        p.kill()
    for p in processes:
        p.join(timeout=1.0)


def evaluate(agent: AgentSpec, env: str | gym.Env, episodes: int, seed: int = 0, config: dict | None = None,
             n_jobs: int | None = None, progress: bool | str = False, backend: str = "local") -> list[dict[str, Any]]:
    """Run ``episodes`` seeded episodes; one result dict per episode, sorted by seed (see module docstring).

    ``backend="local"``: in this process, or in ``n_jobs`` spawned processes if ``n_jobs`` > 1.
    ``backend="ray"``: one Ray task per episode (optional dependency: ``pip install "cagefree[ray]"``), on the
    cluster at ``$RAY_ADDRESS`` if set, else on a local Ray started with ``n_jobs`` CPUs (default: all cores)
    that stays up for later calls. Same rows and seeds as the local backend.

    ``progress``: show a tqdm bar over finished episodes (a string is used as its label). If episodes raise,
    raises ``EvaluationFailed`` after all ran, with the finished rows and per-episode errors. On Ctrl-C raises
    ``EvaluationInterrupted`` (a ``KeyboardInterrupt``) with the finished rows.
    """
    seeds = check_seeds(seed, episodes)
    episodes = len(seeds)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; use one of {list(BACKENDS)}")
    if (backend == "ray" or (n_jobs or 1) > 1) and (not isinstance(env, str) or hasattr(agent, "act")):
        raise ValueError("n_jobs > 1 and backend='ray' need an env id and an agent name or picklable factory, "
                         "not instances")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        label = progress if isinstance(progress, str) else type(agent).__name__ if hasattr(agent, "act") else str(agent)
        bar = tqdm(total=episodes, desc=label[:40], leave=False)
    try:
        if backend == "ray":
            return _evaluate_ray(agent, env, config, seeds, n_jobs, bar.update if bar else None)
        n_jobs = n_jobs or 1
        if n_jobs <= 1:
            return _run_seeds(agent, env, config, seeds, bar.update if bar else None)
        rows: list[dict[str, Any]] = []
        errors: list[dict[str, Any]] = []
        first: BaseException | None = None
        pool = ProcessPoolExecutor(min(n_jobs, episodes), mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker, initargs=(os.getpid(), agent, env, config))
        try:
            futures = {pool.submit(_worker_episode, s): s for s in seeds}
            for future in as_completed(futures):
                exc = future.exception()
                if exc is None:
                    rows.append(future.result())
                else:  # an episode that raised, or a worker that died (BrokenProcessPool): this episode only
                    errors.append(_error_record(futures[future], exc))
                    first = first or exc
                if bar:
                    bar.update()
        except KeyboardInterrupt:
            _stop(pool)
            raise EvaluationInterrupted(rows) from None
        except BaseException:
            _stop(pool)
            raise
        pool.shutdown()
        _raise_failures(rows, errors, first)
        return sorted(rows, key=lambda r: r["seed"])
    finally:
        if bar:
            bar.close()
