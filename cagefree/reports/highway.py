"""Figures of the highway-env adapter experiments (``configs/highway.yaml``), keyed by the config's ``figure:``."""
from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np

from cagefree.models.highway import ADAPTER_SET_KEYS, FAR, HighwayParams, split_state
from cagefree.reports import FigureFunction, RunResult, map_axes, pyplot, recorded_panels


def _lanes(run: RunResult, seed: int, samples: int = 40) -> list[np.ndarray]:
    """Centre lines (samples, 2) of the road of the run's env (highway-env's own road network)."""
    ours = {f.name for f in dataclasses.fields(HighwayParams)}
    config = {k: v for k, v in run.env_params.items() if k in ours}
    config.update({k: v for k, v in run.env_params.get("highway_env", {}).items() if k not in ADAPTER_SET_KEYS})
    env = gym.make(run.env_id, config=config)
    env.reset(seed=seed)
    network = env.unwrapped.highway.unwrapped.road.network
    lines = [np.array([lane.position(s, 0.0) for s in np.linspace(0.0, min(lane.length, 500.0), samples)])
             for lane in network.lanes_list()]
    env.close()
    return lines


def episode_paths(runs: dict[str, RunResult], window: float = 60.0):
    """One recorded episode per run, top view: the road's lane centres, the ego's path, its plan at every step
    (the planned ego positions), the route points and the observed other vehicles (darker = later)."""
    plt = pyplot()
    fig, panels = recorded_panels(runs, 5, 5)
    for ax, label, run in panels:
        ep = run.episode
        params = HighwayParams(**{f.name: run.env_params[f.name] for f in dataclasses.fields(HighwayParams)})
        X = np.asarray(ep["states"], float)
        for i, line in enumerate(_lanes(run, int(ep["seed"]))):
            ax.plot(*line.T, color="0.85", lw=6, solid_capstyle="butt", zorder=0,
                    label="lanes (highway-env)" if i == 0 else None)
        for i, info in enumerate(ep["agent_infos"]):
            if "planned_states" in info:
                plan = np.asarray(info["planned_states"], float)
                ax.plot(*plan[:, :2].T, color="tab:cyan", lw=0.9, alpha=0.8, label="planned paths" if i == 0 else None)
        times = np.linspace(0.2, 1.0, len(X))
        for t, x in zip(times, X):
            others = split_state(x, params)[1]
            near = np.abs(others[:, 0]) < FAR / 2
            ax.scatter(*others[near, :2].T, s=12, color=plt.cm.Reds(t), zorder=2)
        ax.scatter([], [], s=12, color="tab:red", label="other vehicles (observed)")
        ax.plot(*np.asarray([split_state(x, params)[2] for x in X]).reshape(-1, 2).T, ".", color="tab:green", ms=2,
                label="route points")
        ax.plot(*X[:, :2].T, "b-", lw=2, label="ego")
        ax.plot(*X[0, :2], "bo")
        centre = X[:, :2].mean(axis=0)
        ax.set_xlim(centre[0] - window, centre[0] + window)
        ax.set_ylim(centre[1] - window, centre[1] + window)
        final = ep["final_info"]
        outcome = "crashed" if final.get("crashed") else ("arrived" if final.get("is_success") else "not arrived")
        map_axes(ax, f"{label}, seed {ep['seed']}: {outcome}, return {ep['return']:.2f}")
    return fig


FIGURES: dict[str, FigureFunction] = {"episode_paths": episode_paths}
