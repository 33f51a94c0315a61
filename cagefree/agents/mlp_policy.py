"""``MLPPolicy``: a trained actor network behind the Agent API, read from a framework-free policy file.

The file (written by ``cagefree.training.functional.save_policy``) is a zip of ``policy.json`` (the layout:
``kind`` gaussian | squashed_gaussian | categorical, ``activation``, ``hidden_layers``, action bounds) and
``policy.npz`` (float32 weights, read with ``allow_pickle=False``: loading runs no code from the file). The
action is deterministic: the Gaussian mean clipped into the action box, the tanh-squashed mean scaled into
it, or the most likely discrete action. Observations are normalised with the training statistics
``(obs - obs_mean) / sqrt(obs_var + obs_epsilon)`` first.
"""
from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from cagefree.agents.base import BaseAgent, check_trained_spaces
from cagefree.training.files import read_model, read_sidecar, space_from_json

KINDS = ("gaussian", "squashed_gaussian", "categorical")
ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0),
               "swish": lambda x: x / (1.0 + np.exp(-x)), "silu": lambda x: x / (1.0 + np.exp(-x))}


class MLPPolicy(BaseAgent):
    """Deterministic actions of an MLP actor: ``hidden`` [(kernel (in, out), bias (out,)), ...], ``head``
    (kernel, bias) giving the action mean or the logits, observation statistics ``obs_mean`` / ``obs_var``
    (shape of the observation)."""

    def __init__(self, layout: dict[str, Any], arrays: dict[str, np.ndarray], observation_space: gym.Space,
                 action_space: gym.Space, where: str = "the policy"):
        super().__init__(None, action_space, observation_space)
        kind, activation = layout.get("kind"), layout.get("activation")
        if kind not in KINDS or activation not in ACTIVATIONS:
            raise ValueError(f"{where}: kind={kind!r} and activation={activation!r} must be in {KINDS} and "
                             f"{sorted(ACTIVATIONS)}")
        if (kind == "categorical") != isinstance(action_space, gym.spaces.Discrete):
            raise ValueError(f"{where}: a {kind} policy cannot act in {action_space}")
        try:
            self.hidden = [(arrays[f"hidden_{i}_kernel"].astype(np.float64), arrays[f"hidden_{i}_bias"].astype(np.float64))
                           for i in range(int(layout["hidden_layers"]))]
            self.head = (arrays["head_kernel"].astype(np.float64), arrays["head_bias"].astype(np.float64))
            mean, var = arrays["obs_mean"].astype(np.float64), arrays["obs_var"].astype(np.float64)
            self.obs_scale = np.sqrt(var + float(layout.get("obs_epsilon", 1e-8)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where} lacks the weights its layout names: {exc}") from exc
        self.obs_mean = mean
        width = observation_space.shape[0] if observation_space.shape else 0
        for k, b in [*self.hidden, self.head]:
            if k.ndim != 2 or b.shape != (k.shape[1],) or k.shape[0] != width:
                raise ValueError(f"{where}: a layer of shape {k.shape} (bias {b.shape}) does not follow an input "
                                 f"of width {width}")
            width = k.shape[1]
        out = action_space.n if kind == "categorical" else int(np.prod(action_space.shape))
        if width != out or mean.shape != observation_space.shape or not np.all(np.isfinite(self.obs_scale)):
            raise ValueError(f"{where}: the head has {width} outputs and statistics of shape {mean.shape}; the "
                             f"spaces need {out} and {observation_space.shape}")
        self.kind, self.activation = kind, ACTIVATIONS[activation]
        if kind != "categorical":
            self.low = np.asarray(layout["action_low"], np.float64).reshape(action_space.shape)
            self.high = np.asarray(layout["action_high"], np.float64).reshape(action_space.shape)

    def forward(self, observation: np.ndarray) -> np.ndarray:
        """The head's output (mean or logits) for one observation (float64)."""
        x = (np.asarray(observation, np.float64) - self.obs_mean) / self.obs_scale
        for kernel, bias in self.hidden:
            x = self.activation(x @ kernel + bias)
        return x @ self.head[0] + self.head[1]

    def _act(self, observation: np.ndarray, info: dict | None):
        out = self.forward(observation)
        if self.kind == "categorical":
            return int(np.argmax(out)) + int(self.action_space.start), {}
        if self.kind == "squashed_gaussian":
            out = (self.high + self.low) / 2 + np.tanh(out) * (self.high - self.low) / 2
        return np.clip(out, self.low, self.high), {}

    @classmethod
    def load(cls, path: str | Path, env: gym.Env | None = None, sha256: str | None = None) -> MLPPolicy:
        """Load a policy zip, verified against its sidecar's (and the given) ``sha256``; the spaces are the
        sidecar's. With ``env``, spaces of another type or shape raise ValueError."""
        path, content = read_model(path, sha256, required_entry="policy.npz")
        meta = read_sidecar(path)
        spaces = {key: space_from_json(meta.get(key), f"{path.with_suffix('.json')}: {key}")
                  for key in ("observation_space", "action_space")}
        with zipfile.ZipFile(io.BytesIO(content)) as archive:
            try:
                layout = json.loads(archive.read("policy.json"))
                with np.load(io.BytesIO(archive.read("policy.npz")), allow_pickle=False) as npz:
                    arrays = {k: npz[k] for k in npz.files}
            except (KeyError, ValueError, UnicodeDecodeError) as exc:
                raise ValueError(f"{path} is not a policy file (policy.json + policy.npz): {exc}") from exc
        agent = cls(layout, arrays, spaces["observation_space"], spaces["action_space"], str(path))
        if env is not None:
            agent.check_compatible(env)
        return agent

    def check_compatible(self, env: gym.Env) -> None:
        """ValueError unless the env's spaces have the policy's space types and shapes (``check_trained_spaces``)."""
        check_trained_spaces(self, env)
