"""Compile logging of ``shared_jit`` functions and the precompile path."""
from __future__ import annotations

import logging
import time

import jax.numpy as jnp
import numpy as np
import pytest

from cagefree import jax_setup

LOGGER = "cagefree.jax_setup"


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
