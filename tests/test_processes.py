"""Processes: evaluation workers die with their parent and stop on Ctrl-C; vector envs never hang on JAX.

Each scenario runs in a subprocess with hard timeouts, and every wait is bounded, so no test can hang.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from cagefree import jax_setup
from cagefree.jax_setup import XLA_SINGLE_THREAD_FLAGS, ensure_jax_usable, use_single_threaded_xla
from process_helpers import alive as _alive, wait_until as _wait_until

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}

EVALUATE_SCRIPT = """
import signal
import sys
from functools import partial

from cagefree.evaluation import EvaluationInterrupted, evaluate
from process_helpers import SlowAgent

if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C even if started where SIGINT is ignored
    log, delay, episodes, max_steps = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    try:
        evaluate(partial(SlowAgent, delay=delay, log=log), "cagefree/PedestrianCrossing-v0", episodes=episodes,
                 n_jobs=2, config={"max_steps": max_steps})
    except EvaluationInterrupted as exc:
        print("rows", len(exc.rows), *[r["seed"] for r in exc.rows], flush=True)
        sys.exit(3)
"""


def _script(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "script.py"
    path.write_text(textwrap.dedent(text))
    return path


def _log_lines(log: Path) -> list[tuple[int, int]]:
    lines = log.read_text().splitlines() if log.exists() else []
    return [(int(a), int(b)) for a, b in (line.split() for line in lines if len(line.split()) == 2)]


def _start_evaluation(tmp_path: Path, delay: float, episodes: int, max_steps: int, resets: int):
    """Start ``EVALUATE_SCRIPT``; return (process, log, worker pids) once the workers logged ``resets`` resets."""
    log = tmp_path / "resets.log"
    proc = subprocess.Popen([sys.executable, str(_script(tmp_path, EVALUATE_SCRIPT)), str(log), str(delay),
                             str(episodes), str(max_steps)], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ready = _wait_until(lambda: len(_log_lines(log)) >= resets and len({p for p, _ in _log_lines(log)}) == 2
                        or proc.poll() is not None, timeout=90)
    workers = {p for p, _ in _log_lines(log)}
    return proc, ready, workers


def _cleanup(proc: subprocess.Popen, workers: set[int]) -> None:
    for pid in [proc.pid, *workers]:
        if _alive(pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    try:
        proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        pass


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_workers_exit_when_parent_is_killed(tmp_path):
    proc, ready, workers = _start_evaluation(tmp_path, delay=0.05, episodes=200, max_steps=80, resets=2)
    try:
        assert ready and proc.poll() is None, proc.communicate(timeout=10)
        assert len(workers) == 2 and all(_alive(p) for p in workers)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert _wait_until(lambda: not any(_alive(p) for p in workers), timeout=5), "workers outlived their parent"
    finally:
        _cleanup(proc, workers)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_ctrl_c_stops_parallel_run_and_keeps_finished_rows(tmp_path):
    proc, ready, workers = _start_evaluation(tmp_path, delay=0.02, episodes=100, max_steps=10, resets=6)
    try:
        assert ready and proc.poll() is None, proc.communicate(timeout=10)
        start = time.monotonic()
        os.kill(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=20)
        elapsed = time.monotonic() - start
        assert proc.returncode == 3, err[-3000:]
        assert elapsed < 5, elapsed
        words = out.split()
        n, seeds = int(words[1]), [int(w) for w in words[2:]]
        assert n >= 1 and len(seeds) == n and seeds == sorted(set(seeds)) and seeds[-1] < 100
        assert _wait_until(lambda: not any(_alive(p) for p in workers), timeout=5), "workers survived Ctrl-C"
    finally:
        _cleanup(proc, workers)


VECTOR_FORK_SCRIPT = """
import time

import gymnasium as gym
import cagefree

ID = "cagefree/RangeOnlyTrackingBelief-v0"
vec = gym.make_vec(ID, num_envs=2, vectorization_mode="async")  # fork before JAX ran here: fine
vec.reset(seed=0)
vec.close()
env = gym.make(ID)
env.reset(seed=0)  # JAX runs in this process
start = time.monotonic()
vec = gym.make_vec(ID, num_envs=2, vectorization_mode="async")
try:
    vec.reset(seed=0)
    print("no error")
except RuntimeError as exc:
    print(f"{time.monotonic() - start:.2f}", exc)
vec.close(terminate=True)
"""

VECTOR_SPAWN_SCRIPT = """
import gymnasium as gym
import numpy as np

