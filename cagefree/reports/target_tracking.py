"""Figures of the range-only tracking experiments (thesis chapter 3), keyed by the config's ``figure:``."""
from __future__ import annotations

import numpy as np

from cagefree.geometry import CHI2_2DOF_99, covariance_ellipse
from cagefree.reports import FigureFunction, RunResult, curves_and_step_times, map_axes, recorded_panels


def entropy_and_time(runs: dict[str, RunResult]):
    """Fig 3.1 middle and right: worst entropy vs time (mean ± std) and planner time per update vs tcalc."""
    return curves_and_step_times(runs, "worst_entropy_curve", "worst entropy")


def paths(runs: dict[str, RunResult]):
    """Fig 3.2: robot path, target paths and the 99% error ellipses of the final belief, one run per method."""
    fig, panels = recorded_panels(runs, 5, 5)
    for ax, label, run in panels:
        ep = run.episode
        X = np.asarray(ep["states"])
        targets = X[:, 2:].reshape(len(X), -1, 2)  # state = (robot x, y, target 1 x, y, ...)
        for i in range(targets.shape[1]):
            ax.plot(targets[:, i, 0], targets[:, i, 1], color="tab:red", lw=0.6, label="targets" if i == 0 else None)
        ax.plot(X[:, 0], X[:, 1], color="tab:blue", lw=1.2, label="robot")
        belief = ep["final_info"].get("belief")
        if belief is not None:
            for i, (mean, cov) in enumerate(zip(np.asarray(belief.mean), np.asarray(belief.cov))):
                pts = covariance_ellipse(mean, cov, CHI2_2DOF_99)
                ax.plot(pts[:, 0], pts[:, 1], color="tab:green", lw=0.8, label="99% ellipses" if i == 0 else None)
        map_axes(ax, f"{label}: final worst entropy {ep.get('worst_entropy_final', np.nan):.2f}")
    return fig


FIGURES: dict[str, FigureFunction] = {"fig3_1": entropy_and_time, "fig3_2": paths}
