import os

from cagefree.jax_setup import use_single_threaded_xla  # does not import jax

use_single_threaded_xla()

os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402

import cagefree  # noqa: E402,F401

PC = "cagefree/PedestrianCrossing-v0"


def smoke_episode(agent, env, seed: int = 0):
    """Run one seeded episode of ``agent`` on ``env`` (bounded by the env's own end), checking every action is in
    the action space; returns the last info and the agent's last ``last_info``."""
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    for _ in range(100_000):
        action = agent.act(obs, info)
        assert env.action_space.contains(action), action
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return info, agent.last_info
    raise AssertionError("the episode did not end")


@pytest.fixture
def pc_env():
    env = gym.make(PC, config={"max_steps": 8})
    yield env
    env.close()
