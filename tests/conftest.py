import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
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
