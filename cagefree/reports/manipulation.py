"""Figures of the object-manipulation experiments (thesis §3.4.2, Fig 3.3), keyed by the config's ``figure:``."""
from __future__ import annotations

import numpy as np

from cagefree.models.manipulation import ManipulationParams, plate_outline
from cagefree.reports import FigureFunction, RunResult, curves_and_step_times, map_axes, pyplot

PARAMETERS = ("m (kg)", "J (kg m²)", "rx (m)", "ry (m)", "µ (N s/m)")  # state entries 6..10


def residual_and_time(runs: dict[str, RunResult]):
    """Fig 3.3 middle and right: residual norm vs time (mean ± std) and planner time per update vs tcalc."""
    return curves_and_step_times(runs, "residual_norm_curve", "residual norm")


def single_runs(runs: dict[str, RunResult]):
    """One recorded run per method: the plate's path to the goal (outlines every 2 s), and the estimates of
    (m, J, rx, ry, µ) over the episode with ±2σ bands against the true values."""
    plt = pyplot()
    recorded = {label: run for label, run in runs.items() if run.episode is not None}
    fig, axes = plt.subplots(max(1, len(recorded)), 6, figsize=(22, 3.6 * max(1, len(recorded))), squeeze=False)
    for row, (label, run) in zip(axes, recorded.items()):
        params = ManipulationParams(**run.env_params)
        X = np.asarray(run.episode["states"])
        ax = row[0]
        every = max(1, int(round(2.0 / run.dt)))
        for k in range(0, len(X), every):
            outline = plate_outline(params, *X[k, :3])
            ax.plot(outline[:, 0], outline[:, 1], color="tab:blue", lw=0.6, alpha=0.5,
                    label="plate every 2 s" if k == 0 else None)
        goal = plate_outline(params, *params.goal[:3])
        ax.plot(goal[:, 0], goal[:, 1], color="gray", lw=2, ls="--", label="goal pose")
        ax.plot(X[:, 0], X[:, 1], color="tab:blue", lw=1.5, label="centre of mass")
        map_axes(ax, f"{label}: final residual {run.episode.get('residual_norm_final', np.nan):.2f}", fontsize=7)
        beliefs = [info["belief"] for info in run.episode["env_infos"]]
        t = run.dt * np.arange(1, len(beliefs) + 1)
        mean = np.array([np.asarray(b.mean)[6:] for b in beliefs])
        sd = np.array([np.sqrt(np.maximum(np.diag(np.asarray(b.cov))[6:], 0.0)) for b in beliefs])
        for i, (ax, name) in enumerate(zip(row[1:], PARAMETERS)):
            ax.fill_between(t, mean[:, i] - 2 * sd[:, i], mean[:, i] + 2 * sd[:, i], alpha=0.25, label="±2σ")
            ax.plot(t, mean[:, i], label="estimate")
            ax.plot(t, X[1:, 6 + i], color="k", ls="--", label="true")
            ax.set_title(name)
            ax.set_xlabel("time (s)")
        row[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


FIGURES: dict[str, FigureFunction] = {"fig3_3": residual_and_time, "single_runs": single_runs}
