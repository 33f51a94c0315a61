"""evaluate(backend="ray"): the same rows as the serial and process backends; failures reported per episode."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from cagefree import agents  # noqa: E402
from cagefree.evaluation import EvaluationFailed, evaluate  # noqa: E402
from conftest import PC  # noqa: E402
from process_helpers import FailingAgent, alive as _alive, wait_until as _wait_until  # noqa: E402

os.environ.setdefault("RAY_DISABLE_IMPORT_WARNING", "1")

CONFIG = {"max_steps": 5}
ILQG = partial(agents.make, "ilqg", horizon_steps=4)  # JAX in every worker: results must still be bit-identical
TIMING = ("step_time_median", "step_time_p95", "first_step_time")


def _results(rows):
    """Rows without their wall-clock timings (which differ run to run)."""
    return [{k: v for k, v in r.items() if k not in TIMING and not k.endswith("time_mean")} for r in rows]


def _same(a, b) -> bool:
    """Equal rows, nan equal to nan (bit-identical floats otherwise)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


@pytest.fixture(scope="module")
def local_ray():
    """evaluate starts a local Ray with n_jobs CPUs (no dashboard, worker logs to files); shut down after."""
    assert not ray.is_initialized()
    yield ray
    ray.shutdown()


def test_ray_rows_equal_serial_and_process_rows(local_ray, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    serial = evaluate(ILQG, PC, episodes=4, seed=3, config=CONFIG)
    processes = evaluate(ILQG, PC, episodes=4, seed=3, config=CONFIG, n_jobs=2)
    on_ray = evaluate(ILQG, PC, episodes=4, seed=3, config=CONFIG, backend="ray", n_jobs=2, progress="ray")
    assert ray.cluster_resources()["CPU"] == 2
    assert [r["seed"] for r in on_ray] == [3, 4, 5, 6]
    assert _same(_results(on_ray), _results(serial)) and _same(_results(on_ray), _results(processes))
    # a second call in the same (reused) Ray workers builds its own agent: another run, another result
    rows = evaluate("random", PC, episodes=2, seed=3, config=CONFIG, backend="ray")
    assert _same(_results(rows), _results(evaluate("random", PC, episodes=2, seed=3, config=CONFIG)))


def test_a_failing_episode_is_reported_and_the_others_finish(local_ray, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    factory = partial(FailingAgent, fail_seed=12)
    failures = {}
    for name, kwargs in {"serial": {}, "processes": {"n_jobs": 2}, "ray": {"backend": "ray", "n_jobs": 2}}.items():
        with pytest.raises(EvaluationFailed) as info:
            evaluate(factory, PC, episodes=4, seed=10, config=CONFIG, **kwargs)
        failures[name] = info.value
        assert [r["seed"] for r in info.value.rows] == [10, 11, 13], name
        [error] = info.value.errors
        assert error["seed"] == 12 and error["error"] == "ValueError: planted failure in episode 12", name
        assert "planted failure" in error["traceback"] and "seed 12" in str(info.value)
    assert _same(_results(failures["ray"].rows), _results(failures["serial"].rows))
    assert _same(_results(failures["processes"].rows), _results(failures["serial"].rows))


def test_ray_needs_an_env_id_and_an_agent_spec():
    import gymnasium as gym

    with pytest.raises(ValueError, match="instances"):
        evaluate("random", gym.make(PC), episodes=1, backend="ray")
    with pytest.raises(ValueError, match="backend"):
        evaluate("random", PC, episodes=1, backend="dask")


CTRL_C_SCRIPT = """
import signal
import sys
from functools import partial

import ray
from cagefree.evaluation import EvaluationInterrupted, evaluate
from process_helpers import SlowAgent

if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C even if started where SIGINT is ignored
    try:
        evaluate(partial(SlowAgent, delay=0.02, log=sys.argv[1]), "cagefree/PedestrianCrossing-v0", episodes=200,
                 config={"max_steps": 10}, backend="ray", n_jobs=2)
    except EvaluationInterrupted as exc:
        print("rows", len(exc.rows), *[r["seed"] for r in exc.rows], flush=True)
        ray.shutdown()
        sys.exit(3)
"""


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_ctrl_c_stops_a_ray_run_and_keeps_finished_rows(tmp_path):
    root = Path(__file__).resolve().parents[1]
    script, log = tmp_path / "script.py", tmp_path / "resets.log"
    script.write_text(CTRL_C_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["PYTHONPATH"] = os.pathsep.join([str(root), str(root / "tests")])
    proc = subprocess.Popen([sys.executable, str(script), str(log)], cwd=root, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    resets = lambda: log.read_text().split("\n")[:-1] if log.exists() else []  # noqa: E731
    workers: set[int] = set()
    try:
        assert _wait_until(lambda: len(resets()) >= 6 or proc.poll() is not None, timeout=60)
        assert proc.poll() is None, proc.communicate(timeout=10)
        workers = {int(line.split()[0]) for line in resets()}
        start = time.monotonic()
        os.kill(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 3, err[-3000:]
        assert time.monotonic() - start < 15
        words = out.split()
        n, seeds = int(words[1]), [int(w) for w in words[2:]]
        assert n >= 1 and len(seeds) == n and seeds == sorted(set(seeds)) and seeds[-1] < 200
        assert _wait_until(lambda: not any(_alive(p) for p in workers), timeout=10), "Ray workers survived"
    finally:
        for pid in [proc.pid, *workers]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.communicate(timeout=10)
