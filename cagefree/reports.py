"""Summary tables (Markdown) and PNG figures of benchmark results (matplotlib, Agg backend)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

Rows = list[dict[str, Any]]
TRAJECTORY_EXPERIMENTS = {"fig5_2", "fig3_2"}


def _col(rows: Rows, key: str) -> np.ndarray:
    return np.array([r.get(key, np.nan) for r in rows], dtype=float)


def _mean_std(rows: Rows, key: str, digits: int = 3) -> str:
    v = _col(rows, key)
    v = v[np.isfinite(v)]
    return "n/a" if v.size == 0 else f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"


COLUMN_TITLES = {"collision": "collisions", "min_separation": "min separation (m)",
                 "tracking_error": "tracking error (m)", "worst_entropy_t50": "worst entropy t=50 s",
                 "worst_entropy_t100": "t=100 s", "worst_entropy_t150": "t=150 s",
                 "worst_entropy_final": "t=200 s (final)"}


def summary_table(name: str, by_label: dict[str, Rows], columns: list[str]) -> str:
    """One Markdown table: a row per run label with the scenario's ``columns`` (mean ± std; counts for
    ``collision``), the return and planner timing."""
    has_ratio = any("theta_ratio_mean" in r for rows in by_label.values() for r in rows)
    head = (["run", "episodes"] + [COLUMN_TITLES.get(c, c) for c in columns]
            + ["return", "step time median (s)", "step time p95 (s)"] + (["θ*/θ_max"] if has_ratio else []))
    lines = [f"## {name}\n", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, rows in by_label.items():
        cells = [label, str(len(rows))]
        for c in columns:
            cells.append(f"{int(np.nansum(_col(rows, c)))}" if c == "collision" else _mean_std(rows, c))
        cells += [_mean_std(rows, "return", 1), f"{np.nanmedian(_col(rows, 'step_time_median')):.4f}",
                  f"{np.nanmedian(_col(rows, 'step_time_p95')):.4f}"]
        if has_ratio:
            cells.append(_mean_std(rows, "theta_ratio_mean") if any("theta_ratio_mean" in r for r in rows) else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot(name: str, by_label: dict[str, Rows], out: Path, trajectories: dict[str, dict] | None = None) -> list[str]:
    """Write the PNG figure of experiment ``name``; returns Markdown lines referencing it."""
    plotter = {"table5_1": _histogram, "fig5_4": _theta_ratio, "fig5_5": _separation_vs_tracking,
               "fig5_2": _trajectories, "fig3_1": _entropy_and_time, "fig3_2": _tracking_paths}.get(name)
    if plotter is None:
        return []
    plt = _pyplot()
    path = out / f"{name}.png"
    fig = plotter(plt, by_label, trajectories)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return [f"![{name}]({path.name})\n"]


def _histogram(plt, by_label, _):
    """Fig 5.3: histograms of the minimum separation per method (negative = collision)."""
    fig, axes = plt.subplots(1, len(by_label), figsize=(4 * len(by_label), 3), sharex=True, sharey=True)
    axes = np.atleast_1d(axes)
    values = [_col(rows, "min_separation") for rows in by_label.values()]
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.zeros(1)
    bins = np.linspace(min(finite.min(), -0.1), finite.max() + 1e-6, 16)
    for ax, (label, v) in zip(axes, zip(by_label, values)):
        ax.hist(v, bins=bins, color="tab:blue", edgecolor="k")
        ax.axvline(0.0, color="r", ls="--")
        ax.set_title(f"{label}: {int(np.sum(v < 0))} collisions")
        ax.set_xlabel("min separation (m)")
    axes[0].set_ylabel("episodes")
    return fig


def _theta_ratio(plt, by_label, _):
    """Fig 5.4: time-averaged θ*/θ_max (mean ± std over episodes) against the KL bound."""
    fig, ax = plt.subplots(figsize=(5, 3.5))
    labels = list(by_label)
    means = [np.nanmean(_col(by_label[k], "theta_ratio_mean")) for k in labels]
    stds = [np.nanstd(_col(by_label[k], "theta_ratio_mean")) for k in labels]
    ax.bar(range(len(labels)), means, yerr=stds, capsize=6, color="tab:orange")
    ax.set_xticks(range(len(labels)), [k.split()[-1] for k in labels])
    ax.set_ylabel("θ* / θ_max (time average)")
    ax.set_ylim(0, 1.05)
    return fig


def _separation_vs_tracking(plt, by_label, _):
    """Fig 5.5: min separation vs tracking error, mean ± standard error."""
    fig, ax = plt.subplots(figsize=(5, 4))
    for label, rows in by_label.items():
        te, ms = _col(rows, "tracking_error"), _col(rows, "min_separation")
        se = lambda v: np.nanstd(v) / np.sqrt(max(1, np.isfinite(v).sum()))
        ax.errorbar(np.nanmean(te), np.nanmean(ms), xerr=se(te), yerr=se(ms), fmt="o", capsize=4, label=label)
    ax.set_xlabel("tracking error (m)")
    ax.set_ylabel("min separation (m)")
    ax.legend()
    return fig


def _trajectories(plt, _, trajectories):
    """Fig 5.2: executed paths, the planned robot trajectories and sampled pedestrian predictions (random
    walks with the planner's Gaussian model noise around its nominal prediction), every fifth step."""
    trajectories = trajectories or {}
    rng = np.random.default_rng(0)
    fig, axes = plt.subplots(1, max(1, len(trajectories)), figsize=(6 * max(1, len(trajectories)), 4), squeeze=False)
    for ax, (label, ep) in zip(axes[0], trajectories.items()):
        X = np.asarray(ep["states"])
        for k, info in enumerate(ep["agent_infos"]):
            plan = info.get("planned_states")
            if plan is not None and k % 5 == 0:
                ax.plot(plan[:, 0], plan[:, 1], color="tab:cyan", lw=0.8, alpha=0.7)
                std = np.sqrt(np.diag(ep["noise_cov"]))[4:6] if "noise_cov" in ep else np.zeros(2)
                walks = plan[None, 1:, 4:6] + np.cumsum(rng.standard_normal((10, len(plan) - 1, 2)) * std, axis=1)
                ax.plot(walks[:, :, 0].T, walks[:, :, 1].T, color="tab:pink", lw=0.5, alpha=0.35)
        ax.plot(X[:, 0], X[:, 1], "b-", lw=2, label="robot")
        ax.plot(X[:, 4], X[:, 5], "r-", lw=2, label="pedestrian")
        ax.axhline(0.0, color="gray", ls=":", label="reference")
        ax.set_title(f"{label}: min separation {ep['min_separation']:.2f} m")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="upper left", fontsize=8)
    return fig


