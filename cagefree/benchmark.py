"""Run a scenario config's experiments: every agent on the same seeds, then CSV, Markdown and PNG figures.

    python -m cagefree.benchmark --config <scenario> --episodes 30 --out results/<scenario>

Writes into ``--out``: ``episodes.csv`` (one row per run and episode), ``summary.md`` (one table per
experiment, columns from ``summary_columns``) and a PNG per experiment that names a ``figure``. Runs that
share agent, resolved settings, env id and resolved env params are computed once; finished runs are cached
in ``<out>/cache`` so that a rerun (e.g. with an added ``--sb3`` model) only computes what is new (an entry
that does not hold the run's episode rows, see ``evaluation.row_problem``, is recomputed with a warning). Ctrl-C
writes what finished to ``episodes.partial.csv`` and ``summary.partial.md`` and exits with code 130. A run
whose episodes raise (``evaluation.EvaluationFailed``, after all its episodes ran) is not cached: the same
partial files, plus ``errors.json`` (seed, error and traceback per failed episode), and exit code 1.

``--backend ray`` runs each episode as a Ray task: on the cluster at ``$RAY_ADDRESS``, else on a local Ray
with ``--n-jobs`` CPUs (default all cores). The driver (this process) writes the cache and the results.

Config schema (``configs/<scenario>.yaml``; the scenario's own keys are examples)::

    env_id: <gymnasium id>                   # default env id; an experiment or a run may set its own
    reports: cagefree.reports.<scenario>     # module with FIGURES: {figure name: function(runs)}
    env: {}                                  # env config of every run
    agents: {planner: {horizon: 20}}         # agent settings (agents.resolve_settings)
    summary_columns:                         # see cagefree.reports
      - {key: return, title: "return ({final_time:g} s)", format: mean_std, digits: 1}
    experiments:
      main:
        figure: main                         # optional: the FIGURES key that draws <out>/main.png
        record_trajectories: true            # rerun one recorded episode per run for the figure
        trajectory_seed: 0                   # its seed (default --seed)
        env_id: <gymnasium id>               # optional
        env: {noise: 0.1}                    # added to the top-level env
        columns: []                          # optional: columns added to summary_columns
        runs:
          - {label: "Planner", agent: planner, settings: {horizon: 10}, env: {}, env_id: <id>,
             max_episodes: 20}                # optional: this run stops at 20 episodes (a slow baseline)

``--env KEY=VALUE`` sets an env config key in every run (e.g. ``data_dir=PATH``). An env that replays files
exposes ``data_fingerprint`` (a hash of their contents), which joins the cache key; an env with settings
outside its params dataclass (e.g. a wrapped third-party env's resolved config) exposes them as the dict
``external_params``, which joins its ``env_params``.

The config is checked before anything runs (``check_config``, then ``check_env_id`` per run): experiment
names must be file names (letters, digits, ``_ . -``), every ``figure`` must be in the reports module's
``FIGURES``, and every env id must be registered. A config imports modules only inside cagefree (``reports:``
under ``cagefree.reports``, an env id's ``module:`` prefix under ``cagefree``) unless ``--allow-external-modules``
is given. ``--warmup`` first builds each run's env and agent and makes one ``act`` (the compilation, timed
per run on stderr), so that JAX's persistent compilation cache is filled before the episodes.

``--sb3 LABEL=PATH[@ENV_ID]`` adds a trained model to every selected experiment with a run on its env id,
read from the sidecar ``<model>.json`` written by ``cagefree.training.train`` unless ``@ENV_ID`` is given.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import importlib
import json
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Iterable, Mapping
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml

import cagefree
from cagefree import evaluation, reports
from cagefree.config import check_module, check_name, load_yaml
from cagefree.jax_setup import threads_argument, use_threads
from cagefree.training import read_sidecar, sidecar_path, verify_model

Rows = list[dict[str, Any]]


@dataclasses.dataclass(frozen=True)
class Run:
    """One run of an experiment, resolved: everything that determines its result."""

    label: str
    agent: str
    settings: dict[str, Any]    # every setting the agent runs with
    env_id: str
    env: dict[str, Any]         # env config given to gym.make
    env_params: dict[str, Any]  # the env's resolved params
    dt: float                   # seconds per env step
    max_episodes: int | None = None  # the run's cap on --episodes (a slow baseline)
    data: str | None = None     # the env's ``data_fingerprint`` (e.g. sha256 of the files it replays)
    metrics: dict[str, str] = dataclasses.field(default_factory=dict)  # the env's episode metrics: name -> reduction

    @property
    def key(self) -> str:
        """Identity of the computation: runs with equal keys are computed once."""
        return canonical_json({"agent": self.agent, "settings": self.settings, "env_id": self.env_id,
                               "env_params": self.env_params, "max_episodes": self.max_episodes, "data": self.data})


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def _int_in(low: int, high: int | None = None):
    """An argparse type: an integer in [low, high] (high None: no upper bound)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be an integer from {low} to {high:_}, got {text}"
                                             if high is not None else f"must be an integer >= {low}, got {text}")
        return value

    parse.__name__ = "integer"
    return parse


