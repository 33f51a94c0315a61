"""JAX settings cagefree applies once, when the first planner is built."""
from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path

_configured = False


def configure_jax(cache_dir: str | os.PathLike | None = None) -> None:
    """Enable JAX's persistent compilation cache so a second process compiles fast.

    Uses ``$CAGEFREE_JAX_CACHE`` or ``~/.cache/cagefree/jax``; set ``CAGEFREE_JAX_CACHE=off`` to leave JAX's
    configuration untouched. A cache directory the user configured already is kept. On CPU the cache
    only stores programs if ``jax_persistent_cache_min_compile_time_secs`` is 0 (measured, see README).
    """
    global _configured
    if _configured:
        return
    _configured = True
    import jax

    setting = cache_dir or os.environ.get("CAGEFREE_JAX_CACHE", "")
    if setting == "off" or jax.config.jax_compilation_cache_dir:
        return
    path = Path(setting) if setting else Path.home() / ".cache" / "cagefree" / "jax"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@functools.lru_cache(maxsize=64)
def shared_jit(fn: Callable, *static) -> Callable:
    """``jax.jit(partial(fn, *static))``, made once per (fn, static) so that agents with equal (hashable)
    models and settings share one compiled function instead of tracing and compiling their own."""
    import jax

    return jax.jit(functools.partial(fn, *static))
