"""Shared input checks for the envs."""
from __future__ import annotations

import numpy as np
from gymnasium import spaces


def check_action(action, space: spaces.Box) -> np.ndarray:
    """Validate a Box action and clip it into the box.

    Raises:
        ValueError: wrong shape or a non-finite entry (the env is left unchanged).
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape} (got shape {np.shape(action)})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return np.minimum(np.maximum(a, space.low), space.high)
