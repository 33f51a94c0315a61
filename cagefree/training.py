"""Train Stable-Baselines3 baselines on cagefree envs with RL Zoo hyper-parameter files.

``configs/sb3/<algo>.yml`` is an RL Zoo ``--conf-file``: env id -> ``n_timesteps``, ``policy``, ``n_envs``
(DummyVecEnv here: on two cores subprocesses do not pay), ``policy_kwargs`` (RL Zoo's string
``"dict(net_arch=[64, 64])"``, parsed here as literals only) and the algorithm's keyword arguments.
``train`` saves ``<name>.zip`` and a sidecar ``<name>.json`` (env_id, env_config, algo, policy, timesteps,
seed, the zip's ``sha256``, the model's ``observation_space`` and ``action_space`` (``space_to_json``) and,
with ``normalize`` observations, VecNormalize's final ``observation_normalization`` statistics) that
``cagefree.benchmark --sb3`` and ``SB3Agent.load`` read; ``verify_model`` checks a zip against its sidecar's
(or a given) sha256. torch and SB3 are imported lazily.
"""
from __future__ import annotations

import ast
import hashlib
import io
import json
import re
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from cagefree.config import CONFIG_DIR
from cagefree.jax_setup import check_threads

ALGOS = ("ppo", "sac")
MAX_MODEL_BYTES = 2**30  # a model zip, and the sum of its entries unpacked, are at most 1 GiB
_SHA256 = re.compile(r"[0-9a-f]{64}")


def sidecar_path(model_path: str | Path) -> Path:
    """The metadata file ``train`` writes next to a model: ``<name>.json``."""
    return Path(model_path).with_suffix(".json")


def read_sidecar(model_path: str | Path) -> dict[str, Any]:
    """A model's sidecar metadata ({} where it has none); ValueError if it is not a JSON object or its
    ``sha256`` is not 64 lowercase hex digits."""
    path = sidecar_path(model_path)
    if not path.exists():
        return {}
    try:
        meta = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"the sidecar {path} is not valid JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"the sidecar {path} must hold a JSON object, got {type(meta).__name__}")
    if "sha256" in meta:
        check_sha256(meta["sha256"], f"{path}: sha256")
    return meta


def check_sha256(value: Any, what: str) -> str:
    """``value`` if it is a sha256 hex digest (64 lowercase hex digits), else ValueError naming ``what``."""
    if not (isinstance(value, str) and _SHA256.fullmatch(value)):
        raise ValueError(f"{what}={value!r} is invalid: expected 64 lowercase hex digits")
    return value


def model_file(path: str | Path) -> Path:
    """The zip of a model path as SB3 resolves it (``path`` or ``path.zip``); FileNotFoundError if none."""
    path = Path(path)
    if path.is_file():
        return path
    if path.with_suffix(".zip").is_file():
        return path.with_suffix(".zip")
    raise FileNotFoundError(f"no SB3 model at {path} (expected a .zip written by scripts/train_sb3.py)")


def read_model(path: str | Path, sha256: str | None = None) -> tuple[Path, bytes]:
    """The model's file and bytes, read once and verified: a zip with a ``data`` entry whose sha256 equals
    the sidecar's ``sha256`` (where it has one) and ``sha256`` (where given, e.g. a shipped model's recorded
    hash). Raises FileNotFoundError (no file) or ValueError (not such a zip, over ``MAX_MODEL_BYTES``, or a
    hash differs)."""
    path = model_file(path)
    if path.stat().st_size > MAX_MODEL_BYTES:
        raise ValueError(f"{path} has {path.stat().st_size} bytes; an SB3 model may have at most {MAX_MODEL_BYTES}")
    content = path.read_bytes()
    digest = hashlib.sha256(content).hexdigest()
    recorded = read_sidecar(path).get("sha256")
    for what, expected in ((f"its sidecar {sidecar_path(path)} records", recorded), ("sha256= expects", sha256)):
        if expected is not None and check_sha256(expected, "sha256") != digest:
            raise ValueError(f"{path} has sha256 {digest}, but {what} {expected}: the file was changed after "
                             "its hash was recorded; restore or retrain it")
    try:
        with zipfile.ZipFile(io.BytesIO(content)) as archive:
            if "data" not in archive.namelist():
                raise ValueError(f"{path} is a zip without a 'data' entry, not an SB3 model")
            unpacked = sum(info.file_size for info in archive.infolist())
            if unpacked > MAX_MODEL_BYTES:
                raise ValueError(f"{path} unpacks to {unpacked} bytes; an SB3 model may have at most {MAX_MODEL_BYTES}")
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{path} is not a zip file (an SB3 model is a .zip saved by model.save)") from exc
    return path, content