_positive_int = _int_in(1)


def parse_args(argv: list[str] | None) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    parser = argparse.ArgumentParser(prog="benchmark", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True, help="YAML path or name in configs/ (a scenario)")
    parser.add_argument("--episodes", type=_int_in(1, evaluation.MAX_EPISODES), default=30)
    parser.add_argument("--seed", type=_int_in(0, evaluation.SEED_LIMIT - 1), default=0,
                        help="first seed (episodes use seed, seed+1, ...)")
    parser.add_argument("--out", default=None, help="output folder (default results/<config name>)")
    parser.add_argument("--experiments", default=None, help="comma-separated subset of the config's experiments")
    parser.add_argument("--n-jobs", type=_positive_int, default=None,
                        help="parallel processes per run (default 1); with --backend ray: the CPUs of a local Ray "
                             "(default all cores; ignored on a cluster at $RAY_ADDRESS)")
    parser.add_argument("--backend", choices=evaluation.BACKENDS, default="local",
                        help="local: this process or --n-jobs spawned processes; ray: one Ray task per episode "
                             '(pip install "cagefree[ray]"), on the cluster at $RAY_ADDRESS if set')
    parser.add_argument("--max-steps", type=_int_in(1, evaluation.MAX_EPISODE_STEPS), default=None,
                        help="override the episode length (quick runs)")
    parser.add_argument("--set", action="append", default=[], metavar="AGENT.KEY=VALUE",
                        help="override an agent setting in every run of that agent (VALUE is YAML), "
                             "e.g. rat_ilqr.cem_iterations=2")
    parser.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                        help="set an env config key in every run (VALUE is YAML), e.g. data_dir=/path/to/eth_ucy")
    parser.add_argument("--no-cache", action="store_true", help="recompute runs found in <out>/cache")
    parser.add_argument("--sb3", action="append", default=[], metavar="LABEL=PATH[@ENV_ID]",
                        help="add a trained SB3 model to the experiments on its env id, e.g. 'SB3 PPO=models/ppo.zip'")
    parser.add_argument("--threads", type=threads_argument, default=1,
                        help="XLA and torch threads per process (default 1: fastest for these small problems; "
                             "set XLA_FLAGS / OMP_NUM_THREADS yourself to override)")
    parser.add_argument("--warmup", action="store_true",
                        help="first build each run's env and agent and make one act() (compiles it, filling JAX's "
                             "persistent compilation cache); prints the time per run")
    parser.add_argument("--allow-external-modules", action="store_true",
                        help="let the config import modules outside cagefree (its `reports:` and `module:` env ids)")
    return parser, parser.parse_args(argv)


def _assignment(item: str, flag: str, form: str) -> tuple[str, Any]:
    """``"KEY=VALUE"`` -> (KEY, VALUE parsed as a YAML scalar); ValueError naming ``flag`` and ``form``."""
    key, sep, value = item.partition("=")
    if not (sep and key):
        raise ValueError(f"{flag} expects {form}, got {item!r}")
    try:
        return key, yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise ValueError(f"{flag} {item!r}: the value is not YAML ({exc})") from exc


