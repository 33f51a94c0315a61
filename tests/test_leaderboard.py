"""cagefree leaderboard: the configs' `leaderboard:` sections, a tiny run end to end (Markdown, PNG, cache),
shipped RL baselines joining the table, and that the module stays generic."""
import copy
import json
import re
import sys
import types
from pathlib import Path

import pytest
import yaml

from cagefree import agents, evaluation, leaderboard
from cagefree.config import load_yaml

ROOT = Path(__file__).resolve().parents[1]
PC = "cagefree/PedestrianCrossing-v0"
SCENARIOS = {"pedestrian_crossing", "target_tracking", "manipulation", "crowd_navigation", "motion_communication",
             "highway"}


def tiny_config(**section):
    """The pedestrian-crossing config with a cheap leaderboard section (iLQG with a short horizon, random)."""
    cfg = copy.deepcopy(load_yaml("pedestrian_crossing"))
    cfg["agents"]["ilqg"] = {"theta": 0.0, "horizon_steps": 5}
    cfg["leaderboard"] = {"env": {"kl": 32.02},
                          "metric": {"key": "min_separation", "title": "min sep", "better": "higher"},
                          "runs": [{"label": "iLQG", "agent": "ilqg"}, {"label": "Random", "agent": "random"}],
                          "quick": {"episodes": 1, "max_steps": 4}, "full": {"episodes": 2, "max_steps": None},
                          **section}
    return cfg


