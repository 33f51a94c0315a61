"""Config dicts -> validated frozen dataclasses, and the YAML files under ``configs/``.

Every params and settings dataclass of the package derives from ``Validated`` and declares its fields with
``param(default, ...)``: on construction each value is checked against its type annotation (``bool`` only
accepts a bool, ``int`` an integral finite number, ``float`` a finite number representable in float32 (|v| <=
3.4e38, so that no bound or observation built from it overflows), tuples their length) and its declared range,
lists become tuples, and a bad value raises ``ValueError`` naming the field, the value and what is allowed.
Cross-field rules go in ``check()``; ``whole_ratio`` checks a sub-step count such as ``dt / dtc``. A class
attribute ``renamed = {"old": "new"}`` lists fields that were renamed: ``merge_config`` rejects an old key
with a message that names the new one.
"""
from __future__ import annotations

import dataclasses
import importlib
import math
import numbers
import os
import re
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

P = TypeVar("P")
FLOAT32_MAX = float(np.finfo(np.float32).max)  # |v| of a finite float field is at most this

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


@dataclasses.dataclass(frozen=True)
class Bounds:
    """Allowed values of a field (or of each entry of a tuple field)."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    length: int | None = None      # tuple fields: required length
    allow_inf: bool = False        # float fields: accept ±inf
    max_length: int | None = None  # variable-length tuple fields: at most this many entries

    def describe(self) -> str:
        parts = [f">= {self.ge}" * (self.ge is not None), f"> {self.gt}" * (self.gt is not None),
                 f"<= {self.le}" * (self.le is not None), f"< {self.lt}" * (self.lt is not None)]
        text = " and ".join(p for p in parts if p)
        if self.choices is not None:
            text = f"one of {list(self.choices)}"
        return text

    def contains(self, v) -> bool:
        if self.choices is not None:
            return v in self.choices
        return ((self.ge is None or v >= self.ge) and (self.gt is None or v > self.gt)
                and (self.le is None or v <= self.le) and (self.lt is None or v < self.lt))


@dataclasses.dataclass(frozen=True)
class FieldDoc:
    """What a settings field means: ``doc`` (one phrase), ``unit`` ("" where it has none) and ``thesis`` (the
    value the thesis or the authors' code used, as text; "" where they have none, e.g. our own options)."""

    doc: str = ""
    unit: str = ""
    thesis: str = ""


def param(default: Any, *, ge=None, gt=None, le=None, lt=None, choices=None, length=None,
          allow_inf: bool = False, max_length: int | None = None, doc: str = "", unit: str = "",
          thesis: str = "") -> Any:
    """A dataclass field with a default and the bounds ``Validated`` checks (``choices`` for strings; the
    numeric bounds apply to each entry of a tuple field), documented by ``doc``, ``unit`` and ``thesis``
    (``FieldDoc``; ``field_docs`` reads them)."""
    bounds = Bounds(ge, gt, le, lt, tuple(choices) if choices is not None else None, length, allow_inf, max_length)
    return dataclasses.field(default=default, metadata={"bounds": bounds, "doc": FieldDoc(doc, unit, thesis)})


def field_docs(cls: type) -> dict[str, tuple[Any, Bounds, FieldDoc]]:
    """Field name -> (default, bounds, ``FieldDoc``) of a ``Validated`` dataclass, in declaration order."""
    return {f.name: (f.default, f.metadata.get("bounds", Bounds()), f.metadata.get("doc", FieldDoc()))
            for f in dataclasses.fields(cls) if f.init}


def whole_ratio(params: Any, numerator: str, denominator: str, low: int, high: int, why: str = "") -> int:
    """The whole number ``numerator / denominator`` of two fields of ``params`` (e.g. sub-steps per env step,
    ``dt / dtc``). Raises ValueError naming both fields, their values and the limits unless the ratio is an
    integer (to a relative 1e-6) in [low, high]."""
    value, step = getattr(params, numerator), getattr(params, denominator)
    ratio = value / step
    n = round(ratio)
    if abs(ratio - n) > 1e-6 * max(1.0, ratio) or not low <= n <= high:
        name = type(params).__name__
        raise ValueError(f"{name}.{numerator}={value!r} is invalid: expected a multiple of {denominator} "
                         f"({name}.{denominator}={step!r}), at least {low} and at most {high} times it{why}; "
                         f"got {ratio:.6g} times")
    return int(n)


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _fail(where: str, value: Any, expected: str):
    raise ValueError(f"{where}={value!r} is invalid: expected {expected}")


def coerce(value: Any, tp: Any, where: str, bounds: Bounds = Bounds()) -> Any:
    """Check ``value`` against the annotation ``tp`` and ``bounds``; return it normalised (lists -> tuples,
    integral floats -> int for int fields, ints -> float for float fields)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return coerce(value, inner[0], where, bounds)
    if tp is Any:
        return value
    if origin is tuple:
        if isinstance(value, str) or not hasattr(value, "__iter__"):
            _fail(where, value, f"a list of {_type_name(args[0]) if args else 'values'}")
        items = list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            types_ = [args[0]] * len(items)
            if bounds.length is not None and len(items) != bounds.length:
                _fail(where, value, f"a list of length {bounds.length}")
            if bounds.max_length is not None and len(items) > bounds.max_length:
                raise ValueError(f"{where} has {len(items)} entries: expected at most {bounds.max_length}")
        else:
            types_ = list(args)
            if len(items) != len(types_):
                _fail(where, value, f"a list of length {len(types_)}")
        entry = dataclasses.replace(bounds, length=None, max_length=None)
        return tuple(coerce(v, t, f"{where}[{i}]", entry) for i, (v, t) in enumerate(zip(items, types_)))
    if tp is bool:
        if not isinstance(value, bool | np.bool_):
            _fail(where, value, "true or false")
        return bool(value)
    if tp is str:
        if not isinstance(value, str):
            _fail(where, value, "a string" + (f", {bounds.describe()}" if bounds.describe() else ""))
        if not bounds.contains(value):
            _fail(where, value, bounds.describe())
        return value
    if tp in (int, float):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            _fail(where, value, f"a number ({_type_name(tp)})")
        if tp is int and isinstance(value, numbers.Integral):
            v = int(value)  # exact: float() would round ints beyond 2**53
        else:
            v = float(value)
            if math.isnan(v) or (math.isinf(v) and not (tp is float and bounds.allow_inf)):
                _fail(where, value, "a finite number")
            if tp is float and not math.isinf(v) and abs(v) > FLOAT32_MAX:
                _fail(where, value, f"a number of magnitude <= {FLOAT32_MAX:.4g} (float32)")
            if tp is int:
                if v != int(v):
                    _fail(where, value, "an integer")
                v = int(v)
        if not bounds.contains(v):
            _fail(where, value, bounds.describe())
        return v
    return value  # other annotations (nested dataclasses, arrays) are the class's own business


class Validated:
    """Mixin for frozen dataclasses: validates every field on construction (see module docstring)."""

    renamed: typing.ClassVar[Mapping[str, str]] = {}  # old field name -> new one, for merge_config's message

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            if not f.init:
                continue
            bounds = f.metadata.get("bounds", Bounds())
            value = coerce(getattr(self, f.name), hints.get(f.name, Any), f"{type(self).__name__}.{f.name}", bounds)
            object.__setattr__(self, f.name, value)
        self.check()

    def check(self) -> None:
        """Cross-field rules; raise ValueError naming the fields."""


def merge_config(params: P, config: Mapping[str, Any] | None, what: str = "config") -> P:
    """Return ``params`` (a dataclass instance) with the keys of ``config`` replaced (and validated).

    Raises:
        ValueError: a key is not a field of the dataclass (the message lists the allowed keys, or names the
            new key of one in the dataclass's ``renamed`` table), or a value is invalid.
    """
    if config is None:
        return params
    if not isinstance(config, Mapping):
        raise ValueError(f"{what} must be a dict, got {type(config).__name__}")
    if not config:
        return params
    allowed = [f.name for f in dataclasses.fields(params) if f.init]
    unknown = sorted(set(config) - set(allowed), key=str)
    renamed = {k: v for k, v in getattr(params, "renamed", {}).items() if k in unknown}
    if renamed:
        moves = ", ".join(f"{old!r} was renamed to {new!r}" for old, new in renamed.items())
        raise ValueError(f"{what} key(s) renamed: {moves}")
    if unknown:
        raise ValueError(f"unknown {what} key(s) {unknown}; allowed keys are {sorted(allowed)}")
    return dataclasses.replace(params, **dict(config))


NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def check_name(name: Any, what: str) -> str:
    """``name`` if it can be a file name (letters, digits, ``_ . -``, starting with a letter or digit, no
    ``..``), else ValueError naming ``what`` and the value."""
    if not (isinstance(name, str) and NAME_PATTERN.fullmatch(name) and ".." not in name):
        raise ValueError(f"{what} {name!r} is not a valid name: use letters, digits, '_', '.' and '-', starting "
                         "with a letter or digit, without '..' (it becomes a file name)")
    return name


MODULE_PATTERN = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def check_module(module: Any, package: str, what: str, allow_external: bool = False) -> str:
    """``module`` if it is a dotted module name inside ``package`` (``package`` itself or ``package.*``), or
    any module name when ``allow_external``; else ValueError naming ``what`` (a config can import only
    modules of this package unless the user allows others)."""
    if not (isinstance(module, str) and MODULE_PATTERN.fullmatch(module)):
        raise ValueError(f"{what} {module!r} is not a module name (expected e.g. {package}.name)")
    if not (allow_external or module == package or module.startswith(package + ".")):
        raise ValueError(f"{what} {module!r} is outside {package}: a config may only import {package}.* "
                         "(pass allow_external_modules=True, or --allow-external-modules, to import other modules)")
    return module


_VARIABLE = re.compile(r"\$\{(\w+)(?::-([^}]*))?\}|\$(\w+)")


def load_entry_point(spec: str, what: str) -> Any:
    """The attribute a ``"module:attribute"`` string names, imported; ValueError naming ``what`` and the string
    when it is malformed or does not import."""
    module, _, attribute = spec.partition(":")
    if not module or not attribute:
        raise ValueError(f"{what}: an entry point is 'module:attribute', got {spec!r}")
    try:
        return getattr(importlib.import_module(module), attribute)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"{what}: entry point {spec!r} not found: it does not import ({err})") from err


def expand_path(text: str, base: str | Path) -> str:
    """``text`` with environment variables expanded (``${VAR:-default}``: the default when VAR is unset or
    empty; ``${VAR}``, ``$VAR``: ValueError when unset) and ``~`` expanded; a relative result is resolved
    against the folder ``base``."""
    def value(match: re.Match) -> str:
        name = match.group(1) or match.group(3)
        if match.group(2) is not None:
            return os.environ.get(name) or match.group(2)
        if name not in os.environ:
            raise ValueError(f"!path {text!r}: environment variable {name} is not set (set it, or give a "
                             f"default: ${{{name}:-default}})")
        return os.environ[name]

    path = Path(_VARIABLE.sub(value, text)).expanduser()
    return str(path if path.is_absolute() else (Path(base) / path).resolve())


class _ConfigLoader(yaml.SafeLoader):
    """SafeLoader with the tag ``!path`` (see ``load_yaml``); ``base`` is the config file's folder."""

    base: Path = Path(".")


def _construct_path(loader: _ConfigLoader, node: yaml.Node) -> str:
    if not isinstance(node, yaml.ScalarNode):
        raise yaml.constructor.ConstructorError(None, None, "!path expects a string", node.start_mark)
    return expand_path(loader.construct_scalar(node), loader.base)


_ConfigLoader.add_constructor("!path", _construct_path)


def load_yaml(name_or_path: str | Path) -> dict[str, Any]:
    """Load a YAML config by path, or by name from ``configs/`` (its file stem).

    Values tagged ``!path`` (e.g. ``data_dir: !path ${CAGEFREE_DATA:-../data}``) are paths: environment
    variables are expanded (``expand_path``) and a relative path is resolved against the config file's folder,
    so the config works from any working folder.
    """
    path = Path(name_or_path)
    if not path.suffix:
        path = CONFIG_DIR / f"{check_name(str(name_or_path), 'config name')}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"config file {path} not found (expected a YAML file or a name in {CONFIG_DIR})")
    with open(path) as f:
        loader = _ConfigLoader(f)
        loader.base = path.resolve().parent
        try:
            data = loader.get_single_data() or {}
        except yaml.YAMLError as exc:
            raise ValueError(f"config file {path}: {exc}") from exc
        finally:
            loader.dispose()
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a mapping, got {type(data).__name__}")
    return data
