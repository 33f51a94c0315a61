"""Figures of the range-only tracking experiments (thesis chapter 3), keyed by the config's ``figure:``."""
from __future__ import annotations

import numpy as np

from cagefree.reports import FigureFunction, RunResult, covariance_ellipse, pyplot, values

CHI2_99 = -2.0 * np.log(1.0 - 0.99)  # 99% quantile of the chi-square distribution with 2 degrees of freedom


def entropy_and_time(runs: dict[str, RunResult]):
    """Fig 3.1 middle and right: worst entropy vs time (mean ± std) and planner time per update vs tcalc."""
    plt = pyplot()
    fig, (ax, ax_t) = plt.subplots(1, 2, figsize=(11, 4))
    for label, run in runs.items():
        curves = [r["worst_entropy_curve"] for r in run.rows if r.get("worst_entropy_curve")]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        C = np.array([c[:n] for c in curves])
        t = run.env_params["dto"] * np.arange(1, n + 1)
        m, sd = C.mean(0), C.std(0, ddof=1) if len(C) > 1 else np.zeros(n)
        ax.plot(t, m, label=label)
        ax.fill_between(t, m - sd, m + sd, alpha=0.2)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("worst entropy")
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


def paths(runs: dict[str, RunResult]):
    """Fig 3.2: robot path, target paths and the 99% error ellipses of the final belief, one run per method."""
    plt = pyplot()
    recorded = {label: run for label, run in runs.items() if run.episode is not None}
    k = max(1, len(recorded))
    fig, axes = plt.subplots(1, k, figsize=(5 * k, 5), squeeze=False)
    for ax, (label, run) in zip(axes[0], recorded.items()):
        ep = run.episode
        X = np.asarray(ep["states"])
        targets = X[:, 2:].reshape(len(X), -1, 2)  # state = (robot x, y, target 1 x, y, ...)
        for i in range(targets.shape[1]):
            ax.plot(targets[:, i, 0], targets[:, i, 1], color="tab:red", lw=0.6, label="targets" if i == 0 else None)
        ax.plot(X[:, 0], X[:, 1], color="tab:blue", lw=1.2, label="robot")
        belief = ep["final_info"].get("belief")
        if belief is not None:
            for i, (mean, cov) in enumerate(zip(np.asarray(belief.mean), np.asarray(belief.cov))):
                pts = covariance_ellipse(mean, cov, CHI2_99)
                ax.plot(pts[:, 0], pts[:, 1], color="tab:green", lw=0.8, label="99% ellipses" if i == 0 else None)
        ax.set_title(f"{label}: final worst entropy {ep.get('worst_entropy_final', np.nan):.2f}")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="upper left", fontsize=8)
    return fig


FIGURES: dict[str, FigureFunction] = {"fig3_1": entropy_and_time, "fig3_2": paths}
