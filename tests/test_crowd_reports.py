"""The chapter-4 report figures (cagefree.reports.crowd_navigation) on hand-made runs and one short recorded
RSSAC episode."""
from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np

from cagefree.models.crowd_navigation import HORIZON, PADDING, Measurements
import pytest

from cagefree.models.crowd_navigation import CrowdNavigationParams
from cagefree.reports import RunResult
from cagefree.reports import crowd_navigation as report


def make_run(label, rows, agent="rssac", settings=None, env=None, episode=None) -> RunResult:
    """A RunResult of hand-made rows (θ = 0 unless ``settings`` say otherwise)."""
    params = dataclasses.asdict(CrowdNavigationParams(**(env or {})))
    settings = {"theta": 0.0} if settings is None else settings
    return RunResult(label, agent, settings, "cagefree/CrowdNavigation-v0", params, 0.1, rows, episode)


def rows_from(min_distance, goal=None, collision=None, yielded=None):
    n = len(min_distance)
    goal = goal if goal is not None else np.linspace(0.1, 0.4, n)
    rows = [{"seed": i, "min_distance": float(d), "normalized_goal_distance": float(g),
             "collision": float(d < 0.4) if collision is None else float(collision[i])}
            for i, (d, g) in enumerate(zip(min_distance, goal))]
    for row, y in zip(rows, yielded if yielded is not None else []):
        row["yielded"] = float(y)
    return rows


def save(fig, tmp_path, name):
    import matplotlib.figure
    import matplotlib.pyplot as plt

    assert isinstance(fig, matplotlib.figure.Figure)
    path = tmp_path / f"{name}.png"
    fig.savefig(path, dpi=60)
    plt.close(fig)
    assert path.stat().st_size > 1000


def scene_runs():
    rng = np.random.default_rng(0)
    runs = {}
    for scene in ("ETH", "HOTEL"):
        for method in ("RSSAC", "Nominal search", "Exhaustive search", "BIC"):
            runs[f"{method} / {scene}"] = make_run(f"{method} / {scene}", rows_from(0.3 + rng.random(10)),
                                                   env={"scene": scene.lower()})
    return runs


def test_fig4_2_all_and_missing_methods(tmp_path):
    runs = scene_runs()
    save(report.FIGURES["fig4_2"](runs), tmp_path, "full")
    # a scene with one method, an empty run, NaN metrics, no runs at all
    partial = {"RSSAC / ETH": runs["RSSAC / ETH"], "BIC / UNIV": make_run("BIC / UNIV", []),
               "RSSAC / UNIV": make_run("RSSAC / UNIV", rows_from([np.nan, np.nan]))}
    fig = report.FIGURES["fig4_2"](partial)
    assert [ax.get_title() for ax in fig.axes] == ["ETH", "UNIV"]
    assert fig.axes[0].xaxis_inverted()
    legend = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert "BIC (0/0 collisions), no data" in legend
    save(fig, tmp_path, "partial")
    save(report.FIGURES["fig4_2"]({}), tmp_path, "empty")


def test_fig4_2_collision_counts_and_colours():
    runs = {"A / S1": make_run("A / S1", rows_from([0.2, 0.5, 0.3, 1.0])),
            "B / S1": make_run("B / S1", rows_from([0.6, 0.7])),
            "B / S2": make_run("B / S2", rows_from([0.1, 0.9]))}
    fig = report.FIGURES["fig4_2"](runs)
    texts = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes]
    assert texts[0] == ["collision line (0.4 m)", "A (2/4 collisions)", "B (0/2 collisions)"]
    assert texts[1] == ["collision line (0.4 m)", "B (1/2 collisions)"]
    colour = [[h.get_children()[0].get_color() for h in ax.containers] for ax in fig.axes]
    assert colour[0][1] == colour[1][0]  # method B keeps its colour
    assert fig.axes[0].lines[-1].get_ydata()[0] == pytest.approx(0.4)  # the collision line


