"""Learning-curve figures: evaluation return against env steps and against training wall time, mean ± std
over the training seeds, one line per (algorithm, trainer) of an env."""
from __future__ import annotations

import dataclasses
import json
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cagefree.training.files import sidecar_path


@dataclasses.dataclass
class Curve:
    """A learning curve of ``len(seeds)`` runs trained together: ``steps`` (E,) env steps per seed at each
    evaluation, ``wall_seconds`` (E,) training wall time at each (compilation excluded), ``returns`` (S, E)
    mean evaluation return of each seed."""

    seeds: list[int]
    steps: list[int]
    wall_seconds: list[float]
    returns: list[list[float]]

    def plateau(self) -> dict[str, float | bool]:
        """Whether the seed-mean evaluation return moved by less than the seed-to-seed spread (std of the
        final returns) over the last 20% of training (from the last evaluation at or before 80% of the steps to
        the final one). ``moved`` is what the least-squares line through the seed-mean returns of that window
        rises or falls across it, so one noisy evaluation at either end does not decide the verdict;
        ``endpoint_moved`` is the plain difference of the window's first and last seed-mean returns."""
        returns = np.asarray(self.returns, np.float64)
        steps = np.asarray(self.steps, np.float64)
        start = max(int(np.searchsorted(steps, 0.8 * steps[-1], side="right")) - 1, 0)  # last one at <= 80%
        mean = returns.mean(0)
        window = steps[start:]
        endpoint = float(abs(mean[-1] - mean[start]))
        moved = endpoint  # a window of one evaluation: nothing to fit
        if len(window) >= 2 and window[-1] > window[0]:
            moved = float(abs(np.polyfit(window, mean[start:], 1)[0] * (window[-1] - window[0])))
        spread = float(returns[:, -1].std()) if len(returns) > 1 else float("nan")
        return {"moved": moved, "endpoint_moved": endpoint, "spread": spread, "reached": bool(moved < spread)}


def merge_seed_sidecars(paths: Sequence[str | Path], seeds: Sequence[int]) -> None:
    """Seeds trained apart (one after another, or as Ray tasks): write the curve of all of them (``curve``, wall
    times summed: the cost of training them one after another), its ``plateau`` verdict, ``seeds`` and
    ``train_seconds_all_seeds`` into every seed's sidecar (atomically)."""
    metas = [json.loads(sidecar_path(p).read_text()) for p in paths]
    own = [m.get("seed_curve") or m["curve"] for m in metas]  # each seed's own curve (kept: merging is idempotent)
    if any(len(c["returns"]) != 1 for c in own):
        raise ValueError(f"merge_seed_sidecars needs single-seed curves, got {[len(c['returns']) for c in own]} rows")
    length = min(len(c["steps"]) for c in own)
    curve = Curve(list(seeds), own[0]["steps"][:length],
                  [float(sum(c["wall_seconds"][i] for c in own)) for i in range(length)],
                  [c["returns"][0][:length] for c in own])
    for path, meta, mine in zip(paths, metas, own):
        meta.update(seeds=list(seeds), curve=dataclasses.asdict(curve), seed_curve=mine, plateau=curve.plateau(),
                    train_seconds_all_seeds=float(sum(m["train_seconds"] for m in metas)))
        tmp = sidecar_path(path).with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=1))
        tmp.replace(sidecar_path(path))


def plot(env_id: str, sidecars: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Draw the curves recorded in ``sidecars`` (each with ``algo``, ``trainer`` and ``curve``: ``steps``,
    ``wall_seconds``, ``returns`` (seeds × evaluations)) into the PNG ``path``, a row per sidecar (their
    returns may have other scales: another reward convention); returns it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metas = [m for m in sidecars if m.get("curve")]
    fig, grid = plt.subplots(max(len(metas), 1), 2, figsize=(10, 3.2 * max(len(metas), 1)), squeeze=False)
    for axes, meta in zip(grid, metas):
        curve = meta["curve"]
        returns = np.asarray(curve["returns"], np.float64)
        mean, std = returns.mean(0), returns.std(0)
        config = ", ".join(f"{k}={v}" for k, v in sorted((meta.get("env_config") or {}).items()))
        label = f"{meta['algo'].upper()} ({meta.get('trainer', 'sb3')}, {len(returns)} seeds{', ' + config if config else ''})"
        for ax, x in zip(axes, (np.asarray(curve["steps"], float), np.asarray(curve["wall_seconds"], float))):
            (line,) = ax.plot(x, mean, label=label)
            ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.25)
            ax.grid(alpha=0.3)
        axes[1].sharey(axes[0])
        if abs(np.min(mean - std)) > 10 * max(abs(mean[-1]), 1e-9):  # early returns orders of magnitude worse
            axes[0].set_yscale("symlog", linthresh=max(abs(mean[-1]), 1e-3))
        axes[0].set(xlabel="env steps per seed", ylabel="evaluation return")
        axes[0].set_title("\n".join(textwrap.wrap(f"{env_id}: {label}", 60)), fontsize=10)  # inside its axes
        axes[1].set(xlabel="training wall time (s, all seeds)", title="against wall time")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
