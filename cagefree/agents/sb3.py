"""``SB3Agent``: a trained Stable-Baselines3 policy behind the Agent API (torch is imported lazily).

Loading never unpickles: SB3 stores some attributes of a model as cloudpickle (``:serialized:`` entries of the
zip's ``data`` JSON), and unpickling runs whatever code the file holds. ``SB3Agent.load`` hands SB3 every such
entry it needs through ``custom_objects`` (spaces from the sidecar or the env, the policy class from the
algorithm's aliases, harmless constants for the training-only state) and refuses a file with any other
pickled entry. What stays trusted: the weights (``.pth`` entries, read by ``torch.load(weights_only=True)``),
the sidecar JSON, and gymnasium, SB3 and torch themselves.

Inference runs on torch's global thread count, which this module leaves alone: call
``torch.set_num_threads(1)`` yourself for these small networks on few cores (``cagefree.training.train`` and
``scripts/train_sb3.py --threads`` set it for training).
"""
from __future__ import annotations

import copy
import dataclasses
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from cagefree.agents.base import BaseAgent, check_trained_spaces
from cagefree.config import Validated, merge_config, param
from cagefree.training import check_sha256, read_model, read_sidecar, space_from_json

ALGORITHMS = ("ppo", "sac", "td3", "ddpg")  # those whose pickled entries load_model can replace (A2C pickles
# its default policy_kwargs: RMSprop)

# Pickled entries of a model that only training reads: replaced by these values (``learning_rate`` and
# ``clip_range`` are pickled only when they are schedules; the loaded model predicts, it does not resume).
TRAINING_ONLY = {"_last_obs": None, "_last_episode_starts": None, "_last_original_obs": None,
                 "ep_info_buffer": None, "ep_success_buffer": None, "lr_schedule": None, "learning_rate": 0.0,
                 "clip_range": 0.2, "clip_range_vf": None, "rollout_buffer_class": None,
                 "replay_buffer_class": None, "train_freq": 1, "action_noise": None}
# Buffer sizes read from the file would allocate memory at load: bounded to one step, as predict needs none.
BUFFERS = {"n_steps": 1, "n_envs": 1, "buffer_size": 1, "rollout_buffer_kwargs": {}, "replay_buffer_kwargs": {}}