if __name__ == "__main__":
    import cagefree

    gym.make("cagefree/RangeOnlyTrackingBelief-v0").reset(seed=0)  # JAX runs in this process first
    vec = gym.make_vec("cagefree:cagefree/RangeOnlyTrackingBelief-v0", num_envs=2, vectorization_mode="async",
                       vector_kwargs={"context": "spawn"})
    obs, _ = vec.reset(seed=0)
    obs, reward, *_ = vec.step(vec.action_space.sample())
    assert obs.shape[0] == 2 and np.all(np.isfinite(reward))
    vec.close()
    print("ok")
"""


def _run(tmp_path: Path, text: str, timeout: float) -> subprocess.CompletedProcess:
    try:
        return subprocess.run([sys.executable, str(_script(tmp_path, text))], cwd=ROOT, env=ENV,
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"hung for {timeout} s")


def test_forked_vector_env_after_jax_fails_fast_naming_the_fix(tmp_path):
    result = _run(tmp_path, VECTOR_FORK_SCRIPT, timeout=90)
    assert result.returncode == 0, result.stderr[-3000:]
    seconds, message = result.stdout.strip().splitlines()[-1].split(" ", 1)
    assert float(seconds) < 10 and "'context': 'spawn'" in message and "forkserver" in message


def test_spawned_vector_env_works(tmp_path):
    result = _run(tmp_path, VECTOR_SPAWN_SCRIPT, timeout=120)
    assert result.returncode == 0 and result.stdout.strip().endswith("ok"), result.stderr[-3000:]


def test_ensure_jax_usable(monkeypatch):
    ensure_jax_usable("test")
    monkeypatch.setattr(jax_setup, "_forked_after_jax", True)
    with pytest.raises(RuntimeError, match="spawn"):
        ensure_jax_usable("test")


def test_use_single_threaded_xla(monkeypatch):
    import jax.numpy as jnp

    jnp.ones(1).block_until_ready()  # backends initialised: too late for this process
    monkeypatch.setenv("XLA_FLAGS", "--mine")
    use_single_threaded_xla()
    assert os.environ["XLA_FLAGS"] == "--mine"
    monkeypatch.delenv("XLA_FLAGS")
    with pytest.warns(RuntimeWarning, match="too late|after JAX"):
        use_single_threaded_xla()
    assert os.environ["XLA_FLAGS"] == XLA_SINGLE_THREAD_FLAGS


def test_jax_setup_does_not_import_jax():
    code = ("import os, sys, cagefree.jax_setup as s; s.use_single_threaded_xla(); assert 'jax' not in sys.modules; "
            "assert os.environ['XLA_FLAGS'] == s.XLA_SINGLE_THREAD_FLAGS")
    env = {k: v for k, v in ENV.items() if k != "XLA_FLAGS"}
    result = subprocess.run([sys.executable, "-W", "error", "-c", code], cwd=ROOT, env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-3000:]


@pytest.fixture
def fresh_jax_config(monkeypatch):
    """configure_jax as if not yet called, with no cache directory configured; restores JAX's setting."""
    import jax
    from jax._src import compilation_cache  # reset_cache: JAX decides once per process whether to use a cache

    monkeypatch.setattr(jax_setup, "_configured", False)
    monkeypatch.setattr(jax_setup, "active_cache_dir", None)
    previous = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    compilation_cache.reset_cache()
    yield
    jax.config.update("jax_compilation_cache_dir", previous)
    compilation_cache.reset_cache()


def test_unwritable_cache_warns_once(tmp_path, monkeypatch, fresh_jax_config):
    import warnings

    import jax

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("CAGEFREE_JAX_CACHE", str(blocker / "cache"))  # a directory under a file
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            jax_setup.configure_jax()
        jax.jit(lambda x: x * 3.0 + 1.0)(jax.numpy.ones(3)).block_until_ready()
    cache_warnings = [w for w in caught if "cache" in str(w.message)]
    assert len(cache_warnings) == 1 and "not writable" in str(cache_warnings[0].message)
    assert jax.config.jax_compilation_cache_dir is None and jax_setup.active_cache_dir is None


def test_cache_off_is_reported(monkeypatch, caplog, fresh_jax_config):
    import jax

    monkeypatch.setenv("CAGEFREE_JAX_CACHE", "off")
    with caplog.at_level("INFO", logger="cagefree.jax_setup"):
        jax_setup.configure_jax()
    assert "off" in caplog.text and jax_setup.active_cache_dir is None
    assert jax.config.jax_compilation_cache_dir is None


def test_writable_cache_is_used(tmp_path, monkeypatch, fresh_jax_config):
    import jax

    monkeypatch.setenv("CAGEFREE_JAX_CACHE", str(tmp_path / "cache"))
    jax_setup.configure_jax()
    assert jax_setup.active_cache_dir == str(tmp_path / "cache") == jax.config.jax_compilation_cache_dir
