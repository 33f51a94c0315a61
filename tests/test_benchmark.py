"""The benchmark script: scenario configs end to end, and (with a stand-in evaluation loop) the generic parts:
columns, env ids, the cache, --sb3, --set and Ctrl-C."""
import csv
import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import cagefree
from cagefree import evaluation
from cagefree.benchmark import main, parse_overrides

ROOT = Path(__file__).resolve().parents[1]
BELIEF, RAW = "cagefree/RangeOnlyTrackingBelief-v0", "cagefree/RangeOnlyTracking-v0"
CONFIG = {
    "env_id": BELIEF,
    "env": {},
    "agents": {"ilqg": {"horizon_steps": 5}},
    "summary_columns": [{"key": "return", "title": "return after {final_time:g} s", "format": "mean_std", "digits": 1}],
    "experiments": {
        "a": {"columns": [{"key": "length", "title": "steps", "format": "median", "digits": 0}],
              "runs": [{"label": "iLQG", "agent": "ilqg"}, {"label": "Random", "agent": "random"}]},
        "b": {"env_id": RAW, "env": {"num_targets": 4},
              "runs": [{"label": "Random raw", "agent": "random"},
                       {"label": "Random belief", "agent": "random", "env_id": BELIEF}]},
    },
}


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def write_config(tmp_path, config=CONFIG, name="custom.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(config, allow_unicode=True))
    return str(path)


class _Calls(list):
    backends: list


def stand_in_row(env_id, seed, ret, length):
    """An episode row with every key ``run_episode`` gives (the env class's episode metrics included)."""
    from gymnasium.envs.registration import load_env_creator

    spec = gym.spec(env_id)  # a belief id's entry point builds its POMDP's env, whose class holds the metrics
    metrics = load_env_creator(gym.spec(spec.kwargs.get("pomdp_id", env_id)).entry_point).episode_metrics
    return {"seed": seed, "return": ret, "length": length, "step_time_median": 0.01, "step_time_p95": 0.02,
            "first_step_time": 0.5, **{name: [0.0] * length if how == "curve" else 0.0
                                       for name, (_, how) in metrics.items()}}


@pytest.fixture
def calls(monkeypatch):
    """Replace the evaluation loop by a stand-in that records (label, env id, env config) per call (and
    (backend, n_jobs) in ``record.backends``)."""
    record, backends = _Calls(), []
    record.backends = backends

    def evaluate(agent, env_id, episodes, seed=0, config=None, n_jobs=None, progress=False, backend="local"):
        record.append((progress, env_id, config))
        backends.append((backend, n_jobs))
        return [stand_in_row(env_id, seed + i, float(i), config.get("max_steps", 3)) for i in range(episodes)]

    monkeypatch.setattr(evaluation, "evaluate", evaluate)
    return record


def bench(config, out, *extra):
    return main(["--config", config, "--episodes", "2", "--max-steps", "3", "--out", str(out), *extra])


def test_covariance_ellipse_without_matplotlib():
    code = ("import sys, numpy as np; import cagefree.envs.rendering; from cagefree.geometry import covariance_ellipse;"
            "p = covariance_ellipse(np.array([1., 2.]), np.array([[2., .5], [.5, 1.]]), 9.21, 30);"
            "print(p.shape, 'matplotlib' in sys.modules, 'cagefree.reports' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert out.split() == ["(30,", "2)", "False", "False"]  # rendering needs neither reports nor matplotlib
    from cagefree.geometry import covariance_ellipse

    cov = np.array([[2.0, 0.5], [0.5, 1.0]])
    d = covariance_ellipse(np.array([1.0, 2.0]), cov, 9.21, 30) - [1.0, 2.0]
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d), 9.21, rtol=1e-9)


