"""Benchmark and evaluation inputs: names and module references stay in their lane, cached rows are checked,
bad arguments fail before any work, ``!path`` config values, ``--warmup``."""
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

from cagefree import benchmark, evaluation, reports
from cagefree.config import CONFIG_DIR, load_yaml
from test_benchmark import stand_in_row

ROOT = Path(__file__).resolve().parents[1]
RAW = "cagefree/RangeOnlyTracking-v0"


def config(**experiment):
    """A one-experiment config of the random agent on the raw tracking env; ``experiment`` adds keys."""
    return {"env_id": RAW, "reports": "cagefree.reports.target_tracking",
            "experiments": {experiment.pop("name", "a"): {"runs": [{"label": "Random", "agent": "random"}],
                                                          **experiment}}}


def write(tmp_path, cfg, name="cfg.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(cfg))
    return str(path)


@pytest.fixture
def calls(monkeypatch):
    """The evaluation loop replaced by a stand-in that records the label of each call."""
    record = []

    def evaluate(agent, env_id, episodes, seed=0, config=None, n_jobs=None, progress=False, backend="local"):
        record.append(progress)
        return [stand_in_row(env_id, seed + i, float(i), config.get("max_steps", 3)) for i in range(episodes)]

    monkeypatch.setattr(evaluation, "evaluate", evaluate)
    return record


def bench(cfg_path, out, *extra):
    return benchmark.main(["--config", cfg_path, "--episodes", "2", "--max-steps", "3", "--out", str(out), *extra])


def exits(capsys, *args):
    """The stderr of ``bench(*args)``, which must exit with code 2 (argparse's error)."""
    with pytest.raises(SystemExit) as exc:
        bench(*args)
    assert exc.value.code == 2
    return capsys.readouterr().err


def marker_module(tmp_path, monkeypatch, name, body=""):
    """A module ``name`` on sys.path that writes ``<tmp_path>/<name>.imported`` when imported."""
    marker = tmp_path / f"{name}.imported"
    (tmp_path / f"{name}.py").write_text(f"from pathlib import Path\nPath({str(marker)!r}).write_text('x')\n{body}")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    return marker


# 1. Names and module references stay in their lane


@pytest.mark.parametrize("name", ["../../../X", "a/b", "..", ".hidden", "a..b", "", "x y"])
def test_experiment_names_must_be_file_names(tmp_path, calls, capsys, name):
    out = tmp_path / "a" / "b" / "c" / "out"
    err = exits(capsys, write(tmp_path, config(name=name, figure="fig3_1")), out)
    assert "experiment name" in err and repr(name) in err
    assert not calls and not list(tmp_path.rglob("*.png"))
    with pytest.raises(ValueError, match="experiment name"):
        reports.plot(name, lambda runs: None, {}, out)


def test_config_names_stay_in_configs(tmp_path):
    with pytest.raises(ValueError, match="config name '../../x'"):
        load_yaml("../../x")
    assert load_yaml("target_tracking")["env_id"] == "cagefree/RangeOnlyTrackingBelief-v0"


def test_reports_module_outside_cagefree_is_not_imported(tmp_path, monkeypatch, calls, capsys):
    figure = "def f(runs):\n    import matplotlib.pyplot as plt\n    return plt.figure()\nFIGURES = {'f': f}\n"
    marker = marker_module(tmp_path, monkeypatch, "foreign_reports", figure)
    path = write(tmp_path, {**config(figure="f"), "reports": "foreign_reports"})
    err = exits(capsys, path, tmp_path / "out")
    assert "'foreign_reports' is outside cagefree.reports" in err and "--allow-external-modules" in err
    assert not marker.exists() and not calls
    with pytest.raises(ValueError, match="outside cagefree.reports"):
        reports.figure_function("foreign_reports", "f")
    assert not marker.exists()
    assert bench(path, tmp_path / "out", "--allow-external-modules") == 0  # the user's explicit choice
    assert marker.exists() and (tmp_path / "out" / "a.png").exists()


def test_env_id_module_outside_cagefree_is_not_imported(tmp_path, monkeypatch, calls, capsys):
    env_id = "cagefree_test/Foreign-v0"
    register = f"import gymnasium as gym\ngym.register({env_id!r}, entry_point={gym.spec(RAW).entry_point!r})\n"
    marker = marker_module(tmp_path, monkeypatch, "foreign_env", register)
    cfg = config()
    cfg["experiments"]["a"]["runs"][0]["env_id"] = f"foreign_env:{env_id}"
    try:
        err = exits(capsys, write(tmp_path, cfg), tmp_path / "out")
        assert "'foreign_env' is outside cagefree" in err and not marker.exists() and not calls
        for bad in ("os:x", "cagefreex:Y-v0"):
            with pytest.raises(ValueError, match="outside cagefree"):
                benchmark.check_env_id(bad, "here")
        assert benchmark.check_env_id(f"foreign_env:{env_id}", "here", allow_external_modules=True)
        assert marker.exists()
    finally:
        gym.registry.pop(env_id, None)


# 2. Cached entries that parse but are not the run's rows


def test_wrong_cache_entries_are_recomputed(tmp_path, calls):
    path = write(tmp_path, {**config(), "summary_columns": [{"key": "return"}]})
    assert bench(path, tmp_path) == 0
    entry, = (tmp_path / "cache").glob("*.json")
    good = json.loads(entry.read_text())
    for bad in ([{"seed": 0}, {"seed": 1}],                                  # the right seeds, nothing else
                [{**good[0], "return": "abc"}, good[1]],                      # a non-numeric return
                [{**good[0], "worst_entropy_curve": 1.0}, good[1]],           # a curve that is not a list
                [{**good[0], "seed": True}, good[1]],
                {"0": good[0]}):
        entry.write_text(json.dumps(bad))
        with pytest.warns(UserWarning, match="invalid cache entry"):
            assert bench(path, tmp_path) == 0
        assert json.loads(entry.read_text()) == good  # recomputed and rewritten
    assert len(calls) == 6
    assert "| Random | 2 | 0.500 ± 0.500 |" in (tmp_path / "summary.md").read_text()


def test_fresh_rows_fit_the_row_schema():
    env = gym.make(RAW, config={"max_steps": 3})
    metrics = {name: how for name, (_, how) in env.unwrapped.episode_metrics.items()}
    row, = json.loads(json.dumps(evaluation.evaluate("random", RAW, 1, config={"max_steps": 3})))
    assert evaluation.row_problem(row, metrics) is None
    for key, value in [("length", -1), ("return", float("inf")), ("step_time_p95", "0.1"), ("seed", 1.0),
                       ("worst_entropy_curve", ["a"]), ("worst_entropy_final", None)]:
        assert key in evaluation.row_problem({**row, key: value}, metrics)
    assert "lacks ['worst_entropy_t50']" in evaluation.row_problem(
        {k: v for k, v in row.items() if k != "worst_entropy_t50"}, metrics)
    assert evaluation.row_problem({**row, "return": float("nan")}, metrics) is None


# 3. Bad arguments fail before any work


@pytest.mark.parametrize("kwargs, message", [
    ({"seed": 2.5}, "seed must be an integer >= 0"), ({"seed": -1}, "seed must be an integer >= 0"),
    ({"seed": True}, "seed"), ({"seed": 2**32 - 1, "episodes": 2}, "at most 4294967296"),
    ({"episodes": 2.5}, "episodes must be an integer"), ({"episodes": True}, "episodes"),
    ({"episodes": 0}, "from 1 to 1_000_000"), ({"episodes": 10**7}, "from 1 to 1_000_000")])
def test_evaluate_checks_seed_and_episodes_first(kwargs, message):
    built = []

    def factory(env):
        built.append(env)
        raise RuntimeError("no agent")

    with pytest.raises(ValueError, match=message):
        evaluation.evaluate(factory, RAW, **{"episodes": 1, **kwargs})
    assert not built


def test_evaluate_accepts_numpy_integers():
    rows = evaluation.evaluate("random", RAW, np.int64(2), seed=np.uint32(3), config={"max_steps": 2})
    assert [r["seed"] for r in rows] == [3, 4] and type(rows[0]["seed"]) is int


@pytest.mark.parametrize("flag, value, message", [("--episodes", str(10**30), "from 1 to 1_000_000"),
                                                  ("--max-steps", str(10**30), "from 1 to 10_000_000"),
                                                  ("--seed", "-1", "from 0 to"), ("--episodes", "2.5", "integer")])
def test_cli_counts_are_bounded(capsys, flag, value, message):
    with pytest.raises(SystemExit):
        benchmark.parse_args(["--config", "x", flag, value])
    assert message in capsys.readouterr().err


def test_seed_plus_episodes_is_bounded(tmp_path, calls, capsys):
    err = exits(capsys, write(tmp_path, config()), tmp_path, "--seed", str(2**32 - 1))
    assert "at most 4294967296" in err and not calls


def test_unknown_env_id_fails_before_running(tmp_path, calls, capsys, monkeypatch):
    built = []
    monkeypatch.setattr(gym, "make", lambda *a, **k: built.append(a))
    err = exits(capsys, write(tmp_path, {**config(), "env_id": "cagefree/Nope-v0"}), tmp_path)
    assert "unknown env_id 'cagefree/Nope-v0'" in err and RAW in err and not built and not calls


def test_out_dir_that_is_a_file(tmp_path, calls, capsys):
    (tmp_path / "file").write_text("keep")
    for out in (tmp_path / "file", tmp_path / "file" / "sub"):
        assert "is a file, not a folder" in exits(capsys, write(tmp_path, config()), out)
    assert not calls and (tmp_path / "file").read_text() == "keep"


def test_unknown_figure_fails_at_config_load(tmp_path, calls, capsys):
    err = exits(capsys, write(tmp_path, config(figure="nope")), tmp_path / "out")
    assert "figure 'nope' is not in cagefree.reports.target_tracking.FIGURES" in err and "fig3_1" in err
    cfg = config(figure="fig3_1")
    del cfg["reports"]
    assert "has no `reports:`" in exits(capsys, write(tmp_path, cfg), tmp_path / "out")
    assert not calls and not (tmp_path / "out").exists()


# 4. !path values in configs


def test_path_tag_resolves_against_the_config_folder(tmp_path, monkeypatch):
    (tmp_path / "cfg").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "cfg" / "c.yaml").write_text(
        "a: !path sub\nb: !path /abs/x\nc: !path ${CAGEFREE_TEST_DIR:-def}/y\nd: !path $CAGEFREE_TEST_DIR\n"
        "e: {data: !path \"${CAGEFREE_TEST_UNSET:-../up}\"}\nplain: sub\n")
    monkeypatch.chdir(tmp_path / "elsewhere")
    monkeypatch.setenv("CAGEFREE_TEST_DIR", "/data")
    monkeypatch.delenv("CAGEFREE_TEST_UNSET", raising=False)
    base = (tmp_path / "cfg").resolve()
    assert load_yaml(tmp_path / "cfg" / "c.yaml") == {
        "a": str(base / "sub"), "b": "/abs/x", "c": "/data/y", "d": "/data", "e": {"data": str(base.parent / "up")},
        "plain": "sub"}
    monkeypatch.setenv("CAGEFREE_TEST_DIR", "rel")
    assert load_yaml(tmp_path / "cfg" / "c.yaml")["c"] == str(base / "rel" / "y")
    monkeypatch.delenv("CAGEFREE_TEST_DIR")
    (tmp_path / "cfg" / "d.yaml").write_text("c: !path ${CAGEFREE_TEST_DIR:-def}/y\n")
    assert load_yaml(tmp_path / "cfg" / "d.yaml")["c"] == str(base / "def" / "y")
    with pytest.raises(ValueError, match="CAGEFREE_TEST_DIR is not set"):
        load_yaml(tmp_path / "cfg" / "c.yaml")
    (tmp_path / "cfg" / "e.yaml").write_text("a: !path [1, 2]\n")
    with pytest.raises(ValueError, match="!path expects a string"):
        load_yaml(tmp_path / "cfg" / "e.yaml")


