"""``xp`` namespace for stepping ONE unbatched state fast in an env.

NumPy costs microseconds per call on 6-vectors; this namespace does the same arithmetic on Python
floats (``math``) and only builds a NumPy array at the end. It supports exactly the operations the model
functions use: ``moveaxis`` (to unstack the last axis), ``stack``, ``asarray``, ``cos``, ``sin``, ``sqrt``.
"""
from __future__ import annotations

import math

import numpy as np


def moveaxis(x, source: int, destination: int):
    return np.asarray(x, dtype=np.float64).tolist()


def stack(values, axis: int = -1) -> np.ndarray:
    return np.array(values, dtype=np.float64)


asarray = np.asarray
cos = math.cos
sin = math.sin
sqrt = math.sqrt
