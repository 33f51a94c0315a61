"""Figures of the pedestrian-crossing experiments (thesis chapter 5), keyed by the config's ``figure:``."""
from __future__ import annotations

import numpy as np

from cagefree.models import pedestrian_crossing as pc
from cagefree.reports import FigureFunction, RunResult, map_axes, pyplot, recorded_panels, values

ROBOT, PEDESTRIAN = slice(0, 2), slice(4, 6)  # position entries of the joint state (rx, ry, v, heading, px, py)


def min_separation_histograms(runs: dict[str, RunResult]):
    """Table 5.1 / Fig 5.3: histograms of the minimum separation per method (negative = collision)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(runs), figsize=(4 * len(runs), 3), sharex=True, sharey=True, squeeze=False)
    seps = [values(run.rows, "min_separation") for run in runs.values()]
    finite = np.concatenate([v[np.isfinite(v)] for v in seps] + [np.zeros(1)])
    bins = np.linspace(min(finite.min(), -0.1), finite.max() + 1e-6, 16)
    for ax, label, v in zip(axes[0], runs, seps):
        ax.hist(v, bins=bins, color="tab:blue", edgecolor="k")
        ax.axvline(0.0, color="r", ls="--")
        ax.set_title(f"{label}: {int(np.sum(v < 0))} collisions")
        ax.set_xlabel("min separation (m)")
    axes[0, 0].set_ylabel("episodes")
    return fig


def theta_ratio(runs: dict[str, RunResult]):
    """Fig 5.4: time-averaged θ*/θ_max (mean ± std over episodes) against the runs' KL bound d."""
    plt = pyplot()
    bounded = [run for run in runs.values() if run.settings.get("kl_bound") is not None]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ratios = [values(run.rows, "theta_ratio_mean") for run in bounded]
    ax.bar(range(len(bounded)), [np.nanmean(v) for v in ratios], yerr=[np.nanstd(v) for v in ratios], capsize=6,
           color="tab:orange")
    ax.set_xticks(range(len(bounded)), [f"d = {run.settings['kl_bound']:g}" for run in bounded])
    ax.set_xlabel("KL bound")
    ax.set_ylabel("θ* / θ_max (time average)")
    ax.set_ylim(0, 1.05)
    return fig


def separation_vs_tracking(runs: dict[str, RunResult]):
    """Fig 5.5: min separation against tracking error, mean ± standard error over episodes."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 4))

    def se(v: np.ndarray) -> float:
        return float(np.nanstd(v) / np.sqrt(max(1, np.isfinite(v).sum())))

    for label, run in runs.items():
        te, ms = values(run.rows, "tracking_error"), values(run.rows, "min_separation")
        ax.errorbar(np.nanmean(te), np.nanmean(ms), xerr=se(te), yerr=se(ms), fmt="o", capsize=4, label=label)
    ax.set_title("mean ± s.e. over episodes")
    ax.set_xlabel("tracking error (m)")
    ax.set_ylabel("min separation (m)")
    ax.legend()
    return fig


def trajectories(runs: dict[str, RunResult], every: int = 5, n_walks: int = 10):
    """Fig 5.2: executed paths, the planned robot paths and sampled pedestrian predictions (random walks with
    the planner's Gaussian model noise around its nominal prediction), every ``every``-th step."""
    rng = np.random.default_rng(0)
    fig, panels = recorded_panels(runs, 6, 4)
    for ax, label, run in panels:
        ep = run.episode
        std = np.sqrt(pc.PedestrianCrossingParams(**run.env_params).noise_cov_diag)[PEDESTRIAN]
        X = np.asarray(ep["states"])
        plans = [info["planned_states"] for info in ep["agent_infos"][::every] if "planned_states" in info]
        for i, plan in enumerate(np.asarray(p) for p in plans):
            ax.plot(*plan[:, ROBOT].T, color="tab:cyan", lw=0.8, alpha=0.7,
                    label="planned robot paths" if i == 0 else None)
            walks = plan[None, 1:, PEDESTRIAN] + np.cumsum(rng.standard_normal((n_walks, len(plan) - 1, 2)) * std, 1)
            for j, walk in enumerate(walks):
                ax.plot(*walk.T, color="tab:pink", lw=0.5, alpha=0.35,
                        label="sampled pedestrian predictions" if i == j == 0 else None)
        ax.plot(*X[:, ROBOT].T, "b-", lw=2, label="robot")
        ax.plot(*X[:, PEDESTRIAN].T, "r-", lw=2, label="pedestrian")
        ax.axhline(0.0, color="gray", ls=":", label="reference")
        map_axes(ax, f"{label}: min separation {ep['min_separation']:.2f} m")
    return fig


FIGURES: dict[str, FigureFunction] = {"table5_1": min_separation_histograms, "fig5_4": theta_ratio,
                                      "fig5_5": separation_vs_tracking, "fig5_2": trajectories}
