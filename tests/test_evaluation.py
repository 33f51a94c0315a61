"""The evaluation loop (the benchmark script: test_benchmark.py)."""
import gymnasium as gym
import numpy as np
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


class _InterruptingAgent:
    """Random actions; ``act`` raises KeyboardInterrupt in the episode with seed ``at_seed`` (like Ctrl-C)."""

    def __init__(self, env, at_seed: int):
        self.action_space, self.at_seed, self.seed, self.last_info = env.action_space, at_seed, None, {}

    def reset(self, seed=None):
        self.seed = seed

    def act(self, observation, info=None):
        if self.seed == self.at_seed:
            raise KeyboardInterrupt
        return self.action_space.sample()


def test_ctrl_c_in_serial_run_keeps_finished_rows():
    from cagefree.evaluation import EvaluationInterrupted

    with pytest.raises(EvaluationInterrupted) as info:
        evaluate(lambda env: _InterruptingAgent(env, at_seed=12), PC, episodes=5, seed=10, config={"max_steps": 5})
    assert isinstance(info.value, KeyboardInterrupt)
    assert [r["seed"] for r in info.value.rows] == [10, 11]


class _Clock(gym.Env):
    """A scenario-free env: ``steps`` steps of ``dt`` = 0.5 s; info ``t`` = simulated time after the step (s)."""

    dt = 0.5
    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, metrics: dict[str, tuple[str, str]], steps: int = 10):
        self.episode_metrics, self.steps, self.k = metrics, steps, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.k += 1
        return np.zeros(1, np.float32), 1.0, False, self.k >= self.steps, {"t": self.k * self.dt}


def test_metrics_at_seconds_on_any_env():
    from cagefree.evaluation import run_episode

    metrics = {"t2": ("t", "at:2s"), "t5": ("t", "at:5s"), "t6": ("t", "at:6s"), "tf": ("t", "final"),
               "tmax": ("t", "max"), "curve": ("t", "curve")}
    rows = evaluate("random", _Clock(metrics), episodes=2, seed=3)
    assert [r["seed"] for r in rows] == [3, 4] and rows[0]["length"] == 10 and rows[0]["return"] == 10.0
    row = rows[0]
    assert row["t2"] == 2.0 and row["t5"] == 5.0 and np.isnan(row["t6"]) and row["tf"] == row["tmax"] == 5.0
    assert row["curve"] == [0.5 * k for k in range(1, 11)]
    from cagefree import agents

    env = _Clock({"t": ("t", "at:4")})
    with pytest.raises(ValueError, match="seconds"):
        run_episode(agents.make("random", env), env, seed=0)
    env = _Clock({"t": ("t", "at:4s")})
    env.dt = None  # an env without a step duration
    with pytest.raises(ValueError, match="dt"):
        run_episode(agents.make("random", env), env, seed=0)


def test_incompatible_agent_is_rejected_before_the_first_step():
    from cagefree.evaluation import run_episode

    class Picky(_InterruptingAgent):
        def check_compatible(self, env):
            raise ValueError("built for another config")

        def act(self, observation, info=None):
            raise AssertionError("stepped")

    env = _Clock({})
    with pytest.raises(ValueError, match="another config"):
        run_episode(Picky(env, at_seed=None), env, seed=0)


def test_a_failing_episode_is_reported_and_the_others_run():
    from functools import partial

    from cagefree.evaluation import EvaluationFailed
    from process_helpers import FailingAgent

    with pytest.raises(EvaluationFailed, match="seed 6: ValueError") as info:
        evaluate(partial(FailingAgent, fail_seed=6), PC, episodes=3, seed=5, config={"max_steps": 4})
    assert [r["seed"] for r in info.value.rows] == [5, 7] and [e["seed"] for e in info.value.errors] == [6]
    assert isinstance(info.value.__cause__, ValueError) and "planted" in info.value.errors[0]["traceback"]


def test_ray_backend_without_ray_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if ray were not installed
    with pytest.raises(ImportError, match=r'pip install "cagefree\[ray\]"'):
        evaluate("random", PC, episodes=1, backend="ray")