def test_benchmark_pedestrian_crossing(tmp_path):
    assert main(["--config", "pedestrian_crossing", "--episodes", "2", "--max-steps", "4", "--out", str(tmp_path),
                 "--experiments", "table5_1,fig5_4,fig5_5,fig5_2",  # table5_2 (no figure) only adds runs
                 "--set", "rat_ilqr.cem_iterations=1", "--set", "rat_ilqr.num_samples=6", "--set", "rat_ilqr.num_elite=2",
                 "--set", "pets.num_particles=4", "--set", "pets.cem_iterations=2"]) == 0
    for name in ("episodes.csv", "summary.md", "table5_1.png", "fig5_4.png", "fig5_5.png", "fig5_2.png"):
        assert (tmp_path / name).exists(), name
    summary = (tmp_path / "summary.md").read_text()
    assert "RAT iLQR d=32.02" in summary and "iLEQG theta_max" in summary and "θ*/θ_max" in summary
    assert "2 episodes of 4 steps (0.4 s)" in summary and "| collisions |" in summary
    rows = read_csv(tmp_path / "episodes.csv")
    assert len(rows) == 2 * 7  # seven distinct runs, shared between experiments
    assert np.isfinite(float(rows[0]["min_separation"]))
    assert json.loads(rows[0]["settings"])["horizon_steps"] == 20  # resolved settings, YAML defaults included


def test_benchmark_highway_config(tmp_path):
    pytest.importorskip("highway_env")
    assert main(["--config", "highway", "--episodes", "1", "--max-steps", "2", "--out", str(tmp_path),
                 "--experiments", "intersection", "--env", "vehicles=2", "--env", "reference_points=3",
                 "--set", "ilqg.max_iterations=3", "--set", "rat_ilqr.max_iterations=3",
                 "--set", "rat_ilqr.cem_iterations=1", "--set", "rat_ilqr.num_samples=2", "--set", "rat_ilqr.num_elite=1",
                 "--set", "pets.num_particles=2", "--set", "pets.cem_iterations=1"]) == 0
    assert (tmp_path / "intersection.png").exists()
    summary = (tmp_path / "summary.md").read_text()
    assert "RAT iLQR" in summary and "| crashes |" in summary and "highway-env return" in summary


def test_benchmark_tracking_config(tmp_path):
    assert main(["--config", "target_tracking", "--episodes", "2", "--max-steps", "5", "--out", str(tmp_path),
                 "--set", "mcts_dpw.n_iterations=3", "--set", "mcts_dpw.depth=2", "--set", "sacbp.num_samples=2"]) == 0
    for name in ("episodes.csv", "summary.md", "fig3_1.png", "fig3_2.png"):
        assert (tmp_path / name).exists(), name
    summary = (tmp_path / "summary.md").read_text()
    assert "MCTS-DPW" in summary and "t=1 s (final)" in summary and "t=200" not in summary


def test_benchmark_manipulation_config(tmp_path):
    assert main(["--config", "manipulation", "--episodes", "1", "--max-steps", "3", "--out", str(tmp_path),
                 "--set", "mcts_dpw.n_iterations=4", "--set", "mcts_dpw.depth=2", "--set", "sacbp.num_samples=2",
                 "--set", "sacbp.horizon_s=0.4", "--set", "belief_ilqg.horizon_steps=3",
                 "--set", "belief_ilqg.max_evaluations=2", "--set", "belief_ilqg.cache='off'"]) == 0
    for name in ("episodes.csv", "summary.md", "fig3_3.png", "single_runs.png"):
        assert (tmp_path / name).exists(), name
    summary = (tmp_path / "summary.md").read_text()
    assert "Position controller" in summary and "t=0.6 s (final)" in summary