def verify_model(path: str | Path, sha256: str | None = None) -> Path:
    """Check a model before any work (see ``read_model``); returns its resolved path."""
    return read_model(path, sha256)[0]


def space_to_json(space: gym.Space) -> dict[str, Any] | None:
    """A Box or Discrete space as JSON (None for other spaces); ``space_from_json`` inverts it."""
    if isinstance(space, gym.spaces.Box):
        return {"type": "Box", "low": space.low.tolist(), "high": space.high.tolist(), "dtype": str(space.dtype)}
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    return None


def space_from_json(spec: Any, what: str = "space") -> gym.Space:
    """The space ``space_to_json`` wrote; ValueError naming ``what`` for anything else."""
    try:
        if spec["type"] == "Box":
            dtype = np.dtype(spec["dtype"])
            low, high = np.asarray(spec["low"], np.float64), np.asarray(spec["high"], np.float64)
            if dtype.kind not in "fiu" or low.shape != high.shape or np.any(np.isnan(low) | np.isnan(high)) \
                    or np.any(low > high):
                raise ValueError("needs a numeric dtype and low <= high of one shape")
            return gym.spaces.Box(low.astype(dtype), high.astype(dtype), dtype=dtype)
        if spec["type"] == "Discrete":
            n, start = spec["n"], spec.get("start", 0)
            if not (isinstance(n, int) and isinstance(start, int) and 1 <= n <= 2**31):
                raise ValueError("needs an integer n in [1, 2**31] and an integer start")
            return gym.spaces.Discrete(n, start=start)
        raise ValueError("type must be Box or Discrete")
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{what}={spec!r} is invalid: {exc}") from exc


