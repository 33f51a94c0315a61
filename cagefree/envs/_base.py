"""What the cagefree envs share: config validation, seed and reset-option checks, the episode guard (no step
before reset or after the end, a reset that raises leaves the env needing a reset), top-down rendering and
pickling."""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from cagefree.config import merge_config
from cagefree.seeding import check_seed


def functional_float() -> type:
    """The float dtype of a functional twin's state and draws (``cagefree.protocols.FunctionalTwin``): JAX's
    default float, float64 where JAX runs with x64 enabled, else float32."""
    import jax

    return np.float64 if jax.config.jax_enable_x64 else np.float32


class CagefreeEnv(gym.Env):
    """Base of the scenario envs.

    Subclasses set ``metadata``, ``config_name`` (their ``configs/<name>.yaml``) and ``episode_metrics``
    (row name -> (info key, reduction), see ``cagefree.evaluation``), call ``_setup(params, config,
    render_mode)`` first in ``__init__``, ``_begin_episode()`` in ``reset`` and ``_check_step()`` at the start
    of ``step``, ``_end_episode()`` when the episode terminates or truncates; they provide ``dt`` (seconds per
    step) and ``_draw(renderer, belief)``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    config_name: str = ""
    episode_metrics: dict[str, tuple[str, str]] = {}
    world: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)  # rendered area (xmin, xmax, ymin, ymax), m
    render_size: tuple[int, int] = (600, 600)  # frame (width, height), px
    _renderer = None
    reset_options: tuple[str, ...] = ()  # the keys ``reset(options=...)`` accepts
    _status = "new"  # "new" (never reset, or the last reset raised), "running", "ended"

    def _setup(self, default_params, config, render_mode: str | None):
        """Validate ``config`` into the params dataclass and ``render_mode``; returns the params."""
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.params = merge_config(default_params, config)
        return self.params

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        raise NotImplementedError

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Check ``seed`` (None or an integer >= 0, NumPy integers included) and ``options`` (keys of
        ``reset_options``), then seed ``np_random``. Subclasses call this first: until their reset reaches
        ``_begin_episode`` the env counts as never reset, so a reset that raises leaves it usable by the next
        reset and refuses ``step`` meanwhile."""
        self._status = "new"
        seed = check_seed(seed)
        if options is not None:
            if not isinstance(options, Mapping):
                raise ValueError(f"reset options must be a dict or None, got {options!r}")
            unknown = sorted(set(options) - set(self.reset_options), key=str)
            if unknown:
                raise ValueError(f"unknown reset option(s) {unknown}; {type(self).__name__} accepts "
                                 f"{list(self.reset_options) or 'none'}")
        super().reset(seed=seed, options=options)

    def _streams(self, n: int) -> tuple[np.random.Generator, ...]:
        """``n`` independent generators for one episode, seeded by one draw of n seeds from ``np_random``
        (call after ``reset`` seeded it)."""
        return tuple(np.random.default_rng(s) for s in self.np_random.integers(0, 2**63 - 1, size=n))

    def _begin_episode(self) -> None:
        self._status = "running"

    def _end_episode(self) -> None:
        self._status = "ended"

    def _check_step(self) -> None:
        if self._status == "new":
            raise RuntimeError("call reset() before step()")
        if self._status == "ended":
            raise RuntimeError("the episode has ended (terminated or truncated); call reset() before step()")

    # -- rendering -------------------------------------------------------------------------------
    def render(self):
        return self.render_belief(None)

    def render_belief(self, belief):
        """Render the frame with a belief drawn over it (``BeliefWrapper.render`` calls this); None: the
        plain frame. Returns (H, W, 3) uint8 for ``rgb_array``."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        if self._status == "new":
            raise RuntimeError("call reset() before render()")
        from cagefree.envs.rendering import TopDownRenderer

        if self._renderer is None:
            self._renderer = TopDownRenderer(world=self.world, size=self.render_size, human=self.render_mode == "human",
                                             fps=self.metadata["render_fps"])
        self._renderer.clear()
        self._draw(self._renderer, belief)
        return self._renderer.show()

    def _draw(self, renderer, belief) -> None:
        raise NotImplementedError

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_renderer"}
