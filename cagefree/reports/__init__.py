"""Benchmark reports: Markdown summary tables declared in the config, shared drawing helpers, figure dispatch.

Config keys read here (see ``cagefree.benchmark``):

- ``summary_columns``: a list of ``{key, title, format, digits}`` (``digits`` optional); an experiment's own
  ``columns`` are appended. ``format`` is ``mean_std`` (mean ± std over episodes, 3 digits), ``count`` (sum
  over episodes, an integer) or ``median`` (median over episodes, 4 digits). Titles may use the placeholders
  ``{steps}`` (episode length run), ``{dt}`` (s per step) and ``{final_time}`` (= steps × dt, s). A column no
  run reports is left out; a run that does not report it gets an empty cell.
- ``reports``: the scenario's report module; its ``FIGURES`` maps an experiment's ``figure`` to a function
  ``figure(runs: dict[label, RunResult]) -> matplotlib Figure``. Only modules under ``cagefree.reports`` are
  imported unless the caller allows external modules (``figures(..., allow_external_modules=True)``).
"""
from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cagefree.config import check_module, check_name

Rows = list[dict[str, Any]]
FORMATS = {"mean_std": 3, "count": 0, "median": 4}  # format -> default digits


@dataclass(frozen=True)
class RunResult:
    """One run of an experiment, as tables and figure functions see it."""

    label: str
    agent: str
    settings: dict[str, Any]    # every setting the agent ran with (agents.resolve_settings)
    env_id: str
    env_params: dict[str, Any]  # the env's resolved params (dataclasses.asdict)
    dt: float                   # seconds per env step
    rows: Rows                  # one dict per episode (cagefree.evaluation.run_episode)
    episode: dict[str, Any] | None = None  # the recorded episode, for experiments with record_trajectories


FigureFunction = Callable[[dict[str, RunResult]], Any]


def values(rows: Rows, key: str) -> np.ndarray:
    """The float column ``key`` of ``rows`` (NaN where missing)."""
    return np.array([r.get(key, np.nan) for r in rows], dtype=float)


def mean_std(rows: Rows, key: str, digits: int = 3) -> str:
    """``mean ± std`` of the finite values of ``key`` over episodes, ``n/a`` if there are none."""
    v = values(rows, key)
    v = v[np.isfinite(v)]
    return "n/a" if v.size == 0 else f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"


def episode_steps(runs: Mapping[str, RunResult]) -> tuple[int, float]:
    """The longest episode run (steps) and the first run's seconds per step."""
    steps = max((int(r.get("length", 0)) for run in runs.values() for r in run.rows), default=0)
    return steps, next(iter(runs.values())).dt if runs else 0.0


def describe(runs: Mapping[str, RunResult]) -> str:
    """What was run, e.g. ``2 episodes of 4 steps (0.4 s)``; ranges where runs differ (``30–100 episodes of
    100–200 steps (10–20 s)``)."""
    counts = sorted({len(run.rows) for run in runs.values()}) or [0]
    lengths = sorted({(int(r.get("length", 0)), run.dt) for run in runs.values() for r in run.rows}) or [(0, 0.0)]
    episodes = f"{counts[0]}–{counts[-1]}" if len(counts) > 1 else f"{counts[0]}"
    (lo, dt_lo), (hi, dt_hi) = lengths[0], lengths[-1]
    if lo == hi:
        return f"{episodes} episodes of {hi} steps ({hi * dt_hi:g} s)"
    return f"{episodes} episodes of {lo}–{hi} steps ({lo * dt_lo:g}–{hi * dt_hi:g} s)"


def _cell(rows: Rows, column: Mapping[str, Any]) -> str:
    key, fmt = column["key"], column.get("format", "mean_std")
    digits = int(column.get("digits", FORMATS[fmt]))
    if not any(key in r for r in rows):
        return ""
    if fmt == "count":
        return str(int(np.nansum(values(rows, key))))
    if fmt == "median":
        v = values(rows, key)
        return f"{np.median(v[np.isfinite(v)]):.{digits}f}" if np.isfinite(v).any() else "n/a"
    return mean_std(rows, key, digits)


def check_columns(columns: Any) -> None:
    """ValueError unless ``columns`` is a list of ``{key, title, format, digits}`` (see the module docstring)."""
    if not isinstance(columns, list):
        raise ValueError(f"summary columns must be a list of {{key, title, format, digits}}, got {columns!r}")
    for column in columns:
        if not (isinstance(column, Mapping) and isinstance(column.get("key"), str)):
            raise ValueError(f"summary column {column!r} must be a mapping with a `key` (an episode row key)")
        if column.get("format", "mean_std") not in FORMATS:
            raise ValueError(f"column {column.get('key')!r}: format must be one of {sorted(FORMATS)}, "
                             f"got {column.get('format')!r}")
        digits = column.get("digits", 0)
        if isinstance(digits, bool) or not isinstance(digits, int) or not 0 <= digits <= 12:
            raise ValueError(f"column {column['key']!r}: digits must be an integer from 0 to 12, got {digits!r}")


