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


def check_batch_action(actions, space: spaces.Space, num_envs: int) -> np.ndarray:
    """A batch of ``num_envs`` actions checked like ``check_action`` checks one: Box actions clipped into the
    box (float32, shape (num_envs, *space.shape)), Discrete ones as int32 (num_envs,).

    Raises:
        ValueError: wrong shape, non-real dtype, a non-finite entry, or a Discrete action that is not an
            integer in range (naming the first bad env index).
    """
    raw = np.asarray(actions)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"actions must hold real numbers (integer or float dtype), got dtype {raw.dtype}")
    if isinstance(space, spaces.Discrete):
        if raw.shape not in ((num_envs,), (num_envs, 1)):
            raise ValueError(f"actions must have shape ({num_envs},) for {num_envs} envs (got shape {raw.shape})")
        a = raw.reshape(num_envs)
        bad = ~np.isfinite(a) | (a != np.round(a)) | (a < space.start) | (a >= space.start + space.n)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"actions must be integers in [{space.start}, {space.start + space.n - 1}]; env {i} "
                             f"got {a[i]!r}")
        return a.astype(np.int32)
    if isinstance(space, spaces.Box):
        if raw.shape != (num_envs, *space.shape):
            raise ValueError(f"actions must have shape {(num_envs, *space.shape)} for {num_envs} envs "
                             f"(got shape {raw.shape})")
        a = raw.astype(np.float64)
        finite = np.isfinite(a).reshape(num_envs, -1).all(axis=1)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            raise ValueError(f"actions must be finite; env {i} got {a[i].tolist()}")
        return np.clip(a, space.low, space.high).astype(np.float32)
    raise TypeError(f"unsupported action space {space}; cagefree uses Box and Discrete")
