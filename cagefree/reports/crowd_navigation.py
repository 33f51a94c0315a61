"""Figures of the crowd-navigation experiments (thesis chapter 4, RSSAC), keyed by the config's ``figure:``.

Run labels of the per-scene experiments read ``"<method> / <scene>"`` (fig4_2, fig4_3); the intersection
sweeps (fig4_6) read ``"θ=…"``, ``"α=…"`` and ``"λ=…"``, their values taken from the agent settings (θ) and
the env params (α = ``collision_weight``, λ = ``collision_scale``). Every function draws what it finds: a
missing run, an empty run or NaN metrics leave a gap or a note, never an error.
"""
from __future__ import annotations

import re

import numpy as np

from cagefree.models.crowd_navigation import PADDING, CrowdNavigationParams
from cagefree.reports import FigureFunction, RunResult, map_axes, pyplot, values

SNAPSHOT_TIMES = (2.0, 4.0, 6.0)  # s, when fig4_4 draws the sampled predictions
FAR = PADDING / 10                # m; prediction slots beyond it are padding (at PADDING)


# ----------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------

def _stats(v: np.ndarray) -> tuple[float, float]:
    """Mean and (population) std of the finite entries of ``v``; NaN, NaN if there are none."""
    v = v[np.isfinite(v)]
    return (float(v.mean()), float(v.std())) if v.size else (np.nan, np.nan)


def _split(label: str, run: RunResult) -> tuple[str, str]:
    """``"Method / Scene"`` -> (method, scene); a label without " / " is the method, the scene from the env."""
    if " / " in label:
        method, scene = label.rsplit(" / ", 1)
        return method, scene
    return label, str(run.env_params.get("scene", ""))


def by_scene(runs: dict[str, RunResult]) -> dict[str, dict[str, RunResult]]:
    """Scene -> method -> run, in the order the labels first name them."""
    scenes: dict[str, dict[str, RunResult]] = {}
    for label, run in runs.items():
        method, scene = _split(label, run)
        scenes.setdefault(scene, {})[method] = run
    return scenes


def _collision_distance(runs: dict[str, RunResult]) -> float:
    """The env's collision distance (m) from the first run's params; the default if there is no run."""
    run = next(iter(runs.values()), None)
    return float(run.env_params.get("collision_distance", CrowdNavigationParams.collision_distance)) if run \
        else CrowdNavigationParams.collision_distance


def _theta(label: str, run: RunResult) -> float:
    """θ of a run: its ``theta`` setting, else the number after "θ=" in the label, else NaN."""
    if "theta" in run.settings:
        return float(run.settings["theta"])
    match = re.search(r"θ\s*=\s*([-+0-9.eE]+)", label)
    return float(match.group(1)) if match else np.nan


def _note(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9, color="gray")
    ax.set_xticks([])
    ax.set_yticks([])


