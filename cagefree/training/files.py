"""Model files on disk: a model's ``.zip`` and its JSON sidecar (``<name>.json``: env id, config, algorithm,
training budget, the zip's ``sha256``, the spaces as JSON), read and verified before anything is loaded."""
from __future__ import annotations

import hashlib
import io
import json
import re
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

ALGORITHMS = ("ppo", "sac")  # what `cagefree train` trains (both trainers)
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
    raise FileNotFoundError(f"no model at {path} (expected a .zip written by `cagefree train`)")


def read_model(path: str | Path, sha256: str | None = None, required_entry: str = "data") -> tuple[Path, bytes]:
    """The model's file and bytes, read once and verified: a zip with a ``required_entry`` (SB3: ``data``) whose sha256 equals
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
            if required_entry not in archive.namelist():
                kind = "an SB3 model" if required_entry == "data" else "a policy file"
                raise ValueError(f"{path} is a zip without a {required_entry!r} entry, not {kind}")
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


def recipe_entry(env_id: str, algo: str, folder: Path, path: str | Path | None = None) -> dict[str, Any]:
    """The YAML entry of ``env_id`` in ``<folder>/<algo>.yml`` (or ``path``), a recipe file keyed by env id:
    FileNotFoundError for a missing file, ValueError naming the ids that have one if ``env_id`` has none or
    for an entry that is not a mapping."""
    import yaml

    path = Path(path) if path else folder / f"{algo}.yml"
    if not path.is_file():
        raise FileNotFoundError(f"no recipe file {path} (a YAML file keyed by env id)")
    table = yaml.safe_load(path.read_text()) or {}
    if not isinstance(table, dict):
        raise ValueError(f"{path} must map env ids to recipes, got {type(table).__name__}")
    if env_id not in table:
        raise ValueError(f"{path} has no {algo} recipe for {env_id!r}; the ids with one are {sorted(table)} "
                         "(add an entry, or pass another file)")
    if not isinstance(table[env_id], dict):
        raise ValueError(f"{path}: the entry of {env_id!r} must be a mapping, got {table[env_id]!r}")
    return dict(table[env_id])
