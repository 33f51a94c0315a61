"""JAX settings cagefree applies once, when the first planner is built, and process-safety checks.

Importing this module does not import JAX (``tests/conftest.py`` calls ``use_single_threaded_xla`` before
JAX loads).
"""
from __future__ import annotations

import functools
import logging
import os
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

logger = logging.getLogger(__name__)

XLA_SINGLE_THREAD_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"

_configured = False
active_cache_dir: str | None = None  # the persistent compilation cache in use after configure_jax; None = off
_forked_after_jax = False  # this process was forked from one whose JAX backends were initialised


def _jax_backends_initialised() -> bool:
    """Whether this process's JAX has created its backends (False if JAX is not even imported)."""
    xla_bridge = sys.modules.get("jax._src.xla_bridge")
    return bool(getattr(xla_bridge, "_backends", None))  # no lock: also called right after fork


def _after_fork_in_child() -> None:
    global _forked_after_jax
    _forked_after_jax = _forked_after_jax or _jax_backends_initialised()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def ensure_jax_usable(what: str) -> None:
    """Raise ``RuntimeError`` if this process was forked after JAX ran in its parent: its first JAX call would
    deadlock. ``what`` names the caller in the message."""
    if _forked_after_jax:
        raise RuntimeError(
            f"{what} uses JAX in a process forked after JAX had run in its parent, which deadlocks. Start worker "
            "processes with spawn or forkserver instead, e.g. gym.make_vec(..., vectorization_mode='async', "
            "vector_kwargs={'context': 'spawn'}) (or 'forkserver'; SB3: SubprocVecEnv(..., start_method='spawn')).")


def use_single_threaded_xla() -> None:
    """Set ``XLA_FLAGS`` to ``XLA_SINGLE_THREAD_FLAGS`` unless it is set already (faster for small problems on
    few cores, see README). Only takes effect if called before JAX creates its backends; warns otherwise."""
    if "XLA_FLAGS" in os.environ:
        return
    os.environ["XLA_FLAGS"] = XLA_SINGLE_THREAD_FLAGS
    if _jax_backends_initialised():
        warnings.warn("use_single_threaded_xla() was called after JAX initialised its backends: XLA_FLAGS only "
                      "applies to processes started from now on", RuntimeWarning, stacklevel=2)


def configure_jax(cache_dir: str | os.PathLike | None = None) -> None:
    """Enable JAX's persistent compilation cache so a second process compiles fast (once per process).

    Uses ``cache_dir``, ``$CAGEFREE_JAX_CACHE`` or ``~/.cache/cagefree/jax``; ``CAGEFREE_JAX_CACHE=off`` leaves
    JAX's configuration untouched. A cache directory the user configured already is kept. An unwritable
    directory gives one ``RuntimeWarning`` and no cache. ``active_cache_dir`` tells the outcome (None = off, also
    logged). On CPU the cache only stores programs if ``jax_persistent_cache_min_compile_time_secs`` is 0
    (measured, see README).
    """
    global _configured, active_cache_dir
    if _configured:
        return
    _configured = True
    import jax

    setting = str(cache_dir or os.environ.get("CAGEFREE_JAX_CACHE", ""))
    if jax.config.jax_compilation_cache_dir:
        active_cache_dir = jax.config.jax_compilation_cache_dir
        return
    active_cache_dir = None
    if setting == "off":
        logger.info("persistent JAX compilation cache off (CAGEFREE_JAX_CACHE=off)")
        return
    path = Path(setting) if setting else Path.home() / ".cache" / "cagefree" / "jax"
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        warnings.warn(f"persistent JAX compilation cache off: {path} is not writable ({e}); set CAGEFREE_JAX_CACHE "
                      "to a writable directory, or to 'off'", RuntimeWarning, stacklevel=2)
        return
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    active_cache_dir = str(path)
    logger.debug("persistent JAX compilation cache: %s", path)


def shared_jit(fn: Callable, *static) -> Callable:
    """``jax.jit(partial(fn, *static))``, made once per (fn, static) so that agents with equal (hashable)
    models and settings share one compiled function instead of tracing and compiling their own. Unhashable
    static arguments (a user's mutable model) get a jitted function of their own."""
    try:
        return _shared_jit(fn, *static)
    except TypeError:  # unhashable
        import jax

        return jax.jit(functools.partial(fn, *static))


@functools.lru_cache(maxsize=64)
def _shared_jit(fn: Callable, *static) -> Callable:
    import jax

    return jax.jit(functools.partial(fn, *static))
