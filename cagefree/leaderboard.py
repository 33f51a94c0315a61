"""Leaderboard: every scenario's planners and shipped RL baselines on held-out seeds, one headline metric each.

    cagefree leaderboard                       # --quick (default): a few short episodes; results/leaderboard/
    cagefree leaderboard --full                # the thesis-size experiments (cached: rerun to resume); docs/
    cagefree leaderboard --scenarios a,b --episodes 5 --out /tmp/board

A scenario takes part when its config (``configs/<scenario>.yaml``, or a YAML path given in ``--scenarios``)
has a ``leaderboard:`` section; this module reads every scenario fact from there::

    leaderboard:
      env_id: <gymnasium id>        # the env every agent runs on (default: the config's env_id)
      env: {key: value}             # env overrides, on top of the config's top-level env
      metric: {key: <episode row key>, title: "<column title>", better: higher | lower, digits: 3}
      also: [{key: <episode row key>, title: "<column title>", digits: 3}]   # more columns, not ranked
      runs:                         # the planners: as an experiment's runs (cagefree.benchmark)
        - {label: "<name>", agent: <registry name>, settings: {}, env: {}, max_episodes: 20}
      quick: {episodes: 2, max_steps: 40}     # --quick; max_steps null: the env's own episode length
      full: {episodes: 30, max_steps: null}   # --full

Agent settings are the config's ``agents:`` defaults with each run's ``settings`` on top. Every shipped RL
baseline of the env id (``cagefree.baselines.available()``: (env id, algo) -> model zip with a JSON sidecar;
no such module, or an empty mapping, means no baselines) joins the runs as ``<ALGO> (RL baseline)``, built
with ``cagefree.agents.make(algo, env)`` (left out with a warning where no agent is registered as ``algo``);
its model and sidecar join the run's cache key. Episodes use the seeds
``HELD_OUT_SEED, HELD_OUT_SEED + 1, ...``, which no training run uses (training seeds are small integers).

Runs go through ``cagefree.benchmark`` (``run_specs``, ``resolve_runs``, ``compute``) and share its cache
(``--cache-dir``, default ``results/leaderboard/cache``): a rerun computes only what changed. Writes
``<out>/leaderboard.md`` (per scenario: agents ranked by the metric's mean ± standard error over episodes,
episodes, real-time factor = median planner step time / env step duration ``dt`` (the median over every
``act`` call but the first, compiling one: a planner that replans every k-th step shows its cheap calls), env
steps a baseline trained for; plus the command and the machine) and ``<out>/leaderboard.png`` (a panel per
scenario), and prints the Markdown.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import os
import platform
import shlex
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cagefree import benchmark, evaluation
from cagefree.config import CONFIG_DIR, load_yaml
from cagefree.jax_setup import threads_argument, use_threads
from cagefree.training import read_sidecar, sidecar_path

HELD_OUT_SEED = 1_000_000  # first evaluation seed: above every training seed
MODES = ("quick", "full")
BETTER = ("higher", "lower")
SECTION_KEYS = ("env_id", "env", "metric", "also", "runs", "quick", "full")
ALSO_KEYS = ("key", "title", "digits")
METRIC_KEYS = ("key", "title", "better", "digits")
MODE_KEYS = ("episodes", "max_steps")
RUN_KEYS = ("label", "agent", "settings", "env", "max_episodes")
BASELINE_SUFFIX = " (RL baseline)"


@dataclasses.dataclass(frozen=True)
class Metric:
    """The headline metric: an episode row key, its column title, which direction is better, digits shown."""

    key: str
    title: str
    better: str
    digits: int = 3


@dataclasses.dataclass(frozen=True)
class Section:
    """A scenario's checked ``leaderboard:`` section (see the module docstring)."""

    scenario: str
    env_id: str
    env: dict[str, Any]
    metric: Metric
    runs: list[dict[str, Any]]
    modes: dict[str, dict[str, Any]]  # mode -> {episodes, max_steps}
    also: tuple[Metric, ...] = ()  # more columns (mean ± s.e.), not ranked: e.g. goal distance beside min distance


