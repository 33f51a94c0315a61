"""``SB3Agent``: a trained Stable-Baselines3 policy behind the Agent API (torch is imported lazily)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cagefree.agents.base import BaseAgent

ALGORITHMS = ("ppo", "sac", "td3", "a2c", "ddpg")


class SB3Agent(BaseAgent):
    """Wraps an SB3 model (``model.predict``); deterministic actions unless ``deterministic=False``."""

    def __init__(self, model, deterministic: bool = True):
        super().__init__(model.action_space, model.observation_space)
        self.model = model
        self.deterministic = deterministic

    @classmethod
    def load(cls, path: str | Path, algo: str | None = None, deterministic: bool = True) -> SB3Agent:
        """Load a saved model (``.zip``); ``algo`` is guessed from the file name when not given."""
        import stable_baselines3 as sb3

        path = Path(path)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise FileNotFoundError(f"no SB3 model at {path} (expected a .zip written by scripts/train_sb3.py)")
        algo = (algo or next((a for a in ALGORITHMS if a in path.stem.lower()), "")).lower()
        if algo not in ALGORITHMS:
            raise ValueError(f"cannot tell the SB3 algorithm of {path}; pass algo= one of {ALGORITHMS}")
        return cls(getattr(sb3, algo.upper()).load(path, device="cpu"), deterministic)

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray:
        action, _ = self.model.predict(np.asarray(observation, np.float32), deterministic=self.deterministic)
        self.last_info: dict[str, Any] = {}
        return np.clip(action, self.action_space.low, self.action_space.high)