def parse_env_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``["data_dir=/data", ...]`` -> ``{"data_dir": "/data"}`` (values are YAML scalars)."""
    return dict(_assignment(item, "--env", "KEY=VALUE") for item in items)


def parse_overrides(items: Iterable[str]) -> dict[str, dict[str, Any]]:
    """``["rat_ilqr.cem_iterations=2", ...]`` -> ``{"rat_ilqr": {"cem_iterations": 2}}`` (values are YAML scalars)."""
    overrides: dict[str, dict[str, Any]] = {}
    for item in items:
        agent, _, setting = item.partition("=")[0].partition(".")
        if not (agent and setting):
            raise ValueError(f"--set expects AGENT.KEY=VALUE, got {item!r}")
        overrides.setdefault(agent, {})[setting] = _assignment(item, "--set", "AGENT.KEY=VALUE")[1]
    return overrides


def parse_sb3(items: Iterable[str]) -> list[dict[str, Any]]:
    """``LABEL=PATH[@ENV_ID]`` -> run specs ``{label, agent: sb3, settings: {path[, algo]}, env_id}``."""
    specs = []
    for item in items:
        label, _, rest = item.rpartition("=")
        path, _, env_id = rest.rpartition("@") if "@" in rest else (rest, "", "")
        verify_model(path)  # exists, is an SB3 zip, matches its sidecar's sha256: before any work
        meta = read_sidecar(path)
        env_id = env_id or meta.get("env_id", "")
        if not env_id:
            raise ValueError(f"--sb3 {item!r}: no {sidecar_path(path)} (written by cagefree.training.train) to "
                             "tell the env id the model was trained on; give it as LABEL=PATH@ENV_ID")
        settings = {"path": path, **({"algo": meta["algo"]} if "algo" in meta else {})}
        specs.append({"label": label or "SB3", "agent": "sb3", "settings": settings, "env_id": env_id})
    return specs


ENV_PACKAGE = "cagefree"  # the package whose modules an env id's ``module:`` prefix may name


def _env_module(env_id: str, where: str, allow_external_modules: bool) -> str:
    """The ``module`` of an env id ``module:Id`` ('' if none), checked to be in ``cagefree`` unless allowed."""
    module, sep, _ = env_id.partition(":")
    return check_module(module, ENV_PACKAGE, f"{where}: the module of env_id {env_id!r}",
                        allow_external_modules) if sep else ""


def check_env_id(env_id: Any, where: str, allow_external_modules: bool = False) -> str:
    """``env_id`` if gymnasium knows it (after importing its ``module:`` prefix, which must be in cagefree
    unless ``allow_external_modules``); else ValueError naming ``where`` and listing cagefree's ids."""
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"{where} has no env_id (give `env_id:` in the config, the experiment or the run)")
    module = _env_module(env_id, where, allow_external_modules)
    if module:
        try:
            importlib.import_module(module)  # what gym.make does with a ``module:`` prefix
        except ImportError as exc:
            raise ValueError(f"{where}: env_id {env_id!r} names module {module!r}, which cannot be imported "
                             f"({exc})") from exc
    if env_id.partition(":")[2 if module else 0] not in gym.registry:
        raise ValueError(f"{where}: unknown env_id {env_id!r}; cagefree registers "
                         f"{sorted({**cagefree.ENV_IDS, **cagefree.BELIEF_IDS})}")
    return env_id