def _scatter_panel(ax, methods: dict[str, RunResult], colours: dict[str, str], collision_distance: float,
                   title: str) -> None:
    """Min distance against normalised goal distance, mean ± std per method (x inverted: up and right is
    better), the collision line and a legend with each method's collision count below the panel."""
    for method, run in methods.items():
        x, sx = _stats(values(run.rows, "normalized_goal_distance"))
        y, sy = _stats(values(run.rows, "min_distance"))
        c = values(run.rows, "collision")
        c = c[np.isfinite(c)]
        label = f"{method} ({int(c.sum())}/{c.size} collisions)"
        if np.isfinite(x) and np.isfinite(y):
            ax.errorbar(x, y, xerr=sx, yerr=sy, fmt="o", capsize=4, color=colours[method], label=label)
        else:
            ax.plot([], [], "o", color=colours[method], label=f"{label}, no data")
    ax.axhline(collision_distance, color="r", ls="--", lw=1, label=f"collision line ({collision_distance:g} m)")
    if not ax.xaxis_inverted():
        ax.invert_xaxis()
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("normalised goal distance (← worse, better →)")
    ax.set_ylabel("min distance (m)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16))


def _scene_panels(runs: dict[str, RunResult], titles: dict[str, str] | None = None):
    """One `_scatter_panel` per scene, with a colour per method shared across the panels."""
    plt = pyplot()
    scenes = by_scene(runs)
    fig, axes = plt.subplots(1, max(1, len(scenes)), figsize=(4.6 * max(1, len(scenes)), 4.6), squeeze=False)
    if not scenes:
        _note(axes[0, 0], "no runs")
        return fig
    order = list(dict.fromkeys(m for methods in scenes.values() for m in methods))
    colours = {m: f"C{i % 10}" for i, m in enumerate(order)}
    distance = _collision_distance(runs)
    for ax, (scene, methods) in zip(axes[0], scenes.items()):
        _scatter_panel(ax, methods, colours, distance, (titles or {}).get(scene, scene))
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------------------------
# Figures 4.2 and 4.3: per-scene summaries
# ----------------------------------------------------------------------------------------------

def goal_vs_distance(runs: dict[str, RunResult]):
    """Fig 4.2: per scene, min distance against normalised goal distance (mean ± std) for each method."""
    return _scene_panels(runs)


def spread_change(runs: dict[str, RunResult]) -> dict[str, float]:
    """Scene -> relative change std(θ=1) / std(θ=0) − 1 of the min distance over episodes (population std,
    finite values); NaN for a scene that lacks either run or whose θ=0 spread is 0."""
    out: dict[str, float] = {}
    for scene, methods in by_scene(runs).items():
        spread = {_theta(method, run): _stats(values(run.rows, "min_distance"))[1] for method, run in methods.items()}
        s0, s1 = spread.get(0.0, np.nan), spread.get(1.0, np.nan)
        out[scene] = float(s1 / s0 - 1.0) if np.isfinite(s0) and np.isfinite(s1) and s0 > 0 else np.nan
    return out


def theta_spread(runs: dict[str, RunResult]):
    """Fig 4.3: θ = 0 against θ = 1 per scene as in Fig 4.2; the title gives the change of the min-distance
    spread (the thesis: −11 %, −12 %, −24 % for ETH, HOTEL, UNIV)."""
    titles = {scene: f"{scene}: min-distance std " + (f"{change:+.0%}" if np.isfinite(change) else "n/a")
              + " (θ=0 → θ=1)" for scene, change in spread_change(runs).items()}
    return _scene_panels(runs, titles)


# ----------------------------------------------------------------------------------------------
# Figure 4.6: the intersection sweeps
# ----------------------------------------------------------------------------------------------

def yield_probability(run: RunResult) -> tuple[float, float]:
    """Empirical probability that the robot yielded (mean of ``yielded``) and its binomial standard error
    √(p (1 − p) / n); NaN, NaN without episodes."""
    v = values(run.rows, "yielded")
    v = v[np.isfinite(v)]
    if v.size == 0:
        return np.nan, np.nan
    p = float(v.mean())
    return p, float(np.sqrt(p * (1.0 - p) / v.size))


def sweeps(runs: dict[str, RunResult]) -> dict[str, list[tuple[float, RunResult]]]:
    """``θ``, ``α``, ``λ`` -> (value, run) sorted by value (runs without a value left out); the α and λ sweeps
    include the θ = 0 run as their baseline (the default α, λ)."""
    theta = [(_theta(label, run), run) for label, run in runs.items() if label.startswith("θ")]
    baseline = [(t, run) for t, run in theta if t == 0.0][:1]

    def sweep(prefix: str, key: str) -> list[tuple[float, RunResult]]:
        chosen = [run for label, run in runs.items() if label.startswith(prefix)] + [run for _, run in baseline]
        default = getattr(CrowdNavigationParams, key)
        return [(float(run.env_params.get(key, default)), run) for run in chosen]

    out = {"θ": theta, "α": sweep("α", "collision_weight"), "λ": sweep("λ", "collision_scale")}
    return {k: sorted((item for item in v if np.isfinite(item[0])), key=lambda item: item[0]) for k, v in out.items()}


def sweep_panels(runs: dict[str, RunResult]):
    """Fig 4.6: risk sensitivity θ against the cost tuning α, λ in the intersection; top: min distance
    (mean ± std), bottom: probability of yielding (± binomial standard error)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharey="row", squeeze=False)
    names = {"θ": "θ (risk sensitivity)", "α": "α (collision weight)", "λ": "λ (collision scale, m²)"}
    distance = _collision_distance(runs)
    for col, (name, sweep) in enumerate(sweeps(runs).items()):
        top, bottom = axes[0, col], axes[1, col]
        top.set_title(f"{name} sweep", fontsize=10)
        if not sweep:
            _note(top, f"no {name} runs")
            _note(bottom, f"no {name} runs")
            continue
        x = np.array([v for v, _ in sweep])
        md = np.array([_stats(values(run.rows, "min_distance")) for _, run in sweep])
        py = np.array([yield_probability(run) for _, run in sweep])
        top.errorbar(x, md[:, 0], yerr=md[:, 1], fmt="o-", capsize=4, color="tab:blue")
        top.axhline(distance, color="r", ls="--", lw=1)
        top.text(0.99, distance, "collision line", color="r", fontsize=7, ha="right", va="bottom",
                 transform=top.get_yaxis_transform())
        bottom.errorbar(x, py[:, 0], yerr=py[:, 1], fmt="s-", capsize=4, color="tab:orange")
        bottom.set_ylim(-0.05, 1.05)
        bottom.set_xlabel(names[name])
        for ax in (top, bottom):
            ax.set_xticks(x)
    axes[0, 0].set_ylabel("min distance (m), mean ± std")
    axes[1, 0].set_ylabel("P(robot yields) ± s.e.")
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------------------------
# Figure 4.4: one recorded run with the sampled predictions
# ----------------------------------------------------------------------------------------------

def pedestrian_tracks(env_infos: list[dict]) -> dict[float, np.ndarray]:
    """Pedestrian id -> its measured positions (n, 2) over the episode, one per measurement time."""
    tracks: dict[float, dict[float, np.ndarray]] = {}
    for k, info in enumerate(env_infos):
        peds = info.get("pedestrians")
        ids = np.asarray(peds.ids if peds is not None else [], float).reshape(-1)
        if ids.size == 0:
            continue
        history = np.asarray(peds.history, float).reshape(ids.size, -1, 2)
        when = float(peds.time)
        for pid, last in zip(ids, history[:, -1]):
            if np.all(np.isfinite(last)):
                tracks.setdefault(float(pid), {})[when] = last
    return {pid: np.array([track[t] for t in sorted(track)]) for pid, track in tracks.items()}


def _snapshot_steps(num_steps: int, dt: float, times=SNAPSHOT_TIMES) -> list[int]:
    """Plan steps k (1 ≤ k < num_steps) nearest ``times``; up to 3 evenly spaced ones if none fit."""
    steps = [int(round(t / dt)) for t in times if 1 <= int(round(t / dt)) < num_steps]
    if not steps and num_steps > 1:
        steps = sorted(set(np.linspace(1, num_steps - 1, min(3, num_steps - 1)).round().astype(int).tolist()))
    return steps


def _predictions(agent_info: dict, present: int) -> list[np.ndarray]:
    """The (13, 2) predicted paths, per sample and present pedestrian slot, of an RSSAC ``last_info``."""
    pred = agent_info.get("predictions")
    if pred is None:
        return []
    pred = np.asarray(pred, float)  # (M, 13, 2, P)
    if pred.ndim != 4:
        return []
    paths = [pred[m, :, :, j] for m in range(pred.shape[0]) for j in range(min(present, pred.shape[3]))]
    return [p for p in paths if np.all(np.isfinite(p)) and np.all(np.abs(p) < FAR)]


def recorded_runs(runs: dict[str, RunResult]):
    """Fig 4.4: per recorded run, the robot's path coloured by time, the goal, the measured pedestrian
    tracks, and the sampled predictions with the robot's position at t ≈ 2, 4, 6 s."""
    plt = pyplot()
    from matplotlib.transforms import ScaledTranslation

    recorded = {label: run for label, run in runs.items() if run.episode is not None and len(run.episode.get(
        "states", [])) > 0}
    k = max(1, len(recorded))
    fig, axes = plt.subplots(1, k, figsize=(6.2 * k, 6.2), squeeze=False)
    if not recorded:
        _note(axes[0, 0], "no recorded episode")
        return fig
    cmap = plt.get_cmap("viridis")
    for ax, (label, run) in zip(axes[0], recorded.items()):
        ep = run.episode
        X = np.asarray(ep["states"], float)
        env_infos, agent_infos = list(ep.get("env_infos", [])), list(ep.get("agent_infos", []))
        t_end = max(run.dt * (len(X) - 1), 1e-9)
        for i, track in enumerate(pedestrian_tracks(env_infos).values()):
            ax.plot(track[:, 0], track[:, 1], color="0.55", lw=0.8, marker=".", ms=2,
                    label="measured pedestrians" if i == 0 else None)
        for n, step in enumerate(_snapshot_steps(min(len(agent_infos), len(env_infos) + 1), run.dt)):
            colour = cmap(step * run.dt / t_end)
            peds = env_infos[step - 1].get("pedestrians")
            present = 0 if peds is None else len(peds.ids)
            for j, path in enumerate(_predictions(agent_infos[step], present)):
                ax.plot(path[:, 0], path[:, 1], color=colour, lw=0.6, alpha=0.35,
                        label="sampled predictions" if n == j == 0 else None)
            ax.plot(*X[step, :2], "o", ms=9, mfc=colour, mec="k", label=f"robot at t = {step * run.dt:.1f} s")
        ax.plot(X[:, 0], X[:, 1], color="0.2", lw=0.6)
        path = ax.scatter(X[:, 0], X[:, 1], c=run.dt * np.arange(len(X)), cmap=cmap, vmin=0, vmax=t_end, s=10,
                          zorder=3, label="robot path")
        goal = next((info["reference"]["goal"] for info in reversed(env_infos) if "reference" in info), None)
        if goal is not None:
            ax.plot(*np.asarray(goal, float)[:2], "*", ms=16, color="tab:green", mec="k", label="goal")
        final = env_infos[-1] if env_infos else {}
        md = ep.get("min_distance", final.get("min_distance", np.nan))
        ngd = ep.get("normalized_goal_distance", final.get("normalized_goal_distance", np.nan))
        map_axes(ax, f"{label}: min distance {md:.2f} m, normalised goal distance {ngd:.2f}", fontsize=7)
        ax.title.set_fontsize(9)
        below = ax.transAxes + ScaledTranslation(0.0, -0.45, fig.dpi_scale_trans)  # under the x label
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 0.0), bbox_transform=below, ncol=2)
        fig.colorbar(path, cax=ax.inset_axes([1.03, 0.0, 0.04, 1.0]), label="time (s)")
    fig.tight_layout()
    return fig


FIGURES: dict[str, FigureFunction] = {"fig4_2": goal_vs_distance, "fig4_3": theta_spread, "fig4_4": recorded_runs,
                                      "fig4_6": sweep_panels}
