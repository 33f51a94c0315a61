"""``SB3Agent``: a trained Stable-Baselines3 policy behind the Agent API (torch is imported lazily)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from cagefree.actions import clip_action
from cagefree.agents.base import BaseAgent
from cagefree.training import read_sidecar

ALGORITHMS = ("ppo", "sac", "td3", "a2c", "ddpg", "dqn")


class SB3Agent(BaseAgent):
    """Wraps an SB3 model (``policy.predict``); deterministic actions unless ``deterministic=False``.

    ``policy`` is the SB3 algorithm object (``PPO``, ``SAC``, ...); pickling the agent pickles it.
    ``observation_normalization`` ({mean, var, clip, epsilon}, as ``cagefree.training`` saves VecNormalize's
    statistics) is applied to each observation before the policy sees it, as VecNormalize did in training.
    """

    def __init__(self, policy, deterministic: bool = True, observation_normalization: dict | None = None):
        super().__init__(policy.action_space, policy.observation_space)
        self.policy = policy
        self.deterministic = deterministic
        self.observation_normalization = None
        if observation_normalization is not None:
            norm = observation_normalization
            mean, var = np.asarray(norm["mean"], np.float64), np.asarray(norm["var"], np.float64)
            shape = self.observation_space.shape
            if mean.shape != shape or var.shape != shape or not (np.all(np.isfinite(mean)) and np.all(var >= 0)):
                raise ValueError(f"observation_normalization needs finite mean and var >= 0 of shape {shape}, "
                                 f"got shapes {mean.shape} and {var.shape}")
            self.observation_normalization = (mean, np.sqrt(var + float(norm["epsilon"])), float(norm["clip"]))

    @classmethod
    def load(cls, path: str | Path, algo: str | None = None, deterministic: bool = True,
             env: gym.Env | None = None) -> SB3Agent:
        """Load a saved model (``.zip``) and, from its sidecar ``.json`` where it has one, the observation
        normalisation; ``algo`` is guessed from the file name when not given. With ``env``, a model trained on
        other observation or action spaces raises ValueError."""
        import stable_baselines3 as sb3

        path = Path(path)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise FileNotFoundError(f"no SB3 model at {path} (expected a .zip written by scripts/train_sb3.py)")
        algo = (algo or next((a for a in ALGORITHMS if a in path.stem.lower()), "")).lower()
        if algo not in ALGORITHMS:
            raise ValueError(f"cannot tell the SB3 algorithm of {path}; pass algo= one of {ALGORITHMS}")
        agent = cls(getattr(sb3, algo.upper()).load(path, device="cpu"), deterministic,
                    read_sidecar(path).get("observation_normalization"))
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
        if self.observation_normalization is not None:
            mean, scale, clip = self.observation_normalization
            obs = np.clip((obs - mean) / scale, -clip, clip).astype(np.float32)
        action, _ = self.policy.predict(obs, deterministic=self.deterministic)
        self.last_info: dict[str, Any] = {}
        return clip_action(action, self.action_space)