def check_config(cfg: dict[str, Any], allow_external_modules: bool = False) -> dict[str, Any]:
    """``cfg`` (a benchmark config, see the module docstring) if it is well formed: experiment names that can
    be file names, runs with a label and an agent, module references (``reports:``, ``module:`` env ids)
    inside cagefree unless ``allow_external_modules``, every ``figure`` in the reports module's ``FIGURES``,
    valid summary columns and trajectory seeds; else ValueError naming the key. Imports only the reports
    module (env ids are checked against the registry by ``run_specs``)."""
    exps = cfg.get("experiments")
    if not isinstance(exps, Mapping) or not exps:
        raise ValueError("the config needs `experiments:`, a mapping {experiment name: {runs: [...]}}")
    module = cfg.get("reports")
    figures = reports.figures(module, allow_external_modules) if module is not None else {}
    reports.check_columns(list(cfg.get("summary_columns") or []))
    if isinstance(cfg.get("env_id"), str):
        _env_module(cfg["env_id"], "the config", allow_external_modules)
    for name, exp in exps.items():
        check_name(name, "experiment name")
        if not isinstance(exp, Mapping) or not isinstance(exp.get("runs"), list) or not exp["runs"]:
            raise ValueError(f"experiment {name!r} needs `runs:`, a non-empty list of {{label, agent, ...}}")
        reports.check_columns(list(exp.get("columns") or []))
        if "trajectory_seed" in exp:
            try:
                evaluation.check_seeds(exp["trajectory_seed"], 1)
            except ValueError as exc:
                raise ValueError(f"experiment {name!r}: trajectory_seed: {exc}") from None
        for run in exp["runs"]:
            if not (isinstance(run, Mapping) and all(isinstance(run.get(k), str) for k in ("label", "agent"))):
                raise ValueError(f"experiment {name!r}: run {run!r} must be a mapping with a `label` and an `agent`")
        for env_id in [exp.get("env_id"), *(run.get("env_id") for run in exp["runs"])]:
            if isinstance(env_id, str):
                _env_module(env_id, f"experiment {name!r}", allow_external_modules)
        figure = exp.get("figure")
        if figure is not None:
            if module is None:
                raise ValueError(f"experiment {name!r} names figure {figure!r} but the config has no `reports:`")
            if figure not in figures:
                raise ValueError(f"experiment {name!r}: figure {figure!r} is not in {module}.FIGURES; "
                                 f"it has {sorted(figures)}")
    return cfg


def load_config(name_or_path: str | Path, allow_external_modules: bool = False) -> dict[str, Any]:
    """A benchmark config by path or by name in ``configs/`` (``load_yaml``), checked by ``check_config``."""
    return check_config(load_yaml(name_or_path), allow_external_modules)


def run_specs(cfg: dict[str, Any], names: list[str] | None, sb3: list[dict[str, Any]],
              env_overrides: dict[str, Any] | None = None, allow_external_modules: bool = False) -> dict[str, Rows]:
    """Experiment name -> its runs ``{label, agent, settings, env_id, env, max_episodes}`` (env ids and env
    configs merged from config, experiment, run and ``env_overrides``); each SB3 spec joins every experiment
    with a run on its env id. Every env id is checked (``check_env_id``) before any env is built."""
    all_exps = cfg.get("experiments") or {}
    names = names or list(all_exps)
    unknown = [n for n in names if n not in all_exps]
    if unknown:
        raise ValueError(f"unknown experiment(s) {unknown}; the config has {sorted(all_exps)}")
    out: dict[str, Rows] = {}
    for name in names:
        exp = all_exps[name]
        env = {**(cfg.get("env") or {}), **(exp.get("env") or {})}
        runs = [{"label": run["label"], "agent": run["agent"], "settings": dict(run.get("settings") or {}),
                 "env_id": run.get("env_id") or exp.get("env_id") or cfg.get("env_id"),
                 "env": {**env, **(run.get("env") or {}), **(env_overrides or {})},
                 "max_episodes": _max_episodes(run)} for run in exp["runs"]]
        ids = {run["env_id"] for run in runs}
        out[name] = runs + [{**spec, "env": {**env, **(spec.get("env") or {}), **(env_overrides or {})}}
                            for spec in sb3 if spec["env_id"] in ids]
        for run in out[name]:
            check_env_id(run["env_id"], f"experiment {name!r}, run {run['label']!r}", allow_external_modules)
    ids = {run["env_id"] for runs in out.values() for run in runs}
    for spec in sb3:
        if spec["env_id"] not in ids:
            raise ValueError(f"--sb3 {spec['label']!r} was trained on {spec['env_id']}; no selected experiment "
                             f"runs it (they run {sorted(ids)})")
    return out