@dataclasses.dataclass(frozen=True)
class Entry:
    """One leaderboard row: an agent's episode rows on a scenario."""

    label: str
    baseline: bool
    rows: list[dict[str, Any]]
    dt: float
    timesteps: int | None = None  # env steps a baseline trained for (its sidecar's ``timesteps``)
    seed_returns: tuple[float, ...] = ()  # a baseline's final training evaluation return, one per training seed


@dataclasses.dataclass(frozen=True)
class Board:
    """One scenario's results."""

    section: Section
    entries: list[Entry]
    episodes: int
    max_steps: int | None


def _unknown(given: Mapping[str, Any], allowed: Sequence[str], where: str) -> None:
    extra = sorted(set(given) - set(allowed), key=str)
    if extra:
        raise ValueError(f"{where}: unknown key(s) {extra}; allowed keys are {list(allowed)}")


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValueError(f"{where} must be a mapping, got {value!r}")
    return dict(value)


def _int(value: Any, low: int, high: int, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{where} must be an integer from {low} to {high:_}, got {value!r}")
    return value


def check_section(cfg: Mapping[str, Any], scenario: str, allow_external_modules: bool = False) -> Section:
    """The ``leaderboard:`` section of the config ``cfg`` of ``scenario``, checked: known keys only, a
    registered env id, a metric with a key, a title and ``better`` in ``BETTER``, runs with unique labels and
    registered agents, and both modes; else ValueError naming the scenario and the bad value. The metric key
    is checked against the env's episode rows by ``check_metric`` once the env is built."""
    from cagefree import agents

    where = f"{scenario}: leaderboard"
    section = cfg.get("leaderboard")
    if not isinstance(section, Mapping):
        raise ValueError(f"{scenario}: the config has no `leaderboard:` mapping")
    _unknown(section, SECTION_KEYS, where)
    env_id = benchmark.check_env_id(section.get("env_id") or cfg.get("env_id"), where, allow_external_modules)
    env = {**_mapping(cfg.get("env"), f"{scenario}: env"), **_mapping(section.get("env"), f"{where}.env")}
    metric = _mapping(section.get("metric"), f"{where}.metric")
    _unknown(metric, METRIC_KEYS, f"{where}.metric")
    if not isinstance(metric.get("key"), str) or not metric["key"]:
        raise ValueError(f"{where}.metric needs `key:`, an episode row key, got {metric.get('key')!r}")
    if metric.get("better") not in BETTER:
        raise ValueError(f"{where}.metric.better must be one of {list(BETTER)}, got {metric.get('better')!r}")
    headline = Metric(metric["key"], str(metric.get("title", metric["key"])), metric["better"],
                      _int(metric.get("digits", 3), 0, 12, f"{where}.metric.digits"))
    also = section.get("also") or []
    if not isinstance(also, list):
        raise ValueError(f"{where}.also must be a list of {{key, title, digits}}, got {also!r}")
    columns = []
    for i, column in enumerate(also):
        column = _mapping(column, f"{where}.also[{i}]")
        _unknown(column, ALSO_KEYS, f"{where}.also[{i}]")
        if not isinstance(column.get("key"), str) or not column["key"]:
            raise ValueError(f"{where}.also[{i}] needs `key:`, an episode row key, got {column.get('key')!r}")
        columns.append(Metric(column["key"], str(column.get("title", column["key"])), "",
                              _int(column.get("digits", 3), 0, 12, f"{where}.also[{i}].digits")))
    runs = section.get("runs")
    if not isinstance(runs, list) or not runs:
        raise ValueError(f"{where}.runs must be a non-empty list of {{label, agent, settings}}, got {runs!r}")
    labels: set[str] = set()
    for run in runs:
        if not (isinstance(run, Mapping) and isinstance(run.get("label"), str) and isinstance(run.get("agent"), str)):
            raise ValueError(f"{where}.runs: {run!r} must be a mapping with a `label` and an `agent`")
        _unknown(run, RUN_KEYS, f"{where}.runs[{run['label']!r}]")
        if run["agent"] not in agents.REGISTRY:
            raise ValueError(f"{where}.runs[{run['label']!r}]: unknown agent {run['agent']!r}; registered agents "
                             f"are {sorted(agents.REGISTRY)}")
        if run["label"] in labels or run["label"].endswith(BASELINE_SUFFIX):
            raise ValueError(f"{where}.runs: label {run['label']!r} is used twice or ends with {BASELINE_SUFFIX!r}")
        labels.add(run["label"])
    modes = {}
    for mode in MODES:
        given = _mapping(section.get(mode), f"{where}.{mode}")
        _unknown(given, MODE_KEYS, f"{where}.{mode}")
        if "episodes" not in given:
            raise ValueError(f"{where}.{mode} needs `episodes:`")
        max_steps = given.get("max_steps")
        modes[mode] = {"episodes": _int(given["episodes"], 1, evaluation.MAX_EPISODES, f"{where}.{mode}.episodes"),
                       "max_steps": None if max_steps is None else _int(
                           max_steps, 1, evaluation.MAX_EPISODE_STEPS, f"{where}.{mode}.max_steps")}
    return Section(scenario, env_id, env, headline, [dict(run) for run in runs], modes, tuple(columns))


def check_metric(section: Section, row_keys: Sequence[str]) -> None:
    """ValueError unless the headline metric's key and every ``also`` key are in ``row_keys`` (the env's
    episode row keys)."""
    for what, metric in (("metric", section.metric), *(("also", m) for m in section.also)):
        if metric.key not in row_keys:
            raise ValueError(f"{section.scenario}: leaderboard.{what} key {metric.key!r} is not an episode row "
                             f"key of {section.env_id}; it has {sorted(row_keys)}")


def row_keys(run: benchmark.Run) -> list[str]:
    """The keys every episode row of ``run`` has: the loop's (``evaluation.ROW_KEYS``), ``is_success`` and
    the env's episode metrics that are numbers (not curves)."""
    return [*evaluation.ROW_KEYS, "is_success", *(k for k, how in run.metrics.items() if how != "curve")]


def available_baselines(env_id: str) -> list[tuple[str, Path, dict[str, Any]]]:
    """(algo, model zip, env config it was trained with) of every shipped RL baseline of ``env_id``
    (``cagefree.baselines.shipped``, imported here; none where that module does not exist)."""
    try:
        from cagefree import baselines
    except ImportError:
        return []
    return [(meta["algo"], Path(path), dict(meta.get("env_config") or {}))
            for meta, path in baselines.shipped() if meta["env_id"] == env_id]


def baseline_spec(algo: str, path: Path, env_id: str, env_config: Mapping[str, Any] | None = None
                  ) -> dict[str, Any] | None:
    """The run spec of a shipped baseline: ``agents.make(algo, env, path=path)`` on the section's env with the
    config the policy was trained with on top (a reward convention, an observation option); None (with a
    warning) where no agent is registered as ``algo``."""
    from cagefree import agents

    if algo not in agents.REGISTRY:
        warnings.warn(f"leaving out the shipped {algo} baseline of {env_id} ({path}): no agent is registered as "
                      f"{algo!r} (cagefree.agents.register)", stacklevel=2)
        return None
    variant = "".join(f" {k}={v}" for k, v in sorted((env_config or {}).items()))
    return {"label": algo.upper() + variant + BASELINE_SUFFIX, "agent": algo, "settings": {"path": str(path)},
            "env_id": env_id, "env": dict(env_config or {})}


def scenario_names() -> list[str]:
    """The configs in ``configs/`` with a ``leaderboard:`` section, sorted."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml") if "leaderboard" in (load_yaml(p.stem) or {}))


def plan(scenario: str, mode: str, episodes: int | None = None, max_steps: int | None = None,
         allow_external_modules: bool = False) -> tuple[Section, list[benchmark.Run], dict[str, dict[str, Path]],
                                                        dict[str, tuple[int | None, tuple[float, ...]]], int,
                                                        int | None]:
    """Resolve a scenario's runs: (section, runs (planners, then baselines), run key -> model files of the
    cache key, label -> a baseline's (trained env steps, final training return of each seed), episodes,
    max_steps). ``episodes`` and ``max_steps`` override the mode's."""
    cfg = load_yaml(scenario)
    name = Path(scenario).stem
    section = check_section(cfg, name, allow_external_modules)
    episodes = episodes or section.modes[mode]["episodes"]
    max_steps = max_steps or section.modes[mode]["max_steps"]
    specs, paths = [], []
    for algo, path, env_config in available_baselines(section.env_id):
        spec = baseline_spec(algo, path, section.env_id, env_config)
        if spec is not None:
            specs.append(spec)
            paths.append(path)
    bench_cfg = {"env_id": section.env_id, "env": section.env, "experiments": {"leaderboard": {"runs": section.runs}}}
    runs = benchmark.resolve_runs(benchmark.run_specs(bench_cfg, None, specs, None, allow_external_modules), {},
                                  max_steps, cfg.get("agents"))["leaderboard"]
    check_metric(section, row_keys(runs[0]))
    files, trained = {}, {}
    for spec, path in zip(specs, paths):
        run = next(r for r in runs if r.label == spec["label"])
        sidecar = sidecar_path(path)
        files[run.key] = {"model": path, **({"sidecar": sidecar} if sidecar.exists() else {})}
        meta = read_sidecar(path)
        timesteps = meta.get("timesteps")
        trained[run.label] = (timesteps if isinstance(timesteps, int) and not isinstance(timesteps, bool) else None,
                              final_seed_returns(meta))
    return section, runs, files, trained, episodes, max_steps