def hyperparameters(env_id: str, algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """The YAML entry of ``env_id`` in ``configs/sb3/<algo>.yml`` (or ``path``); ValueError naming the ids
    that have one if ``env_id`` has none, FileNotFoundError if ``path`` does not exist."""
    import yaml

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    path = Path(path) if path else CONFIG_DIR / "sb3" / f"{algo}.yml"
    if not path.is_file():
        raise FileNotFoundError(f"no hyper-parameter file {path} (an RL Zoo YAML keyed by env id)")
    table = yaml.safe_load(path.read_text()) or {}
    if not isinstance(table, dict):
        raise ValueError(f"{path} must map env ids to hyper-parameters, got {type(table).__name__}")
    if env_id not in table:
        raise ValueError(f"{path} has no {algo} recipe for {env_id!r}; the ids with one are {sorted(table)} "
                         "(add an entry, or pass another file as hyperparams)")
    if not isinstance(table[env_id], dict):
        raise ValueError(f"{path}: the entry of {env_id!r} must be a mapping, got {table[env_id]!r}")
    return dict(table[env_id])


def parse_kwargs(text: str | dict) -> dict[str, Any]:
    """RL Zoo's ``"dict(key=literal, ...)"`` or ``"{'key': literal}"`` (or a dict) -> dict; anything but
    literals raises ValueError."""
    if isinstance(text, dict):
        return dict(text)
    if text.lstrip().startswith("{"):
        value = ast.literal_eval(text)
        if not isinstance(value, dict):
            raise ValueError(f"expected a dict literal, got {text!r}")
        return value
    call = ast.parse(text, mode="eval").body
    if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "dict"
            and not call.args and all(kw.arg for kw in call.keywords)):
        raise ValueError(f"expected dict(key=value, ...), got {text!r}")
    try:
        return {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
    except ValueError as exc:
        raise ValueError(f"only literal values are supported in {text!r}") from exc


def train(env_id: str, algo: str, timesteps: int | None = None, seed: int = 0, out: str | Path = "models",
          env_config: dict | None = None, hyperparams_path: str | Path | None = None, progress: bool = True,
          threads: int | None = 1):
    """Train ``algo`` on ``env_id`` for ``timesteps`` steps (default: the file's ``n_timesteps``); saves
    ``<out>/<env name>_<algo>_seed<seed>.zip`` and its sidecar ``.json``.

    ``threads``: torch's intra-op threads while training (``torch.set_num_threads``, restored afterwards; None
    leaves torch's default, which on few cores is far slower for these small networks); with 1, XLA is also
    made single-threaded (``use_single_threaded_xla``) if JAX has not started yet. Bad arguments and an env id
    without a recipe raise ValueError before anything is built.

    Returns (model, path).
    """
    hp = hyperparameters(env_id, algo, hyperparams_path)
    if threads is not None:
        check_threads(threads)
    n_timesteps = hp.pop("n_timesteps", None)
    timesteps = int(timesteps if timesteps is not None else n_timesteps or 0)
    if timesteps < 1:
        raise ValueError(f"give timesteps >= 1 or n_timesteps in the hyper-parameters of {env_id!r}")
    if threads == 1:
        from cagefree.jax_setup import _jax_backends_initialised, use_single_threaded_xla

        if not _jax_backends_initialised():
            use_single_threaded_xla()
    import torch

    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        return _train(env_id, algo, hp, timesteps, seed, Path(out), env_config, progress)
    finally:
        torch.set_num_threads(previous)


def _train(env_id: str, algo: str, hp: dict[str, Any], timesteps: int, seed: int, out: Path,
           env_config: dict | None, progress: bool):
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    import cagefree  # noqa: F401

    policy = hp.pop("policy", "MlpPolicy")
    n_envs = int(hp.pop("n_envs", 1))
    if "policy_kwargs" in hp:
        hp["policy_kwargs"] = parse_kwargs(hp["policy_kwargs"])
    env_kwargs = {"config": env_config} if env_config else None
    venv = make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    normalize = hp.pop("normalize", False)
    if normalize:  # RL Zoo's VecNormalize; the observation statistics go into the sidecar (SB3Agent applies them)
        from stable_baselines3.common.vec_env import VecNormalize

        venv = VecNormalize(venv, **({} if normalize is True else parse_kwargs(normalize)))

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=timesteps, desc=f"{algo} {env_id}", unit="step", disable=not progress)

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    model = getattr(sb3, algo.upper())(policy, venv, seed=seed, device="cpu", verbose=0, **hp)
    model.learn(total_timesteps=timesteps, callback=Progress())
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{env_id.split('/')[-1]}_{algo}_seed{seed}.zip"
    model.save(path)
    meta = {"env_id": env_id, "env_config": env_config or {}, "algo": algo, "policy": policy,
            "timesteps": timesteps, "seed": seed, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    for key in ("observation_space", "action_space"):
        spec = space_to_json(getattr(model, key))
        if spec is not None:
            meta[key] = spec
    if getattr(venv, "norm_obs", False):
        meta["observation_normalization"] = {"mean": venv.obs_rms.mean.tolist(), "var": venv.obs_rms.var.tolist(),
                                             "clip": float(venv.clip_obs), "epsilon": float(venv.epsilon)}
    sidecar_path(path).write_text(json.dumps(meta, indent=1))
    venv.close()
    return model, path