def _max_episodes(run: dict[str, Any]) -> int | None:
    value = run.get("max_episodes")
    if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                              or not 1 <= value <= evaluation.MAX_EPISODES):
        raise ValueError(f"run {run.get('label')!r}: max_episodes must be an integer from 1 to "
                         f"{evaluation.MAX_EPISODES:_}, got {value!r}")
    return value


def resolve_runs(specs: dict[str, Rows], overrides: dict[str, dict[str, Any]], max_steps: int | None,
                 agent_configs: dict[str, Any] | None) -> dict[str, list[Run]]:
    """Build each run's env to resolve its settings (``agents.resolve_settings``) and env params."""
    from cagefree import agents

    used = sorted({run["agent"] for runs in specs.values() for run in runs})
    unknown = sorted(set(overrides) - set(used))
    if unknown:
        raise ValueError(f"--set names agent(s) {unknown} that no selected run uses; the runs use {used}")
    envs: dict[str, gym.Env] = {}  # one env per (id, config): building one can be slow
    out: dict[str, list[Run]] = {}
    for name, runs in specs.items():
        out[name] = []
        for spec in runs:
            config = {**spec["env"], **({"max_steps": max_steps} if max_steps is not None else {})}
            env_key = canonical_json([spec["env_id"], config])
            if env_key not in envs:
                envs[env_key] = gym.make(spec["env_id"], config=config)
            env = envs[env_key]
            metrics = {name: how for name, (_, how) in dict(getattr(env.unwrapped, "episode_metrics", {})).items()}
            given = {**spec["settings"], **overrides.get(spec["agent"], {})}
            settings = agents.resolve_settings(spec["agent"], env, given, agent_configs=agent_configs)
            out[name].append(Run(spec["label"], spec["agent"], settings, spec["env_id"], config,
                                 {**dataclasses.asdict(env.unwrapped.params),
                                  **getattr(env.unwrapped, "external_params", {})}, float(env.unwrapped.dt),
                                 spec.get("max_episodes"), getattr(env.unwrapped, "data_fingerprint", None),
                                 metrics))
    for env in envs.values():
        env.close()
    return out


def file_sha256(path: str | Path) -> str:
    """sha256 of a model file (``path`` or ``path.zip``)."""
    path = Path(path)
    path = path if path.exists() else path.with_suffix(".zip")
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cache_key(run: Run, seeds: list[int], extra_files: Mapping[str, str | Path] | None = None) -> str:
    """sha256 of everything that changes a run's result (files an agent loads by ``path`` by content, and
    ``extra_files``: name -> a file the agent reads that its settings do not name, e.g. a registered agent's
    model)."""
    files = {name: file_sha256(path) for name, path in (extra_files or {}).items()}
    if "path" in run.settings:  # the model and its sidecar (observation normalisation, see cagefree.training)
        files["path"] = file_sha256(run.settings["path"])
        if sidecar_path(run.settings["path"]).exists():
            files["sidecar"] = file_sha256(sidecar_path(run.settings["path"]))
    payload = {"run": json.loads(run.key), "seeds": seeds, "files": files, "version": cagefree.__version__}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()


def rows_problem(rows: Any, seeds: list[int], metrics: Mapping[str, str]) -> str | None:
    """Why ``rows`` (read back from JSON) are not a run's episode rows with ``seeds``, or None: each row as
    ``evaluation.row_problem`` checks it with the env's episode ``metrics`` (name -> reduction)."""
    if not isinstance(rows, list):
        return f"a {type(rows).__name__}, not a list of rows"
    for row in rows:
        problem = evaluation.row_problem(row, metrics)
        if problem:
            return problem
    if [row["seed"] for row in rows] != seeds:
        return f"the rows' seeds are not the {len(seeds)} seeds from {seeds[0]}"
    return None


def read_cache(path: Path, seeds: list[int], metrics: Mapping[str, str] | None = None) -> Rows | None:
    """The cached rows at ``path``, or None if absent or invalid (then with a warning; see ``rows_problem``)."""
    if not path.exists():
        return None
    try:
        rows = json.loads(path.read_text())
        problem = rows_problem(rows, seeds, metrics or {})
    except (OSError, ValueError) as exc:
        problem = str(exc)
    if problem is None:
        return rows
    warnings.warn(f"ignoring invalid cache entry {path} ({problem}); recomputing", stacklevel=2)
    return None