def mean_se(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean, standard error (sample std / sqrt(n); nan for n < 2) and n of the finite ``values``."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan, int(v.size)


def real_time_factor(entry: Entry) -> float:
    """Median over episodes of the median planner step time, divided by the env step duration (< 1: faster
    than real time); nan without step times."""
    times = [r["step_time_median"] for r in entry.rows if np.isfinite(r.get("step_time_median", math.nan))]
    return float(np.median(times)) / entry.dt if times and entry.dt > 0 else math.nan


def ranked(board: Board) -> list[Entry]:
    """The entries, best mean of the headline metric first (agents without a finite mean last)."""
    sign = -1.0 if board.section.metric.better == "higher" else 1.0

    def order(entry: Entry) -> tuple[bool, float]:
        mean = mean_se(metric_values(entry, board.section.metric.key))[0]
        return (not math.isfinite(mean), sign * mean if math.isfinite(mean) else 0.0)

    return sorted(board.entries, key=order)


def metric_values(entry: Entry, key: str) -> list[float]:
    """The metric ``key`` of each episode of ``entry`` (nan where missing)."""
    return [float(r.get(key, math.nan)) for r in entry.rows]


def final_seed_returns(meta: Mapping[str, Any]) -> tuple[float, ...]:
    """The last evaluation return of every training seed in a sidecar's learning curve (``curve.returns``:
    one list per seed), () where it has none."""
    curve = meta.get("curve")
    returns = curve.get("returns") if isinstance(curve, Mapping) else None
    try:
        return tuple(float(r[-1]) for r in returns) if returns else ()
    except (TypeError, ValueError, IndexError):
        return ()


def shown_env(env: Mapping[str, Any]) -> dict[str, Any]:
    """``env`` as the table shows it: an absolute path (a data folder) relative to the working directory, so
    the committed table names no machine's folders."""
    return {k: os.path.relpath(v) if isinstance(v, str) and os.path.isabs(v) else v for k, v in env.items()}


def table(board: Board) -> str:
    """One scenario's Markdown section: a ranked table and what was run."""
    s, metric = board.section, board.section.metric
    steps = f"at most {board.max_steps} steps" if board.max_steps else "the env's full length"
    lines = [f"## {s.scenario}\n",
             f"`{s.env_id}`, env `{benchmark.canonical_json(shown_env(s.env))}`; {board.episodes} episodes of {steps} per agent, "
             f"seeds from {HELD_OUT_SEED:,}; {metric.better} is better.\n",
             f"| rank | agent | {metric.title} (mean ± s.e.) | episodes | real-time factor | env steps trained | "
             f"training seeds' final return (mean ± std) |" + "".join(f" {m.title} |" for m in s.also),
             "|---|---|---|---|---|---|---|" + "---|" * len(s.also)]

    def cell(entry: Entry, m: Metric) -> str:
        mean, se, _ = mean_se(metric_values(entry, m.key))
        return "n/a" if not math.isfinite(mean) else f"{mean:.{m.digits}f}" + (
            f" ± {se:.{m.digits}f}" if math.isfinite(se) else "")

    for rank, entry in enumerate(ranked(board), 1):
        rtf = real_time_factor(entry)
        trained = f"{entry.timesteps:,}" if entry.timesteps is not None else ("?" if entry.baseline else "")
        seeds = np.asarray(entry.seed_returns, float)
        over_seeds = f"{seeds.mean():.4g} ± {seeds.std():.2g} ({len(seeds)} seeds)" if len(seeds) else ""
        lines.append(f"| {rank} | {entry.label} | {cell(entry, metric)} | {len(entry.rows)} | "
                     f"{'n/a' if not math.isfinite(rtf) else f'{rtf:.3g}'} | {trained} | {over_seeds} |"
                     + "".join(f" {cell(entry, m)} |" for m in s.also))
    return "\n".join(lines) + "\n"


def machine() -> str:
    """The machine line: processor, cores, Python, JAX, XLA_FLAGS, cagefree version."""
    import jax

    import cagefree

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
            f"{platform.python_version()}, jax {jax.__version__} on {jax.devices()[0].platform}, "
            f"XLA_FLAGS=`{os.environ.get('XLA_FLAGS', '')}`, cagefree {cagefree.__version__}")


