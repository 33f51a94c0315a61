"""The cagefree console command: its listing, exit codes, lazy dispatch of every subcommand, python -m cagefree
and the scripts/ wrappers."""
import subprocess
import sys
from pathlib import Path

import pytest

from cagefree import cli

ROOT = Path(__file__).resolve().parents[1]


def test_help_lists_every_command_on_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert set(cli.COMMANDS) == {"leaderboard", "benchmark", "train", "latency", "predictors"}
    for name, (_, help_text) in cli.COMMANDS.items():
        assert any(line.split()[:1] == [name] and help_text in line for line in out.splitlines()), (name, out)


@pytest.mark.parametrize("argv", [[], ["bogus"], ["--bogus"], ["-x", "benchmark"]])
def test_no_or_unknown_command_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert "usage: cagefree" in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_each_command_forwards_the_rest_to_its_target(name, monkeypatch):
    called = []

    def load(target):
        called.append(target)
        return lambda argv: called.append(argv) or 7

    monkeypatch.setattr(cli, "load", load)
    assert cli.main([name, "--help", "x", "--", "-y"]) == 7
    assert called == [cli.COMMANDS[name][0], ["--help", "x", "--", "-y"]]


def test_train_dispatches_to_training_cli_lazily(monkeypatch):
    """``train`` names ``cagefree.training.cli:main`` and imports it only when it runs (a stand-in module here)."""
    import types

    assert cli.COMMANDS["train"][0] == "cagefree.training.cli:main"
    seen = []
    fake = types.ModuleType("fake_training_cli")
    fake.main = lambda argv: seen.append(argv)  # returns None: exit status 0
    monkeypatch.setitem(sys.modules, "fake_training_cli", fake)
    monkeypatch.setitem(cli.COMMANDS, "train", ("fake_training_cli:main", "train"))
    assert cli.main(["train", "--algo", "ppo"]) == 0 and seen == [["--algo", "ppo"]]


def test_a_missing_tool_module_exits_2_naming_it(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "train", ("cagefree.no_such_tool:main", "train"))
    with pytest.raises(SystemExit) as exc:
        cli.main(["train"])
    assert exc.value.code == 2 and "cagefree.no_such_tool:main" in capsys.readouterr().err


def test_benchmark_gets_its_own_argument_errors(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["benchmark", "--episodes", "0", "--config", "pedestrian_crossing"])
    assert exc.value.code == 2 and "--episodes" in capsys.readouterr().err


def run(*args):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_python_m_cagefree_and_lazy_imports():
    proc = run("-m", "cagefree", "--help")
    assert proc.returncode == 0 and all(name in proc.stdout for name in cli.COMMANDS)
    assert run("-m", "cagefree", "nope").returncode == 2
    proc = run("-m", "cagefree", "latency", "--help")
    assert proc.returncode == 0 and "usage: cagefree latency" in proc.stdout
    code = ("import sys, cagefree.cli; print(sorted(m for m in ('jax', 'cagefree.benchmark', 'cagefree.leaderboard', "
            "'cagefree.latency', 'cagefree.predictors.evaluate') if m in sys.modules))")
    assert run("-c", code).stdout.split() == ["[]"]  # the tools load only when their subcommand runs


@pytest.mark.parametrize("script, prog", [("bench_latency.py", "cagefree latency"),
                                          ("eval_predictors.py", "cagefree predictors"),
                                          ("train_predictor.py", "cagefree predictors train"),
                                          ("benchmark.py", "benchmark")])
def test_scripts_stay_thin_wrappers(script, prog):
    proc = run(str(ROOT / "scripts" / script), "--help")
    assert proc.returncode == 0 and f"usage: {prog}" in proc.stdout
    assert len((ROOT / "scripts" / script).read_text().splitlines()) <= 5