def write(tmp_path, cfg, name="tiny.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(cfg, allow_unicode=True))
    return str(path)


def test_every_scenario_has_a_valid_section():
    assert set(leaderboard.scenario_names()) == SCENARIOS
    for name in SCENARIOS:
        section = leaderboard.check_section(load_yaml(name), name)
        assert section.metric.better in ("higher", "lower") and section.runs
        assert section.modes["quick"]["max_steps"] is not None  # --quick must stay short


def test_shipped_metric_keys_are_episode_row_keys():
    import gymnasium as gym

    for name in SCENARIOS:
        section = leaderboard.check_section(load_yaml(name), name)
        env = gym.make(section.env_id, config={k: v for k, v in section.env.items()})
        metrics = dict(env.unwrapped.episode_metrics)
        env.close()
        keys = [*evaluation.ROW_KEYS, "is_success", *(k for k, (_, how) in metrics.items() if how != "curve")]
        assert section.metric.key in keys, (name, section.metric.key)


@pytest.mark.parametrize("change, message", [
    ({"metric": {"key": "min_separation", "better": "up"}}, "'up'"),
    ({"metric": {"title": "no key", "better": "higher"}}, "needs `key:`"),
    ({"runs": [{"label": "X", "agent": "no_such_planner"}]}, "'no_such_planner'"),
    ({"runs": [{"label": "X", "agent": "random", "setings": {}}]}, "'setings'"),
    ({"runs": [{"label": "X", "agent": "random"}, {"label": "X", "agent": "ilqg"}]}, "'X' is used twice"),
    ({"quick": {"episodes": 0}}, "quick.episodes"),
    ({"full": {"episodes": 2, "max_steps": 1.5}}, "full.max_steps"),
    ({"quick": {"max_steps": 3}}, "quick needs `episodes:`"),
    ({"metrics": {}}, "'metrics'"),
    ({"env_id": "cagefree/NoSuchEnv-v0"}, "'cagefree/NoSuchEnv-v0'"),
])
def test_bad_sections_raise_naming_the_value(change, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        leaderboard.check_section(tiny_config(**change), "tiny")


def test_bad_metric_key_exits_2_naming_it(tmp_path, capsys):
    path = write(tmp_path, tiny_config(metric={"key": "min_separaton", "better": "higher"}))
    with pytest.raises(SystemExit) as exc:
        leaderboard.main(["--scenarios", path, "--out", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "'min_separaton'" in err and "min_separation" in err
    assert not (tmp_path / "out").exists()  # checked before anything ran


def table_rows(text):
    """The cells of every ranked table row: [rank, agent, metric, episodes, real-time factor, env steps trained]."""
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()
            if re.match(r"\| \d+ \|", line)]


def test_tiny_run_writes_table_and_figure_and_reuses_the_cache(tmp_path, monkeypatch, capsys):
    path = write(tmp_path, tiny_config())
    out, cache = tmp_path / "out", tmp_path / "cache"
    argv = ["--scenarios", path, "--out", str(out), "--cache-dir", str(cache)]
    seeds = []
    real = evaluation.evaluate

    def spy(*args, **kwargs):
        seeds.append(kwargs["seed"])
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluation, "evaluate", spy)
    assert leaderboard.main(argv) == 0
    text = (out / "leaderboard.md").read_text()
    assert text == capsys.readouterr().out.rstrip("\n") + "\n"  # printed too
    assert "## tiny" in text and "| min sep (mean ± s.e.) |" in text and "cagefree leaderboard --scenarios" in text
    rows = table_rows(text)
    assert sorted(r[1] for r in rows) == ["Random", "iLQG"]
    assert all(r[3] == "1" for r in rows)  # episodes
    assert float(rows[0][4]) > 0  # real-time factor: median step time / dt
    assert seeds == [leaderboard.HELD_OUT_SEED] * 2
    png = (out / "leaderboard.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"

    def fail(*args, **kwargs):
        raise AssertionError("the second run computed an episode")

    monkeypatch.setattr(evaluation, "evaluate", fail)
    assert leaderboard.main(argv) == 0
    assert table_rows((out / "leaderboard.md").read_text()) == rows
    monkeypatch.setattr(evaluation, "evaluate", spy)  # another episode count is another cache entry
    assert leaderboard.main([*argv, "--episodes", "2"]) == 0 and len(seeds) == 4
    assert all(r[3] == "2" for r in table_rows((out / "leaderboard.md").read_text()))


def test_ranking_follows_better():
    section = leaderboard.check_section(tiny_config(), "tiny")
    entries = [leaderboard.Entry(label, False, [{"min_separation": v}], 0.1) for label, v in
               (("a", 1.0), ("b", float("nan")), ("c", 3.0))]
    board = leaderboard.Board(section, entries, 1, 4)
    assert [e.label for e in leaderboard.ranked(board)] == ["c", "a", "b"]
    lower = leaderboard.Board(leaderboard.check_section(tiny_config(metric={"key": "x", "better": "lower"}), "t"),
                              [leaderboard.Entry(e.label, False, [{"x": r["min_separation"]} for r in e.rows], 0.1)
                               for e in entries], 1, 4)
    assert [e.label for e in leaderboard.ranked(lower)] == ["a", "c", "b"]
    assert leaderboard.mean_se([1.0, 3.0]) == (2.0, 1.0, 2)


@pytest.fixture(scope="module")
def ppo_zip(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    from cagefree.training import train

    _, path = train(PC, "ppo", timesteps=256, out=tmp_path_factory.mktemp("ppo"), progress=False)
    return path


def patch_baselines(monkeypatch, mapping):
    """``cagefree.baselines.shipped`` returns the policies of ``mapping`` ((env id, algo) -> zip, trained on the
    default config; a stand-in module where there is none)."""
    try:
        from cagefree import baselines
    except ImportError:
        baselines = types.ModuleType("cagefree.baselines")
        monkeypatch.setitem(sys.modules, "cagefree.baselines", baselines)
    monkeypatch.setattr(baselines, "shipped", lambda: [({"env_id": e, "algo": a, "env_config": {}}, path)
                                                       for (e, a), path in mapping.items()], raising=False)


@pytest.fixture(autouse=True)
def no_shipped_baselines(monkeypatch):
    """No shipped baselines unless a test patches some in: the tables hold exactly the configured runs."""
    patch_baselines(monkeypatch, {})


def test_shipped_baselines_join_the_table(tmp_path, monkeypatch, ppo_zip):
    from cagefree.agents.sb3 import SB3Agent

    patch_baselines(monkeypatch, {(PC, "ppo"): ppo_zip, ("cagefree/HighwayFast-v0", "sac"): tmp_path / "other.zip"})
    built = []

    def ppo(env, path=None):
        built.append(env.unwrapped.params.kl)
        assert path == str(ppo_zip)
        return SB3Agent.load(path, env=env)

    monkeypatch.setitem(agents.REGISTRY, "ppo", ppo)
    cfg = tiny_config(runs=[{"label": "Random", "agent": "random"}])
    out = tmp_path / "out"
    argv = ["--scenarios", write(tmp_path, cfg), "--out", str(out), "--cache-dir", str(tmp_path / "cache")]
    assert leaderboard.main(argv) == 0
    rows = {r[1]: r for r in table_rows((out / "leaderboard.md").read_text())}
    assert set(rows) == {"Random", "PPO (RL baseline)"}  # the other env id's baseline stays out
    trained = json.loads(ppo_zip.with_suffix(".json").read_text())["timesteps"]  # SB3 rounds 256 up to a rollout
    assert rows["PPO (RL baseline)"][5] == f"{trained:,}" and rows["Random"][5] == ""  # env steps trained (sidecar)
    assert built == [32.02]  # made by agents.make("ppo", env) on the leaderboard's env

    labels, real = [], evaluation.evaluate
    monkeypatch.setattr(evaluation, "evaluate", lambda *a, **k: labels.append(k["progress"]) or real(*a, **k))
    sidecar = ppo_zip.with_suffix(".json")
    sidecar.write_text(sidecar.read_text().replace(f'"timesteps": {trained}', '"timesteps": 300'))
    assert leaderboard.main(argv) == 0
    assert labels == ["PPO (RL baseline)"]  # the changed sidecar is a new cache key; Random's entry is reused
    assert {r[1]: r for r in table_rows((out / "leaderboard.md").read_text())}["PPO (RL baseline)"][5] == "300"


def test_an_unregistered_algo_is_left_out_with_a_warning(tmp_path, monkeypatch):
    patch_baselines(monkeypatch, {(PC, "td3"): tmp_path / "m.zip"})
    with pytest.warns(UserWarning, match="no agent is registered as 'td3'"):
        _, runs, files, trained, _, _ = leaderboard.plan(write(tmp_path, tiny_config()), "quick")
    assert [r.label for r in runs] == ["iLQG", "Random"] and files == {} and trained == {}


def test_no_baselines_module_means_none(monkeypatch):
    import cagefree

    monkeypatch.delattr(cagefree, "baselines", raising=False)  # imported by an earlier test
    monkeypatch.setitem(sys.modules, "cagefree.baselines", None)  # import raises ImportError
    assert leaderboard.available_baselines(PC) == []


def test_leaderboard_names_no_scenario():
    pattern = re.compile(r"pedestrian|tracking|crossing|manipulat|crowd|highway|communication|fig\d|table\d|\bkl|"
                         r"theta|θ|entropy|collision|cagefree/\w+-v\d", re.I)
    found = pattern.findall((ROOT / "cagefree" / "leaderboard.py").read_text())
    assert not found, sorted(set(found))


def test_also_columns_are_checked_and_shown(tmp_path):
    with pytest.raises(ValueError, match="leaderboard.also key 'bogus' is not an episode row key"):
        leaderboard.plan(write(tmp_path, tiny_config(also=[{"key": "bogus"}])), "quick")
    with pytest.raises(ValueError, match=r"also\[0\]: unknown key"):
        leaderboard.check_section(tiny_config(also=[{"key": "collision", "better": "lower"}]), "tiny")
    out = tmp_path / "out"
    cfg = tiny_config(runs=[{"label": "Random", "agent": "random"}],
                      also=[{"key": "collision", "title": "collision rate", "digits": 2}])
    assert leaderboard.main(["--scenarios", write(tmp_path, cfg), "--out", str(out), "--cache-dir",
                             str(tmp_path / "cache")]) == 0
    text = (out / "leaderboard.md").read_text()
    assert "| env steps trained | training seeds' final return (mean ± std) | collision rate |" in text
    assert len(table_rows(text)[0]) == 8 and re.fullmatch(r"[01]\.00", table_rows(text)[0][7])


def test_a_baseline_row_reports_every_training_seed_not_the_best():
    meta = {"curve": {"seeds": [0, 1, 2], "returns": [[-5.0, -1.0], [-6.0, -2.0], [-7.0, -6.0]]}}
    assert leaderboard.final_seed_returns(meta) == (-1.0, -2.0, -6.0)
    assert leaderboard.final_seed_returns({}) == () and leaderboard.final_seed_returns({"curve": {"returns": 3}}) == ()
    entry = leaderboard.Entry("PPO (RL baseline)", True, [{"metric": 1.0}], 0.1, 100, (-1.0, -2.0, -6.0))
    board = leaderboard.Board(leaderboard.check_section(tiny_config(), "tiny"), [entry], 1, None)
    assert "-3 ± 2.2 (3 seeds)" in leaderboard.table(board)
