"""Learning-curve figures: evaluation return against env steps and against training wall time, mean ± std
over the training seeds, one line per (algorithm, trainer) of an env."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def plot(env_id: str, sidecars: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Draw the curves recorded in ``sidecars`` (each with ``algo``, ``trainer`` and ``curve``: ``steps``,
    ``wall_seconds``, ``returns`` (seeds × evaluations)) into the PNG ``path``; returns it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    finals, lows = [], []
    for meta in sidecars:
        curve = meta.get("curve")
        if not curve:
            continue
        returns = np.asarray(curve["returns"], np.float64)
        mean, std = returns.mean(0), returns.std(0)
        finals.append(abs(mean[-1]))
        lows.append(np.min(mean - std))
        config = ", ".join(f"{k}={v}" for k, v in sorted((meta.get("env_config") or {}).items()))
        label = f"{meta['algo'].upper()} ({meta.get('trainer', 'sb3')}, {len(returns)} seeds{', ' + config if config else ''})"
        for ax, x in zip(axes, (np.asarray(curve["steps"], float), np.asarray(curve["wall_seconds"], float))):
            (line,) = ax.plot(x, mean, label=label)
            ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.25)
    if finals and abs(min(lows)) > 10 * max(max(finals), 1e-9):  # early returns orders of magnitude worse
        axes[0].set_yscale("symlog", linthresh=max(max(finals), 1e-3))
    axes[0].set(xlabel="env steps per seed", ylabel="evaluation return", title=env_id)
    axes[1].set(xlabel="training wall time (s, all seeds)", title="against wall time")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
