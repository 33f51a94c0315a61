"""Seed checks shared by the envs and the evaluation loop."""
from __future__ import annotations

import numbers

MAX_SEED = 2**63 - 1  # numpy's SeedSequence takes any non-negative int; this keeps seed + episodes an int64


def check_seed(seed, what: str = "seed") -> int | None:
    """``seed`` as a Python int (NumPy integers accepted), or None; ValueError for anything else: a bool, a
    float (``2.5``, but also ``2.0``), a negative or a too-large integer."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"{what} must be an integer >= 0 (or None), got {seed!r} ({type(seed).__name__})")
    seed = int(seed)
    if not 0 <= seed <= MAX_SEED:
        raise ValueError(f"{what} must be an integer >= 0 (at most 2**63 - 1), got {seed}")
    return seed
