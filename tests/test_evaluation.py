"""The evaluation loop (the benchmark script: test_benchmark.py)."""
import pytest

from cagefree.evaluation import evaluate
from conftest import PC


def test_rows_and_seeding():
    rows = evaluate("random", PC, episodes=3, seed=5, config={"max_steps": 10})
    assert [r["seed"] for r in rows] == [5, 6, 7]
    for r in rows:
        for key in ("return", "length", "collision", "min_separation", "tracking_error", "step_time_median",
                    "step_time_p95", "is_success"):
            assert key in r
        assert r["length"] == 10 and r["collision"] in (0.0, 1.0)
    again = evaluate("random", PC, episodes=3, seed=5, config={"max_steps": 10})
    assert [r["return"] for r in rows] == [r["return"] for r in again]


def test_agent_diagnostics_are_recorded():
    from functools import partial

    from cagefree import agents

    factory = partial(agents.make, "rat_ilqr", num_samples=6, num_elite=2, cem_iterations=2)
    rows = evaluate(factory, PC, episodes=1, seed=0, config={"max_steps": 4})
    assert 0 < rows[0]["theta_ratio_mean"] <= 1
    assert "theta_star_mean" in rows[0] and "breakdowns_mean" in rows[0]


def test_parallel_equals_serial():
    serial = evaluate("random", PC, episodes=4, seed=0, config={"max_steps": 6})
    parallel = evaluate("random", PC, episodes=4, seed=0, config={"max_steps": 6}, n_jobs=2)
    assert [r["return"] for r in serial] == [r["return"] for r in parallel]


def test_bad_arguments():
    with pytest.raises(ValueError):
        evaluate("random", PC, episodes=0)
    import gymnasium as gym

    with pytest.raises(ValueError, match="instances"):
        evaluate("random", gym.make(PC), episodes=1, n_jobs=2)