def markdown(boards: Sequence[Board], command: str, mode: str) -> str:
    """The whole ``leaderboard.md``."""
    head = ["# Leaderboard\n",
            f"Each scenario's planners and its shipped RL baselines (\"<ALGO>{BASELINE_SUFFIX}\") on held-out seeds, "
            f"`--{mode}` mode, ranked by the headline metric. Real-time factor = median planner step time / env "
            "step duration (< 1: faster than real time); s.e. = standard error of the mean over episodes.\n",
            f"Command: `{command}`\n", f"Machine: {machine()}; {datetime.date.today().isoformat()}.\n"]
    return "\n".join(head + [table(board) for board in boards])


def figure(boards: Sequence[Board], path: Path) -> None:
    """``path`` (PNG): a panel per scenario, the headline metric's mean ± s.e. per agent, baselines in
    another colour and marker."""
    from cagefree.reports import pyplot

    plt = pyplot()
    cols = min(3, len(boards))
    rows = math.ceil(len(boards) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.2 * rows), squeeze=False)
    for ax, board in zip(axes.flat, boards):
        entries = ranked(board)[::-1]  # best at the top
        for y, entry in enumerate(entries):
            mean, se, _ = mean_se(metric_values(entry, board.section.metric.key))
            style = dict(color="tab:red", marker="s") if entry.baseline else dict(color="tab:blue", marker="o")
            ax.errorbar([mean], [y], xerr=[[se if math.isfinite(se) else 0.0]] * 2, capsize=3, linestyle="none",
                        **style)
        ax.set_yticks(range(len(entries)), [e.label for e in entries], fontsize=8)
        ax.set_ylim(-0.6, len(entries) - 0.4)
        ax.set_title(f"{board.section.scenario} ({board.section.metric.better} is better)", fontsize=9)
        ax.set_xlabel(board.section.metric.title, fontsize=8)
        ax.grid(axis="x", alpha=0.3)
    for ax in list(axes.flat)[len(boards):]:
        ax.set_visible(False)
    handles = [plt.Line2D([], [], color="tab:blue", marker="o", linestyle="none", label="planner"),
               plt.Line2D([], [], color="tab:red", marker="s", linestyle="none", label="RL baseline")]
    fig.legend(handles=handles, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path, dpi=110, bbox_inches="tight")  # long agent labels widen the panels
    plt.close(fig)


