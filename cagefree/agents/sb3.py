"""``SB3Agent``: a trained Stable-Baselines3 policy behind the Agent API (torch is imported lazily)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from cagefree.actions import clip_action
from cagefree.agents.base import BaseAgent

ALGORITHMS = ("ppo", "sac", "td3", "a2c", "ddpg", "dqn")


class SB3Agent(BaseAgent):
    """Wraps an SB3 model (``policy.predict``); deterministic actions unless ``deterministic=False``.

    ``policy`` is the SB3 algorithm object (``PPO``, ``SAC``, ...); pickling the agent pickles it.
    """

    def __init__(self, policy, deterministic: bool = True):
        super().__init__(policy.action_space, policy.observation_space)
        self.policy = policy
        self.deterministic = deterministic

    @classmethod
    def load(cls, path: str | Path, algo: str | None = None, deterministic: bool = True,
             env: gym.Env | None = None) -> SB3Agent:
        """Load a saved model (``.zip``); ``algo`` is guessed from the file name when not given. With ``env``,
        a model trained on other observation or action spaces raises ValueError."""
        import stable_baselines3 as sb3

        path = Path(path)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise FileNotFoundError(f"no SB3 model at {path} (expected a .zip written by scripts/train_sb3.py)")
        algo = (algo or next((a for a in ALGORITHMS if a in path.stem.lower()), "")).lower()
        if algo not in ALGORITHMS:
            raise ValueError(f"cannot tell the SB3 algorithm of {path}; pass algo= one of {ALGORITHMS}")
        agent = cls(getattr(sb3, algo.upper()).load(path, device="cpu"), deterministic)
        if env is not None:
            agent.check_compatible(env)
        return agent

    def check_compatible(self, env: gym.Env) -> None:
        """Raise ValueError unless the env's spaces have the model's types and shapes (bounds may differ: a
        shorter episode changes the time bound of an observation, not what the policy reads)."""
        for what, mine, theirs in (("action", self.action_space, env.action_space),
                                   ("observation", self.observation_space, env.observation_space)):
            if type(mine) is not type(theirs) or mine.shape != theirs.shape:
                raise ValueError(f"the SB3 model was trained with {what} space {mine}; this env has {theirs}")

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray:
        obs = self.check_observation(observation)
        action, _ = self.policy.predict(obs, deterministic=self.deterministic)
        self.last_info: dict[str, Any] = {}
        return clip_action(action, self.action_space)