def test_columns_env_ids_and_config_agents(tmp_path, calls):
    assert bench(write_config(tmp_path), tmp_path) == 0
    summary = (tmp_path / "summary.md").read_text()
    a, b = summary.split("## b")
    assert "| run | episodes | return after 0.6 s | steps |" in a and "| iLQG | 2 | 0.5 ± 0.5 | 3 |" in a
    assert "| run | episodes | return after 0.6 s |\n" in b and "2 episodes of 3 steps (0.6 s)" in b
    assert {(label, env_id) for label, env_id, _ in calls} == {
        ("iLQG", BELIEF), ("Random", BELIEF), ("Random raw", RAW), ("Random belief", BELIEF)}
    rows = {r["label"]: r for r in read_csv(tmp_path / "episodes.csv")}
    settings = json.loads(rows["iLQG"]["settings"])
    assert settings["horizon_steps"] == 5 and settings["theta"] == 0.0  # the custom file's agents:, dataclass defaults
    assert rows["Random raw"]["env_id"] == RAW and json.loads(rows["Random raw"]["env"])["num_targets"] == 4


def test_cache_follows_yaml_defaults_and_version(tmp_path, calls, monkeypatch):
    config = write_config(tmp_path)
    bench(config, tmp_path / "out")
    assert len(calls) == 4
    bench(config, tmp_path / "out")
    assert len(calls) == 4  # all cached
    changed = json.loads(json.dumps(CONFIG))
    changed["agents"]["ilqg"]["horizon_steps"] = 6
    bench(write_config(tmp_path, changed), tmp_path / "out")
    assert [c[0] for c in calls[4:]] == ["iLQG"]
    monkeypatch.setattr(cagefree, "__version__", "9.9")
    bench(config, tmp_path / "out")
    assert len(calls) == 9
    bench(config, tmp_path / "out", "--no-cache")
    assert len(calls) == 13


def test_corrupt_cache_entry_warns_and_recomputes(tmp_path, calls):
    config = write_config(tmp_path)
    bench(config, tmp_path)
    entries = sorted((tmp_path / "cache").glob("*.json"))
    assert len(entries) == 4 and not list((tmp_path / "cache").glob("*.tmp"))
    entries[0].write_text('[{"seed": 0, "ret')
    entries[1].write_text(json.dumps([{"seed": 5}, {"seed": 6}]))
    with pytest.warns(UserWarning, match="invalid cache entry"):
        assert bench(config, tmp_path) == 0
    assert len(calls) == 6
    assert json.loads(entries[0].read_text())[1]["seed"] == 1


def _fake_zip(path, content: str) -> None:
    """A file that passes the benchmark's early model check (a zip with a ``data`` entry); never loaded here."""
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps({"content": content}))


def test_sb3_models_join_experiments_of_their_env_id(tmp_path, calls, capsys):
    model = tmp_path / "model_ppo.zip"
    _fake_zip(model, "weights v1")
    (tmp_path / "model_ppo.json").write_text(json.dumps({"env_id": RAW, "env_config": {}, "algo": "ppo",
                                                         "timesteps": 10, "seed": 0}))
    config = write_config(tmp_path)
    bench(config, tmp_path / "out", "--sb3", f"PPO={model}")
    sb3 = [c for c in calls if c[0] == "PPO"]
    assert sb3 == [("PPO", RAW, {"num_targets": 4, "max_steps": 3})]  # experiment b's env, not a's
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "PPO" not in summary.split("## b")[0] and "| PPO |" in summary.split("## b")[1]
    ppo = next(r for r in read_csv(tmp_path / "out" / "episodes.csv") if r["label"] == "PPO")
    assert json.loads(ppo["settings"]) == {"path": str(model), "algo": "ppo", "deterministic": True, "sha256": None}

    bench(config, tmp_path / "out", "--sb3", f"PPO={model}")
    _fake_zip(model, "weights v2")  # retrained at the same path
    bench(config, tmp_path / "out", "--sb3", f"PPO={model}")
    assert [c[0] for c in calls].count("PPO") == 2 and len(calls) == 6

    bare = tmp_path / "bare.zip"
    _fake_zip(bare, "no metadata")
    bench(config, tmp_path / "out", "--sb3", f"Bare={bare}@{BELIEF}")
    assert [c[:2] for c in calls if c[0] == "Bare"] == [("Bare", BELIEF)] * 2  # in a and in b (other env)
    for args in ([f"Bare={bare}"], [f"PPO={model}", "--experiments", "a"]):
        with pytest.raises(SystemExit) as exc:
            bench(config, tmp_path / "out", "--sb3", *args)
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "LABEL=PATH@ENV_ID" in err and f"trained on {RAW}" in err