def test_crowd_data_dir_does_not_depend_on_the_working_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("CAGEFREE_DATA", raising=False)
    monkeypatch.chdir(tmp_path)
    expected = (ROOT.parent / "shared" / "data" / "eth_ucy").resolve()
    assert Path(load_yaml("crowd_navigation")["env"]["data_dir"]) == expected
    assert Path(load_yaml(ROOT / "configs" / "crowd_navigation.yaml")["env"]["data_dir"]) == expected  # the symlink
    monkeypatch.setenv("CAGEFREE_DATA", str(tmp_path / "mine"))
    assert load_yaml("crowd_navigation")["env"]["data_dir"] == str(tmp_path / "mine")
    assert (CONFIG_DIR / "crowd_navigation.yaml").read_text().count("!path") == 1


# 5. --warmup


def test_warmup_builds_each_run_and_acts_once(tmp_path, calls, monkeypatch, capsys):
    from cagefree import agents

    acts = []
    build = agents.build

    def counting(name, env, settings):
        agent = build(name, env, settings)
        act = agent.act
        agent.act = lambda obs, info=None: acts.append(name) or act(obs, info)
        return agent

    monkeypatch.setattr(agents, "build", counting)
    cfg = config()
    cfg["experiments"]["a"]["runs"] += [{"label": "Random 2", "agent": "random", "env": {"num_targets": 2}},
                                        {"label": "Random again", "agent": "random"}]  # shares the first run
    assert bench(write(tmp_path, cfg), tmp_path, "--warmup") == 0
    err = capsys.readouterr().err
    assert "warmup Random:" in err and "warmup Random 2:" in err and "Random again" not in err
    assert acts == ["random", "random"] and len(calls) == 2


def test_threads_option_sets_xla_and_torch_threads_for_workers():
    """--threads reaches the spawned workers through the environment (XLA_FLAGS, OMP_NUM_THREADS)."""
    code = ("import os; from cagefree.benchmark import parse_args; from cagefree.jax_setup import use_threads; "
            "_, a = parse_args(['--config', 'x', '--threads', '3']); use_threads(a.threads); "
            "print(os.environ['XLA_FLAGS'], os.environ['OMP_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["intra_op_parallelism_threads=3", "3"]
    with pytest.raises(SystemExit):
        benchmark.parse_args(["--config", "x", "--threads", "0"])