def test_spread_change_and_fig4_3(tmp_path):
    d0 = np.array([0.5, 1.0, 1.5, 2.0, np.nan])
    d1 = np.array([0.8, 1.0, 1.2, 1.4])
    runs = {"RSSAC θ=0 / ETH": make_run("RSSAC θ=0 / ETH", rows_from(d0)),
            "RSSAC θ=1 / ETH": make_run("RSSAC θ=1 / ETH", rows_from(d1), settings={"theta": 1.0}),
            "RSSAC θ=0 / HOTEL": make_run("RSSAC θ=0 / HOTEL", rows_from([1.0, 2.0])),
            "RSSAC θ=1 / UNIV": make_run("RSSAC θ=1 / UNIV", rows_from([1.0, 2.0]), settings={"theta": 1.0})}
    change = report.spread_change(runs)
    expected = np.std(d1) / np.std(d0[:4]) - 1.0
    assert change["ETH"] == pytest.approx(expected)
    assert np.isnan(change["HOTEL"]) and np.isnan(change["UNIV"])
    fig = report.FIGURES["fig4_3"](runs)
    assert fig.axes[0].get_title() == f"ETH: min-distance std {expected:+.0%} (θ=0 → θ=1)"
    assert "n/a" in fig.axes[1].get_title()
    save(fig, tmp_path, "fig4_3")


def test_spread_change_theta_from_label():
    runs = {"RSSAC θ=0 / X": make_run("RSSAC θ=0 / X", rows_from([1.0, 3.0]), settings={}),
            "RSSAC θ=1 / X": make_run("RSSAC θ=1 / X", rows_from([1.0, 2.0]), settings={})}
    assert report.spread_change(runs)["X"] == pytest.approx(-0.5)


def test_yield_probability():
    run = make_run("θ=0", rows_from([1.0] * 5, yielded=[1, 0, 1, 1, 0]))
    p, se = report.yield_probability(run)
    assert p == pytest.approx(0.6)
    assert se == pytest.approx(np.sqrt(0.6 * 0.4 / 5))
    assert report.yield_probability(make_run("θ=0", [])) == (pytest.approx(np.nan, nan_ok=True),) * 2
    assert report.yield_probability(make_run("θ=0", rows_from([1.0, 1.0], yielded=[1, 1]))) == (1.0, 0.0)


def intersection_runs():
    rng = np.random.default_rng(1)

    def rows(p):
        return rows_from(0.5 + rng.random(20), yielded=rng.random(20) < p)

    return {"θ=0": make_run("θ=0", rows(0.3)),
            "θ=0.5": make_run("θ=0.5", rows(0.5), settings={"theta": 0.5}),
            "θ=1": make_run("θ=1", rows(0.8), settings={"theta": 1.0}),
            "α=150": make_run("α=150", rows(0.4), env={"collision_weight": 150.0}),
            "α=200": make_run("α=200", rows(0.5), env={"collision_weight": 200.0}),
            "λ=0.25": make_run("λ=0.25", rows(0.4), env={"collision_scale": 0.25}),
            "λ=0.3": make_run("λ=0.3", rows(0.5), env={"collision_scale": 0.3})}


def test_fig4_6_sweeps(tmp_path):
    runs = intersection_runs()
    sweeps = report.sweeps(runs)
    assert [v for v, _ in sweeps["θ"]] == [0.0, 0.5, 1.0]
    assert [v for v, _ in sweeps["α"]] == [100.0, 150.0, 200.0]
    assert [v for v, _ in sweeps["λ"]] == [0.2, 0.25, 0.3]
    assert sweeps["α"][0][1] is runs["θ=0"]
    save(report.FIGURES["fig4_6"](runs), tmp_path, "fig4_6")
    only_theta = {"θ=1": runs["θ=1"], "θ=0.5": make_run("θ=0.5", [], settings={"theta": 0.5}),
                  "θ=?": make_run("θ=?", rows_from([1.0]), settings={})}
    assert report.sweeps(only_theta)["α"] == [] and len(report.sweeps(only_theta)["θ"]) == 2
    save(report.FIGURES["fig4_6"](only_theta), tmp_path, "fig4_6_partial")