def summary_table(name: str, runs: Mapping[str, RunResult], columns: list[Mapping[str, Any]]) -> str:
    """One Markdown table: a row per run with the declared ``columns`` (see the module docstring)."""
    check_columns(columns)
    steps, dt = episode_steps(runs)
    context = {"steps": steps, "dt": dt, "final_time": steps * dt}
    shown = [c for c in columns if any(c["key"] in r for run in runs.values() for r in run.rows)]
    head = ["run", "episodes"] + [str(c.get("title", c["key"])).format(**context) for c in shown]
    lines = [f"## {name}\n", f"{describe(runs)} per run.\n", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, run in runs.items():
        cells = [label, str(len(run.rows))] + [_cell(run.rows, c) for c in shown]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def map_axes(ax, title: str, fontsize: int = 8) -> None:
    """Title, equal aspect, x/y labels in metres and the legend of a top-down picture."""
    ax.set_title(title)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", fontsize=fontsize)


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def recorded_panels(runs: Mapping[str, RunResult], width: float, height: float):
    """A figure with one panel per run that has a recorded episode: (fig, [(ax, label, run), ...])."""
    plt = pyplot()
    recorded = {label: run for label, run in runs.items() if run.episode is not None}
    fig, axes = plt.subplots(1, max(1, len(recorded)), figsize=(width * max(1, len(recorded)), height), squeeze=False)
    return fig, [(ax, label, run) for ax, (label, run) in zip(axes[0], recorded.items())]


def curves_and_step_times(runs: Mapping[str, RunResult], curve_key: str, ylabel: str):
    """Two panels: the per-step metric ``curve_key`` (a row's list) against time, mean ± std over episodes,
    and the planner time per update (median bars, p95 marks) against ``tcalc`` where a run's settings have
    one."""
    plt = pyplot()
    fig, (ax, ax_t) = plt.subplots(1, 2, figsize=(11, 4))
    for label, run in runs.items():
        curves = [r[curve_key] for r in run.rows if r.get(curve_key)]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        C = np.array([c[:n] for c in curves])
        t = run.dt * np.arange(1, n + 1)
        m, sd = C.mean(0), C.std(0, ddof=1) if len(C) > 1 else np.zeros(n)
        ax.plot(t, m, label=label)
        ax.fill_between(t, m - sd, m + sd, alpha=0.2)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{ylabel} (mean ± std)")
    ax.legend()
    labels = list(runs)
    ax_t.bar(range(len(labels)), [np.nanmedian(values(runs[k].rows, "step_time_median")) for k in labels],
             color="tab:blue", label="median")
    ax_t.scatter(range(len(labels)), [np.nanmedian(values(runs[k].rows, "step_time_p95")) for k in labels],
                 color="k", marker="_", s=400, label="p95")
    tcalc = next((run.settings["tcalc"] for run in runs.values() if "tcalc" in run.settings), None)
    if tcalc is not None:
        ax_t.axhline(tcalc, color="r", ls="--", label=f"tcalc = {tcalc:g} s")
    ax_t.set_xticks(range(len(labels)), labels, rotation=20)
    ax_t.set_ylabel("planner time per update (s)")
    ax_t.set_yscale("log")
    ax_t.legend()
    return fig


REPORTS_PACKAGE = "cagefree.reports"  # a config's ``reports:`` is a module in here unless external ones are allowed


def figures(module: str, allow_external_modules: bool = False) -> dict[str, FigureFunction]:
    """``FIGURES`` of the report module ``module`` (a config's ``reports:``); ValueError, before importing it,
    if it is outside ``cagefree.reports`` and not ``allow_external_modules``, or if it has no ``FIGURES``."""
    check_module(module, REPORTS_PACKAGE, "reports module", allow_external_modules)
    try:
        imported = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"reports module {module!r} cannot be imported ({exc})") from exc
    found = getattr(imported, "FIGURES", None)
    if not isinstance(found, Mapping):
        raise ValueError(f"reports module {module!r} needs FIGURES, a dict {{figure name: function}}; "
                         f"got {type(found).__name__}")
    return dict(found)


def figure_function(module: str, figure: str, allow_external_modules: bool = False) -> FigureFunction:
    """``FIGURES[figure]`` of the report module ``module`` (e.g. the config's ``reports:``, see ``figures``)."""
    found = figures(module, allow_external_modules)
    if figure not in found:
        raise ValueError(f"{module} has no figure {figure!r}; it has {sorted(found)}")
    return found[figure]


def plot(name: str, fn: FigureFunction, runs: dict[str, RunResult], out: Path) -> list[str]:
    """Draw experiment ``name`` with ``fn`` into ``<out>/<name>.png``; returns the Markdown lines showing it."""
    check_name(name, "experiment name")
    plt = pyplot()
    fig = fn(runs)
    fig.suptitle(f"{name}: {describe(runs)}", fontsize=9, y=1.02)
    path = out / f"{name}.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return [f"![{name}]({path.name})\n"]
