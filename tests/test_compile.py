"""Compile logging of ``shared_jit`` functions and the precompile path."""
from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from cagefree import jax_setup
from cagefree.precompile import precompile

LOGGER = "cagefree.jax_setup"
ROOT = Path(__file__).resolve().parents[1]


def _scaled_sine(scale, x):
    return scale * jnp.sin(x)


def _records(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == LOGGER]


def test_first_call_logs_start_and_duration_second_call_nothing(caplog):
    f = jax_setup.shared_jit(_scaled_sine, 3.25)  # a static value no other test uses: a fresh function
    with caplog.at_level(logging.INFO, logger=LOGGER):
        np.testing.assert_allclose(f(jnp.ones(3)), 3.25 * np.sin(np.ones(3)), rtol=1e-6)
        first = _records(caplog)
        caplog.clear()
        f(jnp.ones(3))
        second = _records(caplog)
        f(jnp.ones(4))  # new shape: JAX compiles again, and that is logged
        third = _records(caplog)
    assert len(first) == 2, first
    assert first[0].startswith("first call of") and "_scaled_sine" in first[0]
    assert "took" in first[1] and "XLA" in first[1], first[1]
    assert second == []
    assert len(third) == 1 and third[0].startswith("recompiled"), third


def test_shared_jit_keeps_the_jitted_functions_attributes():
    f = jax_setup.shared_jit(_scaled_sine, 1.5)
    assert "sin" in f.lower(jnp.ones(2)).as_text()
    assert jax_setup.shared_jit(_scaled_sine, 1.5) is f  # still one function per (fn, static)


def _slow_to_trace(scale, x):
    """Traces until the slow-compile notice has been given (at most 10 s): a first call that is 'slow'."""
    deadline = time.monotonic() + 10.0
    while not jax_setup._notice_given and time.monotonic() < deadline:
        time.sleep(0.01)
    return scale * x


def test_slow_first_call_warns_once_with_the_hint(caplog, monkeypatch):
    monkeypatch.setattr(jax_setup, "SLOW_COMPILE_NOTICE_S", 0.05)
    monkeypatch.setattr(jax_setup, "_notice_given", False)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        jax_setup.shared_jit(_slow_to_trace, 4.75)(jnp.ones(5))
        jax_setup.shared_jit(_slow_to_trace, 5.75)(jnp.ones(5))  # slow too, but the notice is given once
    warnings = [r.getMessage() for r in caplog.records if r.name == LOGGER and r.levelno == logging.WARNING]
    assert len(warnings) == 2, warnings  # the notice, then that call's duration; nothing for the second function
    assert "_slow_to_trace" in warnings[0] and "for the first time" in warnings[0] and "cache" in warnings[0]
    assert "INFO" in warnings[0] and "precompile" in warnings[0]
    assert "took" in warnings[1]


def test_unhashable_static_arguments_are_logged_too(caplog):
    f = jax_setup.shared_jit(lambda scale, x: scale[0] * x, [2.0])
    with caplog.at_level(logging.INFO, logger=LOGGER):
        assert float(f(jnp.float32(1.0))) == 2.0
    assert any("took" in m for m in _records(caplog))


def test_precompile_fills_the_persistent_cache(tmp_path):
    env = {**os.environ, "CAGEFREE_JAX_CACHE": str(tmp_path / "cache")}
    out = subprocess.run([sys.executable, "-m", "cagefree.precompile", "--env", "cagefree/PedestrianCrossing-v0",
                          "--agents", "pets", "--config", "max_steps=5"], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, env=env, check=True).stdout
    assert str(tmp_path / "cache") in out and "pets: first act" in out, out
    assert any((tmp_path / "cache").iterdir())  # the compiled program was written


def test_precompile_returns_the_first_act_times(capsys):
    times = precompile("cagefree/PedestrianCrossing-v0", ["random"], config={"max_steps": 5})
    assert list(times) == ["random"] and times["random"] >= 0.0
    assert "random: first act" in capsys.readouterr().out


@pytest.mark.parametrize("env_id, names, match", [("cagefree/NoSuchEnv-v0", None, "unknown env id"),
                                                  ("cagefree/PedestrianCrossing-v0", ["ilqg", "nope"],
                                                   r"unknown agent\(s\) \['nope'\]")])
def test_precompile_rejects_unknown_names_before_compiling(env_id, names, match, capsys):
    with pytest.raises(ValueError, match=match):
        precompile(env_id, names)
    assert capsys.readouterr().out == ""  # nothing built or compiled


# -- compile structure: programs whose size does not grow with repeated copies of the same computation --

def _equations(jaxpr) -> int:
    """Equations of a jaxpr, those of its sub-jaxprs (loops, calls) included."""
    count = 0
    for eqn in jaxpr.eqns:
        count += 1
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    count += _equations(inner)
    return count


def test_ileqg_solve_traces_one_linearization(monkeypatch):
    """The initial evaluation is the solver loop's first pass: one linearisation (and one backward pass) in
    the compiled program, not one before the loop and one in it."""
    import jax

    from cagefree.agents import ileqg
    from oracles import random_lqg

    m, calls = random_lqg(seed=0), []
    original = ileqg.linearize
    monkeypatch.setattr(ileqg, "linearize", lambda *a, **k: calls.append(1) or original(*a, **k))
    jax.make_jaxpr(lambda x0: ileqg.ileqg_solve(m.dynamics, m.cost, m.terminal_cost, m.noise_cov, x0,
                                                jnp.zeros((4, m.action_dim)), 0.5, 0.0, m.dt))(jnp.ones(3))
    assert len(calls) == 1


def test_highway_ego_step_program_does_not_grow_with_the_substeps():
    import jax

    from cagefree.models import highway as hw

    def size(frequency: int) -> int:
        params = hw.EgoParams(simulation_frequency=frequency, policy_frequency=1)
        return _equations(jax.make_jaxpr(lambda x, a: hw.ego_step(x, a, params))(jnp.ones(4), jnp.zeros(2)).jaxpr)

    assert size(30) == size(5)
