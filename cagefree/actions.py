"""Action checks shared by the envs, ``BeliefWrapper`` and the planners, for ``Box`` and ``Discrete`` spaces."""
from __future__ import annotations

import numbers

import numpy as np
from gymnasium import spaces


def box_action(action, space: spaces.Box) -> np.ndarray:
    """A Box action as float64 of the space's shape, unchanged (an env may map it onto its own admissible
    set); ValueError on a wrong shape, a non-finite entry, or entries that are not real numbers (bool,
    complex, strings, objects: nothing is silently converted)."""
    if isinstance(action, numbers.Number) and space.shape != ():
        raise ValueError(f"action must have shape {space.shape} (got a scalar {action!r})")
    raw = np.asarray(action)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"action must hold real numbers (integer or float dtype), got dtype {raw.dtype}: {action!r}")
    a = raw.astype(np.float64)
    if a.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape} (got shape {np.shape(action)})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return a


def check_action(action, space: spaces.Space) -> np.ndarray | int:
    """Validate an action; a Box action is clipped into the box (float64), a Discrete one returned as int.

    Raises:
        ValueError: wrong shape, a non-finite entry, or a Discrete action that is not an integer in range
            (nothing is changed).
    """
    if isinstance(space, spaces.Discrete):
        a = np.asarray(action)
        if a.shape not in ((), (1,)) or not np.issubdtype(a.dtype, np.integer) and not (
                np.issubdtype(a.dtype, np.floating) and np.all(np.isfinite(a)) and np.all(a == np.round(a))):
            raise ValueError(f"action must be one integer in [{space.start}, {space.start + space.n - 1}], "
                             f"got {action!r}")
        value = int(a.reshape(()))
        if not space.start <= value < space.start + space.n:
            raise ValueError(f"action must be in [{space.start}, {space.start + space.n - 1}], got {value}")
        return value
    if isinstance(space, spaces.Box):
        return np.minimum(np.maximum(box_action(action, space), space.low), space.high)
    raise TypeError(f"unsupported action space {space}; cagefree uses Box and Discrete")


def clip_action(action, space: spaces.Space):
    """A planner's action made a member of ``space`` (Box: clipped and cast; Discrete: int64)."""
    if isinstance(space, spaces.Discrete):
        return np.int64(action)
    return np.clip(np.asarray(action, np.float64), space.low, space.high).astype(space.dtype)