def load_model(content: bytes, algo: str, observation_space: gym.Space, action_space: gym.Space,
               policy: str = "MlpPolicy", where: str = "the model"):
    """The SB3 ``algo`` model saved in the zip ``content``, loaded without unpickling anything (CPU).

    Raises ValueError for an unknown ``algo`` or ``policy`` alias, a ``data`` entry pickled by the file that
    is not replaced here (named in the message), or weights that do not fit the policy and spaces.
    """
    import stable_baselines3 as sb3

    if algo not in ALGORITHMS:
        raise ValueError(f"algo={algo!r} is invalid: cagefree loads SB3 models of {list(ALGORITHMS)}")
    cls = getattr(sb3, algo.upper())
    if policy not in cls.policy_aliases:
        raise ValueError(f"policy={policy!r} is invalid for {algo}: expected one of {sorted(cls.policy_aliases)}")
    with zipfile.ZipFile(io.BytesIO(content)) as archive:
        try:
            data = json.loads(archive.read("data"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise ValueError(f"the 'data' entry of {where} is not JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"the 'data' entry of {where} must be a JSON object, got {type(data).__name__}")
    custom = copy.deepcopy({"policy_class": cls.policy_aliases[policy], "observation_space": observation_space,
                            "action_space": action_space, **BUFFERS})  # SB3 keeps (and may change) these objects
    pickled = [k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v]
    custom.update({k: TRAINING_ONLY[k] for k in pickled if k in TRAINING_ONLY})
    refused = [k for k in pickled if k not in custom]
    if refused:
        raise ValueError(f"{where} stores {refused} as pickled (cloudpickle) data, which cagefree does not load: "
                         "unpickling runs code from the file. Only the entries "
                         f"{sorted({'policy_class', 'observation_space', 'action_space', *TRAINING_ONLY})} may be "
                         "pickled (they are replaced on loading)")
    try:
        return cls.load(io.BytesIO(content), device="cpu", custom_objects=custom)
    except (RuntimeError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"the weights of {where} do not fit a {algo} {policy} on observation space "
                         f"{observation_space} and action space {action_space}: {exc}") from exc


@dataclasses.dataclass(frozen=True)
class SB3Settings(Validated):
    """``path``: the model's .zip (required); ``algo``: None = the sidecar's, else guessed from the file name;
    ``sha256``: the hash the file must have (e.g. a shipped model's recorded hash), besides the sidecar's."""

    path: str = param("",
        doc="the trained model's .zip (required)")
    algo: str | None = param(None, choices=ALGORITHMS,
        doc="SB3 algorithm (None: the sidecar's, else guessed from the file name)")
    deterministic: bool = param(True,
        doc="act with the policy's deterministic action")
    sha256: str | None = param(None,
        doc="the hash the file must have, besides its sidecar's")

    def check(self) -> None:
        if self.sha256 is not None:
            check_sha256(self.sha256, "SB3Settings.sha256")
        trained = read_sidecar(self.path).get("algo") if self.path else None  # early, not at the first load
        if self.algo and trained and self.algo != trained:
            raise ValueError(f"SB3Settings.algo={self.algo!r} is invalid: {self.path} is a {trained!r} model "
                             "(its sidecar says so)")


class SB3Agent(BaseAgent):
    """Wraps an SB3 model (``policy.predict``); deterministic actions unless ``deterministic=False``.

    ``policy`` is the SB3 algorithm object (``PPO``, ``SAC``, ...); pickling the agent pickles it.
    ``observation_normalization`` ({mean, var, clip, epsilon}, as ``cagefree.training`` saves VecNormalize's
    statistics) is applied to each observation before the policy sees it, as VecNormalize did in training.
    """

    Settings = SB3Settings

    def __init__(self, policy, deterministic: bool = True, observation_normalization: dict | None = None):
        super().__init__(None, policy.action_space, policy.observation_space)
        self.policy = policy
        self.deterministic = deterministic
        self.observation_normalization = None
        if observation_normalization is not None:
            self.observation_normalization = self._normalization(observation_normalization)

    def _normalization(self, norm: Any) -> tuple[np.ndarray, np.ndarray, float]:
        """(mean, scale, clip) of VecNormalize's statistics; ValueError unless they fit the observations."""
        shape = self.observation_space.shape
        try:
            mean, var = np.asarray(norm["mean"], np.float64), np.asarray(norm["var"], np.float64)
            clip, epsilon = float(norm["clip"]), float(norm["epsilon"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"observation_normalization needs numeric mean, var, clip and epsilon: {exc}") from exc
        if mean.shape != shape or var.shape != shape or not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var))
                                                            and np.all(var >= 0)):
            raise ValueError(f"observation_normalization needs finite mean and finite var >= 0 of shape {shape}, "
                             f"got shapes {mean.shape} and {var.shape}")
        if not (np.isfinite(clip) and clip > 0 and np.isfinite(epsilon) and epsilon >= 0 and np.all(var + epsilon > 0)):
            raise ValueError(f"observation_normalization needs finite clip > 0 and epsilon >= 0 with var + epsilon "
                             f"> 0, got clip={clip} and epsilon={epsilon}")
        return mean, np.sqrt(var + epsilon), clip

    @classmethod
    def from_env(cls, env: gym.Env, **overrides: Any) -> SB3Agent:
        """``load`` with the validated ``Settings`` (unknown keys or bad values raise ValueError)."""
        s = merge_config(cls.Settings(), overrides, what="sb3 setting")
        if not s.path:
            raise ValueError("the sb3 agent needs path=<model.zip> (written by scripts/train_sb3.py)")
        return cls.load(s.path, algo=s.algo, deterministic=s.deterministic, env=env, sha256=s.sha256)

    @classmethod
    def load(cls, path: str | Path, algo: str | None = None, deterministic: bool = True,
             env: gym.Env | None = None, sha256: str | None = None) -> SB3Agent:
        """Load a saved model (``.zip``) without unpickling (``load_model``), verified against the sidecar's
        and the given ``sha256`` (``cagefree.training.read_model``), with the sidecar's observation
        normalisation. ``algo``: the sidecar's, else guessed from the file name. The spaces are the sidecar's
        where it records them, else the env's (then ``env`` is required); with ``env``, a model trained on
        other observation or action spaces raises ValueError."""
        path, content = read_model(path, sha256)
        meta = read_sidecar(path)
        if algo and meta.get("algo") and algo != meta["algo"]:
            raise ValueError(f"algo={algo!r} but {path} is a {meta['algo']!r} model (its sidecar says so)")
        algo = algo or meta.get("algo") or next((a for a in ALGORITHMS if a in path.stem.lower()), "")
        if algo not in ALGORITHMS:
            raise ValueError(f"cannot tell the SB3 algorithm of {path}; pass algo= one of {ALGORITHMS}")
        spaces = {}
        for key in ("observation_space", "action_space"):
            if key in meta:
                spaces[key] = space_from_json(meta[key], f"{path.with_suffix('.json')}: {key}")
            elif env is not None:
                spaces[key] = getattr(env, key)
            else:
                raise ValueError(f"{path} has no sidecar {key}: pass env= so the model is loaded on its spaces")
        model = load_model(content, algo, spaces["observation_space"], spaces["action_space"],
                           meta.get("policy", "MlpPolicy"), str(path))
        agent = cls(model, deterministic, meta.get("observation_normalization"))
        if env is not None:
            agent.check_compatible(env)
        return agent

    def check_compatible(self, env: gym.Env) -> None:
        """ValueError unless the env's spaces have the model's space types and shapes (``check_trained_spaces``)."""
        check_trained_spaces(self, env)

    def _act(self, obs: np.ndarray, info: dict | None):
        if self.observation_normalization is not None:
            mean, scale, clip = self.observation_normalization
            obs = np.clip((obs - mean) / scale, -clip, clip).astype(np.float32)
        action, _ = self.policy.predict(obs, deterministic=self.deterministic)
        return action, {}
