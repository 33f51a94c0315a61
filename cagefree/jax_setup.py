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
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


MAX_THREADS = 256


def check_threads(n) -> int:
    """``n`` if it is a thread count in [1, ``MAX_THREADS``], else ValueError naming it."""
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_THREADS:
        raise ValueError(f"threads must be an integer in [1, {MAX_THREADS}], got {n!r}")
    return n


def threads_argument(text: str) -> int:
    """argparse ``type`` for a ``--threads`` option (``check_threads``)."""
    import argparse

    try:
        return check_threads(int(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def use_threads(n: int) -> None:
    """Limit XLA's and torch's CPU threads to ``n`` in this process and the workers it starts (spawned
    processes inherit the environment): ``XLA_FLAGS`` (``XLA_SINGLE_THREAD_FLAGS`` for n = 1) and
    ``OMP_NUM_THREADS``/``MKL_NUM_THREADS`` (read by torch when it is imported), each unless already set, and
    ``torch.set_num_threads(n)`` if torch is imported already. Like ``use_single_threaded_xla`` the XLA part
    only applies before JAX creates its backends."""
    check_threads(n)
    if n == 1:
        use_single_threaded_xla()
    else:
        os.environ.setdefault("XLA_FLAGS", f"intra_op_parallelism_threads={n}")
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, str(n))
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)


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
    static arguments (a user's mutable model) get a jitted function of their own. The function returned is a
    ``LoggedJit``: its compiles are logged (see there)."""
    try:
        return _shared_jit(fn, *static)
    except TypeError:  # unhashable
        import jax

        return LoggedJit(jax.jit(functools.partial(fn, *static)), _describe(fn, static))


@functools.lru_cache(maxsize=64)
def _shared_jit(fn: Callable, *static) -> Callable:
    import jax

    return LoggedJit(jax.jit(functools.partial(fn, *static)), _describe(fn, static))


def _describe(fn: Callable, static: tuple) -> str:
    """A name for log records: ``module.qualname`` of ``fn`` and the class of its first static argument."""
    name = f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"
    return f"{name} ({type(static[0]).__name__})" if static else name


# -- compile logging --------------------------------------------------------------------------------------

SLOW_COMPILE_NOTICE_S = 5.0  # a first call still running after this long gets the one-time notice
# JAX's monitoring events (jax._src.dispatch, jax._src.compiler) whose durations a compile record sums up
_COMPILE_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
                   "/jax/core/compile/backend_compile_duration": "XLA"}
_CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
_collector = threading.local()  # .events: the (phase, seconds) list of the LoggedJit call running in this thread
_listeners_registered = False
_notice_given = False
_notice_lock = threading.Lock()


def _on_duration(event: str, duration: float, **kwargs) -> None:
    events = getattr(_collector, "events", None)
    if events is not None and event in _COMPILE_EVENTS:
        events.append((_COMPILE_EVENTS[event], duration))


def _on_event(event: str, **kwargs) -> None:
    events = getattr(_collector, "events", None)
    if events is not None and event == _CACHE_HIT_EVENT:
        events.append(("cache hit", 0.0))


def _register_listeners() -> None:
    global _listeners_registered
    if _listeners_registered:
        return
    from jax import monitoring

    monitoring.register_event_duration_secs_listener(_on_duration)
    monitoring.register_event_listener(_on_event)
    _listeners_registered = True


def _cache_note() -> str:
    if active_cache_dir:
        return f"the persistent compilation cache at {active_cache_dir} makes the next process fast"
    return "the persistent compilation cache is off (set CAGEFREE_JAX_CACHE to a directory to keep compiles)"


def _slow_notice(name: str, given: threading.Event) -> None:
    """Once per process: a WARNING (shown without any logging set-up) that a first call is compiling; sets
    ``given`` if this call gave it."""
    global _notice_given
    with _notice_lock:
        if _notice_given:
            return
        _notice_given = True
    given.set()
    logger.warning("compiling %s for the first time; this can take up to a minute; %s. Every compile is logged "
                   "at INFO on the %r logger (logging.basicConfig(level=logging.INFO) shows them; "
                   "python -m cagefree.precompile fills the cache ahead)", name, _cache_note(), logger.name)


class LoggedJit:
    """A jitted function that logs its compiles on the ``cagefree.jax_setup`` logger: its first call logs
    a start record and the duration (INFO; split into trace / lower / XLA compile from JAX's monitoring
    events), a later call only when JAX compiled again (new argument shapes). A first call still running
    after ``SLOW_COMPILE_NOTICE_S`` gives, once per process, a WARNING that it is compiling (its duration is
    then logged at WARNING too). Attributes (``lower``, ``trace``, ...) are the jitted function's."""

    def __init__(self, jitted: Callable, name: str):
        self._jitted = jitted
        self.name = name
        self._called = False
        self.__wrapped__ = jitted

    def __getattr__(self, attribute: str) -> Any:
        return getattr(self._jitted, attribute)

    def __call__(self, *args, **kwargs):
        if not self._called and not _tracing(args, kwargs):
            return self._first_call(args, kwargs)
        outer = getattr(_collector, "events", None)
        _collector.events = events = []
        try:
            return self._jitted(*args, **kwargs)
        finally:
            _collector.events = outer
            if events:
                logger.info("recompiled %s (new argument shapes or types) in %s", self.name, _phases(events))

    def _first_call(self, args, kwargs):
        _register_listeners()
        logger.info("first call of %s: tracing and compiling (%s)", self.name, _cache_note())
        timer, noticed = None, threading.Event()
        if not _notice_given:
            timer = threading.Timer(SLOW_COMPILE_NOTICE_S, _slow_notice, (self.name, noticed))
            timer.daemon = True
            timer.start()
        outer = getattr(_collector, "events", None)
        _collector.events = events = []
        start = time.perf_counter()
        try:
            out = self._jitted(*args, **kwargs)
        finally:
            _collector.events = outer
            if timer is not None:
                timer.cancel()
        self._called = True
        elapsed = time.perf_counter() - start
        logger.log(logging.WARNING if noticed.is_set() else logging.INFO, "first call of %s took %.2f s (%s)", self.name,
                   elapsed, _phases(events) if events else "no compile: compiled already")
        return out


def _phases(events: list[tuple[str, float]]) -> str:
    """'trace 1.20 s, lower 0.30 s, XLA 9.10 s[, persistent cache hit]' from collected events."""
    totals: dict[str, float] = {}
    for phase, seconds in events:
        totals[phase] = totals.get(phase, 0.0) + seconds
    hit = totals.pop("cache hit", None) is not None
    text = ", ".join(f"{phase} {seconds:.2f} s" for phase, seconds in totals.items())
    return text + (", persistent cache hit" if hit else "")


def _tracing(args: tuple, kwargs: dict) -> bool:
    """Whether any argument is a JAX tracer (called inside another trace: nothing compiles here)."""
    import jax

    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves((args, kwargs)))
