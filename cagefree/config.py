"""Config dicts -> frozen params dataclasses, and the YAML files under ``configs/``."""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

P = TypeVar("P")

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


def merge_config(params: P, config: Mapping[str, Any] | None, what: str = "config") -> P:
    """Return ``params`` (a dataclass instance) with the keys of ``config`` replaced.

    Raises:
        ValueError: a key is not a field of the dataclass; the message lists the allowed keys.
    """
    if not config:
        return params
    if not isinstance(config, Mapping):
        raise ValueError(f"{what} must be a dict, got {type(config).__name__}")
    allowed = [f.name for f in dataclasses.fields(params) if f.init]
    unknown = sorted(set(config) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {what} key(s) {unknown}; allowed keys are {sorted(allowed)}")
    return dataclasses.replace(params, **dict(config))


def load_yaml(name_or_path: str | Path) -> dict[str, Any]:
    """Load a YAML config by path, or by name from ``configs/`` (``"pedestrian_crossing"``)."""
    path = Path(name_or_path)
    if not path.suffix:
        path = CONFIG_DIR / f"{name_or_path}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"config file {path} not found (expected a YAML file or a name in {CONFIG_DIR})")
    with open(path) as f:
        return yaml.safe_load(f) or {}