def test_set_values_are_yaml_scalars():
    assert parse_overrides(["sb3.deterministic=False", "sb3.algo=td3", "a.n=2", "a.x=0.5", "a.l=[1, 2]"]) == {
        "sb3": {"deterministic": False, "algo": "td3"}, "a": {"n": 2, "x": 0.5, "l": [1, 2]}}
    with pytest.raises(ValueError, match="AGENT.KEY=VALUE"):
        parse_overrides(["horizon_steps=3"])


@pytest.mark.parametrize("item, message", [("nope.horizon_steps=3", r"\['nope'\].*\['ilqg', 'random'\]"),
                                           ("ilqg.nope=3", r"allowed keys are .*'horizon_steps'"),
                                           ("ilqg=3", "AGENT.KEY=VALUE")])
def test_set_errors_exit_cleanly(tmp_path, calls, capsys, item, message):
    with pytest.raises(SystemExit) as exc:
        bench(write_config(tmp_path), tmp_path, "--set", item)
    assert exc.value.code == 2 and re.search(message, capsys.readouterr().err)
    assert not calls


def test_ctrl_c_writes_partial_results_and_keeps_finished_runs_cached(tmp_path, calls, monkeypatch, capsys):
    class Interrupted(KeyboardInterrupt):  # what evaluation.EvaluationInterrupted carries
        def __init__(self, rows):
            super().__init__()
            self.rows = rows

    stand_in = evaluation.evaluate

    def interrupt_second(agent, env_id, episodes, seed=0, config=None, n_jobs=None, progress=False, backend="local"):
        if len(calls) == 1:
            raise Interrupted([{"seed": seed, "return": -1.0, "length": 1}])
        return stand_in(agent, env_id, episodes, seed, config, n_jobs, progress, backend)

    monkeypatch.setattr(evaluation, "evaluate", interrupt_second)
    config = write_config(tmp_path)
    assert bench(config, tmp_path) == 130
    assert "interrupted" in capsys.readouterr().err
    rows = read_csv(tmp_path / "episodes.partial.csv")
    assert [(r["label"], r["seed"]) for r in rows] == [("iLQG", "0"), ("iLQG", "1"), ("Random", "0")]
    assert "1 of 4 runs finished" in (tmp_path / "summary.partial.md").read_text()
    assert len(list((tmp_path / "cache").iterdir())) == 1 and not (tmp_path / "summary.md").exists()
    monkeypatch.setattr(evaluation, "evaluate", stand_in)
    assert bench(config, tmp_path) == 0
    assert [c[0] for c in calls] == ["iLQG", "Random", "Random raw", "Random belief"]


def test_max_episodes_env_overrides_and_data_fingerprint(tmp_path, calls, monkeypatch):
    config = json.loads(json.dumps(CONFIG))
    config["experiments"]["a"]["runs"][1]["max_episodes"] = 1
    path = write_config(tmp_path, config)
    assert main(["--config", path, "--episodes", "2", "--out", str(tmp_path / "o"), "--experiments", "a"]) == 0
    rows = read_csv(tmp_path / "o" / "episodes.csv")
    assert [r["label"] for r in rows].count("Random") == 1 and [r["label"] for r in rows].count("iLQG") == 2
    from cagefree.envs.target_tracking import RangeOnlyTrackingEnv

    monkeypatch.setattr(RangeOnlyTrackingEnv, "data_fingerprint", "a" * 64, raising=False)
    assert main(["--config", path, "--episodes", "2", "--out", str(tmp_path / "o"), "--experiments", "a"]) == 0
    assert len(calls) == 4  # the fingerprint is part of the cache key: both runs recomputed
    config["experiments"]["a"]["runs"][1]["max_episodes"] = 0
    with pytest.raises(SystemExit):
        main(["--config", write_config(tmp_path, config), "--out", str(tmp_path / "p")])
    with pytest.raises(SystemExit):
        main(["--config", path, "--env", "novalue", "--out", str(tmp_path / "p")])