def _entropy_and_time(plt, by_label, _, tcalc: float = 0.15):
    """Fig 3.1 middle and right: worst entropy vs time (mean ± std) and planner time per update."""
    fig, (ax, ax_t) = plt.subplots(1, 2, figsize=(11, 4))
    for label, rows in by_label.items():
        curves = [r["worst_entropy_curve"] for r in rows if r.get("worst_entropy_curve")]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        C = np.array([c[:n] for c in curves])
        t = 0.2 * np.arange(1, n + 1)
        m, sd = C.mean(0), C.std(0, ddof=1) if len(C) > 1 else np.zeros(n)
        ax.plot(t, m, label=label)
        ax.fill_between(t, m - sd, m + sd, alpha=0.2)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("worst entropy")
    ax.legend()
    labels = list(by_label)
    med = [np.nanmedian(_col(by_label[k], "step_time_median")) for k in labels]
    p95 = [np.nanmedian(_col(by_label[k], "step_time_p95")) for k in labels]
    ax_t.bar(range(len(labels)), med, color="tab:blue", label="median")
    ax_t.scatter(range(len(labels)), p95, color="k", marker="_", s=400, label="p95")
    ax_t.axhline(tcalc, color="r", ls="--", label="tcalc = 0.15 s")
    ax_t.set_xticks(range(len(labels)), labels, rotation=20)
    ax_t.set_ylabel("planner time per update (s)")
    ax_t.set_yscale("log")
    ax_t.legend()
    return fig


def _tracking_paths(plt, _, trajectories):
    """Fig 3.2: robot path, target paths and the 99% error ellipses of the final belief, one run per method."""
    trajectories = trajectories or {}
    k = max(1, len(trajectories))
    fig, axes = plt.subplots(1, k, figsize=(5 * k, 5), squeeze=False)
    angles = np.linspace(0, 2 * np.pi, 50)
    circle = np.stack([np.cos(angles), np.sin(angles)])
    for ax, (label, ep) in zip(axes[0], trajectories.items()):
        X = np.asarray(ep["states"])
        targets = X[:, 2:].reshape(len(X), -1, 2)
        for i in range(targets.shape[1]):
            ax.plot(targets[:, i, 0], targets[:, i, 1], color="tab:red", lw=0.6)
        ax.plot(X[:, 0], X[:, 1], color="tab:blue", lw=1.2, label="robot")
        belief = ep["final_info"].get("belief")
        if belief is not None:
            for mean, cov in zip(np.asarray(belief.mean), np.asarray(belief.cov)):
                ev, V = np.linalg.eigh(cov)
                pts = mean[:, None] + V @ (np.sqrt(np.maximum(ev, 0) * 9.21)[:, None] * circle)
                ax.plot(pts[0], pts[1], color="tab:green", lw=0.8)
        ax.set_title(f"{label}: final worst entropy {ep.get('worst_entropy_final', np.nan):.2f}")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    return fig