def write_cache(path: Path, rows: Rows) -> None:
    """Write atomically: a temp file in the same folder, then ``os.replace``."""
    with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as f:
        json.dump(rows, f)
    os.replace(f.name, path)


def compute(unique: dict[str, Run], results: dict[str, Rows], episodes: int, seed: int, cache_dir: Path,
            reuse: bool = True, n_jobs: int | None = None, backend: str = "local",
            extra_files: Mapping[str, Mapping[str, str | Path]] | None = None) -> None:
    """Fill ``results`` (run key -> rows) run by run, from ``cache_dir`` where valid (and ``reuse``); every
    finished run is cached. ``extra_files``: run key -> files that join its cache key (``cache_key``)."""
    from tqdm.auto import tqdm

    for key, run in tqdm(unique.items(), desc="runs", file=sys.stderr):
        n = min(episodes, run.max_episodes or episodes)
        seeds = [seed + i for i in range(n)]
        path = cache_dir / f"{cache_key(run, seeds, (extra_files or {}).get(key))}.json"
        rows = read_cache(path, seeds, run.metrics) if reuse else None
        if rows is None:
            factory = partial(_build_agent, run.agent, run.settings)
            rows = evaluation.evaluate(factory, run.env_id, n, seed=seed, config=run.env, n_jobs=n_jobs,
                                       progress=run.label, backend=backend)
            write_cache(path, rows)
        results[key] = rows


def _build_agent(name: str, settings: dict[str, Any], env: gym.Env):
    """``agents.build`` with the run's resolved settings (a module-level function: picklable for workers)."""
    from cagefree import agents

    return agents.build(name, env, settings)


def write_csv(path: Path, rows: Rows) -> None:
    fields = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("label", "agent", "seed"), k))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def csv_rows(run: Run, rows: Rows) -> Rows:
    """Scalar episode results with the run's identity (curves stay in the cache JSON)."""
    return [{"label": run.label, "agent": run.agent, "settings": json.dumps(run.settings), "env_id": run.env_id,
             "env": json.dumps(run.env), **{k: v for k, v in r.items() if not isinstance(v, list)}} for r in rows]


def record_episodes(runs: list[Run], seed: int) -> dict[str, dict[str, Any]]:
    """Label -> one recorded episode (``run_episode(record=True)``) per run."""
    from cagefree import agents

    episodes = {}
    for run in runs:
        env = gym.make(run.env_id, config=run.env)
        episodes[run.label] = evaluation.run_episode(agents.build(run.agent, env, run.settings), env, seed, record=True)
        env.close()
    return episodes


def warmup(unique: dict[str, Run], seed: int) -> list[tuple[str, float]]:
    """Build each run's env and agent in this process and make one ``act`` on the observation of a reset with
    ``seed``: the agent compiles (filling JAX's persistent compilation cache where one is set) before any
    episode runs. Returns (label, seconds) per run, also printed to stderr."""
    from cagefree import agents

    times = []
    for run in unique.values():
        start = time.perf_counter()
        env = gym.make(run.env_id, config=run.env)
        try:
            agent = agents.build(run.agent, env, run.settings)
            obs, info = env.reset(seed=seed)
            agent.reset(seed=seed)
            agent.act(obs, info)
        finally:
            env.close()
        times.append((run.label, time.perf_counter() - start))
        print(f"warmup {run.label}: {times[-1][1]:.2f} s (env, agent and one act)", file=sys.stderr)
    return times


