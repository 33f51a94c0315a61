"""Figures of the motion-communication experiments (thesis chapter 2), keyed by the config's ``figure:``."""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from cagefree.models import motion_communication as mc
from cagefree.reports import FigureFunction, RunResult, pyplot

COLOURS = ["tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange"]


def _mean_curves(ax, runs: dict[str, RunResult], key: str, ylabel: str, log: bool = False) -> None:
    """Per-step ``<key>_curve`` of every run against the step, mean over episodes with a ± standard error
    band."""
    for label, run in runs.items():
        curves = [r[f"{key}_curve"] for r in run.rows if r.get(f"{key}_curve")]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        C = np.array([c[:n] for c in curves], dtype=float)
        steps = np.arange(1, n + 1)
        m = C.mean(0)
        se = C.std(0, ddof=1) / np.sqrt(len(C)) if len(C) > 1 else np.zeros(n)
        ax.plot(steps, m, label=f"{label} ({len(C)} ep.)")
        ax.fill_between(steps, np.maximum(m - se, 1e-12) if log else m - se, m + se, alpha=0.2)
    ax.set_xlabel("controlled step (7 s each)")
    ax.set_ylabel(ylabel)
    if log:
        ax.set_yscale("log")
    ax.legend(fontsize=8)


def _two_panels(runs: dict[str, RunResult], left: tuple[str, str], right: tuple[str, str]):
    """Two ``_mean_curves`` panels side by side, each (metric key, y label)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, (key, ylabel) in zip(axes, (left, right)):
        _mean_curves(ax, runs, key, ylabel)
    fig.tight_layout()
    return fig


def classification(runs: dict[str, RunResult]):
    """Fig 2.6: classification error 1 − P(true class) and the class entropy against step, mean over
    episodes (± standard error)."""
    return _two_panels(runs, ("classification_error", "classification error (mean)"),
                       ("entropy", "entropy of the class distribution (nats, mean)"))


def pose(runs: dict[str, RunResult]):
    """Fig 2.7: attitude error (rad) and position error ÷ the initial distance against step, mean over
    episodes (± standard error), for the true class' hypothesis."""
    return _two_panels(runs, ("attitude_error", "attitude error (rad, mean)"),
                       ("position_error", "position error / initial distance (mean)"))


def long_episode(runs: dict[str, RunResult]):
    """Fig 2.8: the pose errors of one long episode per run (the first seed) over time."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, run in runs.items():
        row = run.rows[0]
        t = run.dt * np.arange(1, len(row["attitude_error_curve"]) + 1)
        ax.plot(t, row["attitude_error_curve"], label=f"{label}: attitude error (rad)")
        ax.plot(t, row["position_error_curve"], "--", label=f"{label}: position error / 4.2 m")
        ax.set_title(f"seed {row['seed']}: final class error {row['classification_error_final']:.3g}, "
                     f"entropy {row['entropy_final']:.3g}", fontsize=9)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("error")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def first_lap(runs: dict[str, RunResult], seed: int = 0):
    """Fig 2.5 style: for each true class (rows), the first lap's image measurements and, per class
    hypothesis, its codebook trajectory reprojected at the pose fitted by DLT + Levenberg–Marquardt; right,
    the resulting prior over classes. The envs are reset afresh (seed ``seed``, the first run's env)."""
    run = next(iter(runs.values()))
    env = gym.make(run.env_id, config=run.env_params)
    p = env.unwrapped.params
    waypoints = mc.codebook_waypoints(p)
    plt = pyplot()
    fig, axes = plt.subplots(p.num_classes, 2, figsize=(9, 3 * p.num_classes), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1]})
    for true_class, (ax_img, ax_bar) in enumerate(axes):
        _, info = env.reset(seed=seed, options={"true_class": true_class})
        lap = env.unwrapped.first_lap
        belief = info["belief"]
        prior = mc.class_probabilities_np(belief.log_weights)
        seen = lap[:, 2] > 0.5
        ax_img.scatter(lap[seen, 0], lap[seen, 1], color="k", zorder=3, label="measured")
        for m, mean in enumerate(np.asarray(belief.mean, np.float64)):
            pixels = np.array([mc.project(mean[:6], w, p, np)[0] for w in waypoints[m]])
            closed = np.vstack([pixels, pixels[:1]])
            ax_img.plot(closed[:, 0], closed[:, 1], color=COLOURS[m % 5], lw=1, label=f"class {m} fit")
        ax_img.set_xlim(0, p.image_width)
        ax_img.set_ylim(p.image_height, 0)
        ax_img.set_aspect("equal")
        ax_img.set_title(f"true class {true_class}: first lap in the image (px)", fontsize=9)
        ax_img.legend(fontsize=7, loc="upper right")
        ax_bar.bar(range(p.num_classes), prior, color=[COLOURS[m % 5] for m in range(p.num_classes)])
        ax_bar.set_ylim(0, 1)
        ax_bar.set_xticks(range(p.num_classes))
        ax_bar.set_title("prior P(class)", fontsize=9)
    env.close()
    fig.tight_layout()
    return fig


FIGURES: dict[str, FigureFunction] = {"fig2_5": first_lap, "fig2_6": classification, "fig2_7": pose,
                                      "fig2_8": long_episode}
