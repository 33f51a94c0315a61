import os

from cagefree.jax_setup import use_single_threaded_xla  # does not import jax

use_single_threaded_xla()

os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402

import cagefree  # noqa: E402,F401

PC = "cagefree/PedestrianCrossing-v0"


@pytest.fixture
def pc_env():
    env = gym.make(PC, config={"max_steps": 8})
    yield env
    env.close()
