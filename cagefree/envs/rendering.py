"""A small top-down pygame renderer shared by the 2-D envs (headless for ``rgb_array``)."""
from __future__ import annotations

import os
from collections import deque

import numpy as np

from cagefree.geometry import covariance_ellipse

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

TRAIL_POINTS = 10_000  # the longest path a frame draws (its last points); every default episode fits
ROBOT_COLOUR = (40, 90, 200)   # RGB of the robot, its path and the body it pushes
OTHER_COLOUR = (200, 70, 40)   # RGB of what the robot watches or avoids, and of the force it applies


def trail(render_mode: str | None) -> deque:
    """Where an env keeps the path its frames draw: the last ``TRAIL_POINTS`` points when it renders, nothing
    (appends are dropped) when ``render_mode`` is None, so that an env that does not render holds no
    per-step history."""
    return deque(maxlen=TRAIL_POINTS if render_mode is not None else 0)


class TopDownRenderer:
    """Draws discs, lines and polylines in world metres onto a ``size``-pixel canvas."""

    def __init__(self, world: tuple[float, float, float, float], size: tuple[int, int] = (600, 600),
                 human: bool = False, fps: int = 10):
        import pygame

        self._pg = pygame
        self.xmin, self.xmax, self.ymin, self.ymax = world
        self.size = size
        self.human = human
        self.fps = fps
        if human:
            pygame.init()
            pygame.display.init()
            self.window = pygame.display.set_mode(size)
            self.clock = pygame.time.Clock()
        self.canvas = pygame.Surface(size)

    def _px(self, p) -> tuple[int, int]:
        w, h = self.size
        u = (p[0] - self.xmin) / (self.xmax - self.xmin) * w
        v = (self.ymax - p[1]) / (self.ymax - self.ymin) * h
        return int(round(u)), int(round(v))

    def _scale(self, length: float) -> int:
        return max(1, int(round(length / (self.xmax - self.xmin) * self.size[0])))

    def clear(self, colour=(255, 255, 255)) -> None:
        self.canvas.fill(colour)

    def line(self, a, b, colour, width: int = 1) -> None:
        self._pg.draw.line(self.canvas, colour, self._px(a), self._px(b), width)

    def polyline(self, points, colour, width: int = 1) -> None:
        pts = [self._px(p) for p in np.asarray(points)]
        if len(pts) >= 2:
            self._pg.draw.lines(self.canvas, colour, False, pts, width)

    def disc(self, centre, radius: float, colour) -> None:
        self._pg.draw.circle(self.canvas, colour, self._px(centre), self._scale(radius))

    def heading(self, centre, angle: float, length: float, colour) -> None:
        tip = (centre[0] + length * np.cos(angle), centre[1] + length * np.sin(angle))
        self.line(centre, tip, colour, 3)

    def ellipse(self, centre, cov, chi2: float, colour, width: int = 1) -> None:
        """The ellipse {x: (x−c)ᵀ cov⁻¹ (x−c) = chi2} of a 2-D covariance (``geometry.CHI2_2DOF_99``: 99%)."""
        points = covariance_ellipse(centre, cov, chi2, 40)
        self._pg.draw.lines(self.canvas, colour, True, [self._px(q) for q in points], width)

    def screen_rect(self, rect: tuple[int, int, int, int], colour, width: int = 0) -> None:
        """A rectangle (left, top, width, height) in canvas pixels; ``width`` 0 fills it."""
        self._pg.draw.rect(self.canvas, colour, self._pg.Rect(*(int(round(v)) for v in rect)), width)

    def screen_disc(self, centre, radius: int, colour, width: int = 0) -> None:
        """A disc (``width`` 0) or circle of ``radius`` px at canvas pixel ``centre``."""
        self._pg.draw.circle(self.canvas, colour, (int(round(centre[0])), int(round(centre[1]))), radius, width)

    def show(self) -> np.ndarray | None:
        """Return the frame (H, W, 3) uint8, or draw it to the window in human mode."""
        if self.human:
            self.window.blit(self.canvas, (0, 0))
            self._pg.event.pump()
            self._pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(np.array(self._pg.surfarray.pixels3d(self.canvas)), (1, 0, 2)).copy()

    def close(self) -> None:
        if self.human:
            self._pg.display.quit()
