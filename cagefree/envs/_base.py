"""Shared input checks for the envs."""
from __future__ import annotations

import gymnasium as gym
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


class TopDownRendering:
    """Mixin for the 2-D envs: ``_frame(world, started)`` returns a cleared ``TopDownRenderer`` (created on
    first use; None without a render_mode) and ``close`` releases it. Needs ``render_mode``, ``metadata``."""

    _renderer = None

    def _frame(self, world: tuple[float, float, float, float], started: bool):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        if not started:
            raise RuntimeError("call reset() before render()")
        from cagefree.envs.rendering import TopDownRenderer

        if self._renderer is None:
            self._renderer = TopDownRenderer(world=world, human=self.render_mode == "human",
                                             fps=self.metadata["render_fps"])
        self._renderer.clear()
        return self._renderer

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