def test_env_overrides_reach_every_run(tmp_path, calls):
    assert bench(write_config(tmp_path), tmp_path, "--env", "num_targets=3", "--experiments", "b") == 0
    assert all(config["num_targets"] == 3 for _, _, config in calls)


def test_benchmark_crowd_navigation_config(tmp_path):
    data = ROOT.parent / "shared" / "data" / "eth_ucy"
    fast = ["--set", "rssac.num_samples=2", "--set", "rssac.horizon_s=0.8"]
    if data.is_dir():
        fast += ["--set", "nominal_search.num_samples=2", "--set", "nominal_search.horizon_s=0.8",
                 "--set", "exhaustive_search.depth=1", "--set", "exhaustive_search.num_samples=2"]
    else:  # without the ETH/UCY files only the intersection experiment can run
        fast += ["--experiments", "fig4_6"]
    assert main(["--config", "crowd_navigation", "--episodes", "1", "--max-steps", "2", "--out", str(tmp_path),
                 "--env", f"data_dir={data}", *fast]) == 0
    summary = (tmp_path / "summary.md").read_text()
    assert "yielded" in summary and (tmp_path / "fig4_6.png").exists()
    if data.is_dir():
        assert "BIC / UNIV" in summary and (tmp_path / "fig4_2.png").exists() and (tmp_path / "fig4_4.png").exists()


def test_describe_gives_ranges_when_runs_differ():
    from cagefree.reports import RunResult, describe

    def run(n, length):
        return RunResult("x", "a", {}, "id", {}, 0.1, [{"length": length}] * n)

    assert describe({"a": run(2, 4)}) == "2 episodes of 4 steps (0.4 s)"
    assert describe({"a": run(30, 100), "b": run(100, 200)}) == "30–100 episodes of 100–200 steps (10–20 s)"


def test_backend_and_n_jobs_reach_evaluate(tmp_path, calls):
    assert bench(write_config(tmp_path), tmp_path) == 0
    assert set(calls.backends) == {("local", None)}
    assert bench(write_config(tmp_path), tmp_path / "ray", "--backend", "ray", "--n-jobs", "3") == 0
    assert set(calls.backends[-2:]) == {("ray", 3)}  # (the config's 4 runs share 2 computations)


def test_failed_episodes_write_partial_results_and_errors(tmp_path, calls, monkeypatch, capsys):
    stand_in = evaluation.evaluate

    def fail_second(agent, env_id, episodes, seed=0, config=None, n_jobs=None, progress=False, backend="local"):
        if len(calls) == 1:
            error = {"seed": seed + 1, "error": "ValueError: planted", "traceback": "Traceback ..."}
            raise evaluation.EvaluationFailed([{"seed": seed, "return": -1.0, "length": 1}], [error])
        return stand_in(agent, env_id, episodes, seed, config, n_jobs, progress, backend)

    monkeypatch.setattr(evaluation, "evaluate", fail_second)
    assert bench(write_config(tmp_path), tmp_path) == 1
    assert "seed 1: ValueError: planted" in capsys.readouterr().err
    assert json.loads((tmp_path / "errors.json").read_text())[0]["seed"] == 1
    rows = read_csv(tmp_path / "episodes.partial.csv")
    assert [r["seed"] for r in rows] == ["0", "1", "0"]
    assert "Failed: 1 of" in (tmp_path / "summary.partial.md").read_text()
    assert len(list((tmp_path / "cache").iterdir())) == 1 and not (tmp_path / "summary.md").exists()
