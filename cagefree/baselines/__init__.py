"""The shipped learned baselines: seed 0 of every (env id, algorithm) trained by ``cagefree train --ship``.

Each is ``<env name>_<algo>.zip`` with its sidecar ``<env name>_<algo>.json`` (env id, env config, trainer,
budget, learning curve of every training seed, the zip's ``sha256``) in this folder (``baselines/`` at the
repository root links here). ``agents.make("ppo" | "sac", env)`` loads the one for ``env``'s id.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym

BASELINE_DIR = Path(__file__).resolve().parent


def available(directory: str | Path | None = None) -> dict[tuple[str, str], Path]:
    """(env id, algo) -> zip of every shipped policy (a policy whose sidecar is unreadable is left out)."""
    found = {}
    for sidecar in sorted(Path(directory or BASELINE_DIR).glob("*.json")):
        try:
            meta = json.loads(sidecar.read_text())
            found[(meta["env_id"], meta["algo"])] = sidecar.with_suffix(".zip")
        except (ValueError, KeyError, TypeError):
            continue
    return {key: path for key, path in found.items() if path.is_file()}


def training_command(env_id: str, algo: str) -> str:
    """The command that trains (and ships) the baseline of ``env_id``."""
    return f"cagefree train --env {env_id} --algo {algo} --ship"


def policy_path(env_id: str, algo: str, directory: str | Path | None = None) -> Path:
    """The shipped zip of ``(env_id, algo)``; ValueError naming the training command if there is none."""
    shipped = available(directory)
    if (env_id, algo) not in shipped:
        have = sorted(e for e, a in shipped if a == algo)
        raise ValueError(f"no shipped {algo} policy for {env_id!r} (shipped {algo}: {have}); train one with "
                         f"`{training_command(env_id, algo)}`, or pass path= to a model of your own")
    return shipped[(env_id, algo)]


def env_id_of(env: gym.Env) -> str:
    """The registered id ``env`` was made from; ValueError for an env not made by ``gym.make``."""
    spec = getattr(env, "spec", None)
    if spec is None or not getattr(spec, "id", None):
        raise ValueError(f"{env} has no spec id: make it with gym.make(<id>) so its shipped policy can be found")
    return spec.id


def check_env_config(env: gym.Env, trained: dict[str, Any], where: str) -> None:
    """ValueError unless ``env`` has every setting the policy was trained with (``trained``: the sidecar's
    ``env_config``), read from the env's params or the config it was made with."""
    params = getattr(env.unwrapped, "params", None)
    made_with = dict((getattr(env, "spec", None) and env.spec.kwargs.get("config")) or {})
    for key, value in trained.items():
        have = getattr(params, key) if hasattr(params, key) else made_with.get(key, "<unset>")
        if json.dumps(have, default=repr) != json.dumps(value, default=repr):
            raise ValueError(f"{where} was trained with {key}={value!r}, but this env has {key}={have!r}: make "
                             f"it with gym.make({env_id_of(env)!r}, config={trained!r})")


def load(algo: str, env: gym.Env, path: str | Path | None = None, deterministic: bool = True):
    """The agent of a trained policy for ``env``: ``path`` or the shipped one of ``env``'s id. A framework-free
    policy file loads as ``MLPPolicy``, an SB3 zip as ``SB3Agent``; either is checked against the env's
    spaces and the sidecar's env config."""
    from cagefree.agents.mlp_policy import MLPPolicy
    from cagefree.agents.sb3 import SB3Agent
    from cagefree.training.files import read_sidecar

    path = Path(path) if path is not None else policy_path(env_id_of(env), algo)
    meta = read_sidecar(path)
    if meta.get("algo") not in (None, algo):
        raise ValueError(f"{path} is a {meta['algo']!r} policy, not {algo!r} (its sidecar says so)")
    check_env_config(env, meta.get("env_config") or {}, str(path))
    if meta.get("format", "").startswith("cagefree-mlp-policy"):
        return MLPPolicy.load(path, env)
    return SB3Agent.load(path, algo=algo, deterministic=deterministic, env=env)
