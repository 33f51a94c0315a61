"""``xp`` namespace for stepping ONE unbatched state fast in an env.

NumPy costs microseconds per call on 6-vectors; this namespace does the same arithmetic on Python
floats (``math``) and only builds a NumPy array at the end. It supports exactly the operations the model
functions use: ``moveaxis`` (to unstack the last axis), ``stack``, ``asarray``, ``cos``, ``sin``, ``sqrt``.
"""
from __future__ import annotations

import math

import numpy as np


def moveaxis(x, source: int, destination: int) -> list[float]:
    """The one use the models make (``_unstack``): a single state (n,) with its only axis moved to the front,
    i.e. its entries as Python floats. Anything else raises (this namespace is for one unbatched state)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 or source not in (-1, 0) or destination != 0:
        raise ValueError(f"_scalar.moveaxis handles one state (n,) with source -1 and destination 0, got shape "
                         f"{a.shape}, source {source}, destination {destination}")
    return a.tolist()


def stack(values, axis: int = -1) -> np.ndarray:
    return np.array(values, dtype=np.float64)


asarray = np.asarray
cos = math.cos
sin = math.sin
sqrt = math.sqrt
