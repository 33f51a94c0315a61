"""Picklable helpers for tests that evaluate in worker processes (the spawned workers import this module)."""
from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np


class SlowAgent:
    """A random agent that sleeps ``delay`` s per ``act`` and appends "<pid> <seed>" to ``log`` at each reset."""

    def __init__(self, env: gym.Env, delay: float = 0.05, log: str | None = None):
        self.action_space = env.action_space
        self.delay, self.log = delay, log
        self.last_info: dict = {}

    def reset(self, seed: int | None = None) -> None:
        self.action_space.seed(seed)
        if self.log:
            with Path(self.log).open("a") as f:
                f.write(f"{os.getpid()} {seed}\n")

    def act(self, observation, info=None) -> np.ndarray:
        time.sleep(self.delay)
        return self.action_space.sample()


class FailingAgent(SlowAgent):
    """``SlowAgent`` (no delay by default) whose ``act`` raises ``ValueError`` in the episode with seed ``fail_seed``."""

    def __init__(self, env: gym.Env, fail_seed: int, delay: float = 0.0):
        super().__init__(env, delay=delay)
        self.fail_seed, self.seed = fail_seed, None

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.seed = seed

    def act(self, observation, info=None) -> np.ndarray:
        if self.seed == self.fail_seed:
            raise ValueError(f"planted failure in episode {self.seed}")
        return super().act(observation, info)


def wait_until(condition: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll ``condition`` until it holds or ``timeout`` s passed; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(poll)
    return condition()


def alive(pid: int) -> bool:
    """Running (a zombie, exited but not yet reaped, counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