def report(cfg: dict[str, Any], exps: dict[str, list[Run]], results: dict[str, Rows], out: Path, seed: int,
           allow_external_modules: bool = False) -> str:
    """Summary tables and figures of every experiment; returns the Markdown sections."""
    sections = []
    for name, runs in exps.items():
        exp = cfg["experiments"][name]
        episodes = (record_episodes(runs, int(exp.get("trajectory_seed", seed)))
                    if exp.get("record_trajectories") else {})
        by_label = {run.label: reports.RunResult(run.label, run.agent, run.settings, run.env_id, run.env_params,
                                                 run.dt, results[run.key], episodes.get(run.label)) for run in runs}
        columns = list(cfg.get("summary_columns") or []) + list(exp.get("columns") or [])
        sections.append(reports.summary_table(name, by_label, columns))
        if exp.get("figure"):
            if not cfg.get("reports"):
                raise ValueError(f"experiment {name!r} names figure {exp['figure']!r} but the config has no `reports:`")
            fn = reports.figure_function(cfg["reports"], exp["figure"], allow_external_modules)
            sections.extend(reports.plot(name, fn, by_label, out))
    return "\n".join(sections)


def write_partial(out: Path, unique: dict[str, Run], results: dict[str, Rows], exc: BaseException,
                  what: str = "Interrupted") -> None:
    """After Ctrl-C or a failed run: the finished runs and the stopped run's finished episodes (``exc.rows``)."""
    rows = [r for key, run_rows in results.items() for r in csv_rows(unique[key], run_rows)]
    pending = [run for key, run in unique.items() if key not in results]
    partial_rows = getattr(exc, "rows", []) if pending else []
    if partial_rows:
        rows += csv_rows(pending[0], partial_rows)
    write_csv(out / "episodes.partial.csv", rows)
    (out / "summary.partial.md").write_text(
        f"{what}: {len(results)} of {len(unique)} runs finished (cached in `cache/`), plus "
        f"{len(partial_rows)} episodes of the next; rerun the same command to resume.\n")


def check_out_dir(out: Path) -> Path:
    """``out`` if it is a folder or can be made one (its nearest existing ancestor is a folder), else
    ValueError."""
    for path in (out, *out.parents):
        if path.exists():
            if not path.is_dir():
                raise ValueError(f"--out {str(out)!r}: {str(path)!r} is a file, not a folder")
            return out
    return out


def main(argv: list[str] | None = None) -> int:
    parser, args = parse_args(argv)
    use_threads(args.threads)  # before JAX and torch start (README: one thread is fastest for these small problems)
    external = args.allow_external_modules
    try:
        evaluation.check_seeds(args.seed, args.episodes)
        name = Path(args.config).stem
        out = check_out_dir(Path(args.out) if args.out else Path("results") / check_name(name, "config name (--out)"))
        cfg = load_config(args.config, external)
        specs = run_specs(cfg, args.experiments.split(",") if args.experiments else None, parse_sb3(args.sb3),
                          parse_env_overrides(args.env), external)
        exps = resolve_runs(specs, parse_overrides(args.set), args.max_steps, cfg.get("agents"))
        (out / "cache").mkdir(parents=True, exist_ok=True)
    except (ValueError, OSError) as exc:
        parser.error(str(exc))
    unique: dict[str, Run] = {}
    for run in (run for runs in exps.values() for run in runs):
        unique.setdefault(run.key, run)  # a shared run is listed under its first label
    results: dict[str, Rows] = {}
    try:
        if args.warmup:
            warmup(unique, args.seed)
        compute(unique, results, args.episodes, args.seed, out / "cache", not args.no_cache, args.n_jobs,
                args.backend)
        summary = (f"# Benchmark `{name}`: {args.episodes} episodes per run, seeds {args.seed}.."
                   f"{args.seed + args.episodes - 1}\n\n" + report(cfg, exps, results, out, args.seed, external))
    except KeyboardInterrupt as exc:
        write_partial(out, unique, results, exc)
        print(f"interrupted: wrote {out}/episodes.partial.csv; finished runs stay cached", file=sys.stderr)
        return 130
    except evaluation.EvaluationFailed as exc:
        write_partial(out, unique, results, exc, what="Failed")
        (out / "errors.json").write_text(json.dumps(exc.errors, indent=1))
        print(f"{exc}\nwrote {out}/errors.json and episodes.partial.csv; finished runs stay cached", file=sys.stderr)
        return 1
    write_csv(out / "episodes.csv", [r for key, run in unique.items() for r in csv_rows(run, results[key])])
    (out / "summary.md").write_text(summary)
    print(summary)
    print(f"wrote {out}/episodes.csv, summary.md and PNG figures", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