def run(scenarios: Sequence[str], mode: str = "quick", out: str | Path = "docs",
        cache_dir: str | Path = "results/leaderboard/cache", episodes: int | None = None,
        max_steps: int | None = None, reuse: bool = True, n_jobs: int | None = None, backend: str = "local",
        command: str = "cagefree leaderboard", allow_external_modules: bool = False) -> str:
    """Check every scenario's section and resolve its runs, then compute them (cached) scenario by scenario
    and write ``<out>/leaderboard.md`` and ``.png``; returns the Markdown. Errors in any config raise
    ValueError before anything runs."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    plans = [plan(s, mode, episodes, max_steps, allow_external_modules) for s in scenarios]
    out, cache_dir = Path(out), Path(cache_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache_dir.mkdir(parents=True, exist_ok=True)
    boards = []
    for section, runs, files, trained, n, steps in plans:
        print(f"leaderboard: {section.scenario} ({len(runs)} agents, {n} episodes)", file=sys.stderr, flush=True)
        unique = {r.key: r for r in runs}
        results: dict[str, list[dict[str, Any]]] = {}
        benchmark.compute(unique, results, n, HELD_OUT_SEED, cache_dir, reuse, n_jobs, backend, files)
        boards.append(Board(section, [Entry(r.label, r.label in trained, results[r.key], r.dt,
                                            *trained.get(r.label, (None, ())))
                                      for r in runs], n, steps))
    text = markdown(boards, command, mode)
    (out / "leaderboard.md").write_text(text)
    figure(boards, out / "leaderboard.png")
    return text


def parse_args(argv: list[str] | None) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    parser = argparse.ArgumentParser(prog="cagefree leaderboard", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", dest="mode", action="store_const", const="quick",
                      help="the sections' quick episodes and max_steps (default)")
    size.add_argument("--full", dest="mode", action="store_const", const="full",
                      help="the thesis-size experiments (cached: an interrupted run resumes)")
    parser.set_defaults(mode="quick")
    parser.add_argument("--scenarios", default=None,
                        help="comma-separated config names in configs/ or YAML paths (default: every config "
                             "with a `leaderboard:` section)")
    parser.add_argument("--out", default=None, help="folder for leaderboard.md and leaderboard.png (default: docs "
                        "with --full, the committed table; results/leaderboard with --quick)")
    parser.add_argument("--cache-dir", default="results/leaderboard/cache",
                        help="episode cache shared with reruns (default results/leaderboard/cache)")
    parser.add_argument("--episodes", type=benchmark._int_in(1, evaluation.MAX_EPISODES), default=None,
                        help="episodes per agent (default: the mode's)")
    parser.add_argument("--max-steps", type=benchmark._int_in(1, evaluation.MAX_EPISODE_STEPS), default=None,
                        help="episode length cap (default: the mode's)")
    parser.add_argument("--no-cache", action="store_true", help="recompute runs found in the cache")
    parser.add_argument("--n-jobs", type=benchmark._positive_int, default=None,
                        help="parallel processes per run (default 1); with --backend ray the CPUs of a local Ray")
    parser.add_argument("--backend", choices=evaluation.BACKENDS, default="local",
                        help="as cagefree benchmark's --backend")
    parser.add_argument("--threads", type=threads_argument, default=1,
                        help="XLA and torch threads per process (default 1)")
    parser.add_argument("--allow-external-modules", action="store_true",
                        help="let a config name env modules outside cagefree")
    return parser, parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """``cagefree leaderboard``: see the module docstring. Exit status 0, 1 (episodes failed), 2 (bad
    arguments or config) or 130 (Ctrl-C; finished runs stay cached)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, args = parse_args(argv)
    use_threads(args.threads)  # before JAX and torch start
    scenarios = args.scenarios.split(",") if args.scenarios else scenario_names()
    start = time.perf_counter()
    try:
        args.out = args.out or ("docs" if args.mode == "full" else "results/leaderboard")
        text = run(scenarios, args.mode, args.out, args.cache_dir, args.episodes, args.max_steps, not args.no_cache,
                   args.n_jobs, args.backend, shlex.join(["cagefree", "leaderboard", *argv]),
                   args.allow_external_modules)
    except ValueError as exc:
        parser.error(str(exc))
    except evaluation.EvaluationFailed as exc:
        print(f"{exc}\nfinished runs stay cached in {args.cache_dir}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"interrupted; finished runs stay cached in {args.cache_dir}", file=sys.stderr)
        return 130
    print(text)
    print(f"wrote {args.out}/leaderboard.md and leaderboard.png in {time.perf_counter() - start:.0f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
