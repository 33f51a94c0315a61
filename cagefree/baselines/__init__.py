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


def shipped(directory: str | Path | None = None) -> list[tuple[dict[str, Any], Path]]:
    """(sidecar, zip) of every shipped policy (one whose sidecar is unreadable or zip missing is left out)."""
    found = []
    for sidecar in sorted(Path(directory or BASELINE_DIR).glob("*.json")):
        try:
            meta = json.loads(sidecar.read_text())
            meta["env_id"], meta["algo"]
        except (ValueError, KeyError, TypeError):
            continue
        if sidecar.with_suffix(".zip").is_file():
            found.append((meta, sidecar.with_suffix(".zip")))
    return found


def available(directory: str | Path | None = None) -> dict[tuple[str, str], Path]:
    """(env id, algo) -> zip of the shipped policy trained on the id's default config (where one (env id,
    algo) has policies for several configs, e.g. two reward conventions, the default one)."""
    found: dict[tuple[str, str], tuple[int, Path]] = {}
    for meta, path in shipped(directory):
        key, specific = (meta["env_id"], meta["algo"]), len(meta.get("env_config") or {})
        if key not in found or specific < found[key][0]:
            found[key] = (specific, path)
    return {key: path for key, (_, path) in found.items()}


def variant_name(env_config: dict[str, Any]) -> str:
    """The file-name suffix of a policy trained with ``env_config`` ('' for the default config)."""
    import re

    return "".join(f"_{re.sub(r'[^A-Za-z0-9.]+', '-', f'{k}-{v}')}" for k, v in sorted(env_config.items()))


def training_command(env_id: str, algo: str) -> str:
    """The command that trains (and ships) the baseline of ``env_id``."""
    return f"cagefree train --env {env_id} --algo {algo} --ship"


def policy_path(env_id: str, algo: str, directory: str | Path | None = None, env: gym.Env | None = None) -> Path:
    """The shipped zip of ``(env_id, algo)``: with ``env``, the one trained with the most of ``env``'s settings
    (``check_env_config``); ValueError naming the training command if there is none."""
    candidates = [(meta, path) for meta, path in shipped(directory) if (meta["env_id"], meta["algo"]) == (env_id, algo)]
    if env is not None:
        def fits(meta: dict[str, Any]) -> bool:
            try:
                check_env_config(env, meta.get("env_config") or {}, "")
                return True
            except ValueError:
                return False

        candidates = [(meta, path) for meta, path in candidates if fits(meta)]
    if not candidates:
        have = sorted({meta["env_id"] for meta, _ in shipped(directory) if meta["algo"] == algo})
        raise ValueError(f"no shipped {algo} policy for {env_id!r}{' with this config' if env is not None else ''} "
                         f"(shipped {algo}: {have}); train one with `{training_command(env_id, algo)}`, or pass "
                         "path= to a model of your own")
    return max(candidates, key=lambda c: len(c[0].get("env_config") or {}))[1]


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

    path = Path(path) if path is not None else policy_path(env_id_of(env), algo, env=env)
    meta = read_sidecar(path)
    if meta.get("algo") not in (None, algo):
        raise ValueError(f"{path} is a {meta['algo']!r} policy, not {algo!r} (its sidecar says so)")
    check_env_config(env, meta.get("env_config") or {}, str(path))
    if meta.get("format", "").startswith("cagefree-mlp-policy"):
        return MLPPolicy.load(path, env)
    return SB3Agent.load(path, algo=algo, deterministic=deterministic, env=env)