def fake_episode(steps=70, pedestrians=3, slots=8):
    """A hand-made recorded episode: the robot walks up the y axis, pedestrians cross it, predictions are
    straight lines, padded slots sit at PADDING."""
    dt, t = 0.1, 0.1 * np.arange(steps + 1)
    states = np.stack([np.zeros_like(t), t - 3.0, np.zeros_like(t), np.ones_like(t)], 1)
    env_infos, agent_infos = [], []
    for k in range(1, steps + 1):
        m = k // 4 * 0.4  # measurement time
        now = np.array([[-3.0 + m + i, 1.0 * i] for i in range(pedestrians)])
        history = now[:, None] - 0.4 * np.arange(7, -1, -1)[None, :, None] * np.array([1.0, 0.0])
        env_infos.append({"pedestrians": Measurements(np.arange(pedestrians, dtype=float), history,
                                                      np.full(pedestrians, 8), m),
                          "reference": {"start": np.array([0.0, -3.0]), "start_time": 0.0,
                                        "goal": np.array([0.0, 5.0]), "speed": 1.0},
                          "min_distance": 0.7, "normalized_goal_distance": 0.3})
        pred = np.full((5, HORIZON + 1, 2, slots), PADDING)
        ahead = 0.4 * np.arange(HORIZON + 1)
        for s in range(5):
            pred[s, :, 0, :pedestrians] = now[:, 0] + ahead[:, None] * (1 + 0.1 * s)
            pred[s, :, 1, :pedestrians] = now[:, 1] + ahead[:, None] * 0.05 * (s - 2)
        agent_infos.append({"predictions": pred})
    return {"states": states, "env_infos": env_infos, "agent_infos": agent_infos, "min_distance": 0.7,
            "normalized_goal_distance": 0.3}


def test_fig4_4_fake_episode(tmp_path):
    ep = fake_episode()
    tracks = report.pedestrian_tracks(ep["env_infos"])
    assert sorted(tracks) == [0.0, 1.0, 2.0] and tracks[0.0].shape == (18, 2)  # measurements at 0, 0.4 … 6.8 s
    runs = {"RSSAC θ=0": make_run("RSSAC θ=0", [], episode=ep),
            "RSSAC θ=1": make_run("RSSAC θ=1", [], settings={"theta": 1.0}, episode=ep),
            "unrecorded": make_run("unrecorded", [])}
    fig = report.FIGURES["fig4_4"](runs)
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert titles == ["RSSAC θ=0: min distance 0.70 m, normalised goal distance 0.30",
                      "RSSAC θ=1: min distance 0.70 m, normalised goal distance 0.30"]
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert {"robot at t = 2.0 s", "robot at t = 4.0 s", "robot at t = 6.0 s", "goal"} <= set(legend)
    save(fig, tmp_path, "fig4_4")
    short = {**ep, "states": ep["states"][:6], "env_infos": ep["env_infos"][:5], "agent_infos": ep["agent_infos"][:5]}
    save(report.FIGURES["fig4_4"]({"short": make_run("short", [], episode=short)}), tmp_path, "short")
    save(report.FIGURES["fig4_4"]({"none": make_run("none", [])}), tmp_path, "none")


def test_fig4_4_recorded_rssac_episode(tmp_path):
    import cagefree.agents
    import cagefree.evaluation

    env = gym.make("cagefree/CrowdIntersection-v0", config={"max_steps": 25})
    agent = cagefree.agents.make("rssac", env, num_samples=3, horizon_s=1.2)
    ep = cagefree.evaluation.run_episode(agent, env, seed=0, record=True, max_steps=25)
    env.close()
    run = RunResult("RSSAC θ=0", "rssac", {"theta": 0.0}, "cagefree/CrowdIntersection-v0",
                    dataclasses.asdict(env.unwrapped.params), env.unwrapped.dt, [ep], ep)
    fig = report.FIGURES["fig4_4"]({"RSSAC θ=0": run})
    assert fig.axes[0].get_title().startswith(f"RSSAC θ=0: min distance {ep['min_distance']:.2f} m")
    assert any(t.get_text() == "sampled predictions" for t in fig.axes[0].get_legend().get_texts())
    save(fig, tmp_path, "fig4_4_rssac")
