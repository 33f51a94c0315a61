"""evaluate(backend="ray"): the same rows as the serial and process backends; failures reported per episode."""
from __future__ import annotations

import math
import os
from functools import partial

import pytest

ray = pytest.importorskip("ray")

from cagefree import agents  # noqa: E402
from cagefree.evaluation import EvaluationFailed, evaluate  # noqa: E402
from conftest import PC  # noqa: E402
from process_helpers import FailingAgent  # noqa: E402

os.environ.setdefault("RAY_DISABLE_IMPORT_WARNING", "1")

CONFIG = {"max_steps": 5}
ILQG = partial(agents.make, "ilqg", horizon=4)  # JAX in every worker: results must still be bit-identical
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
