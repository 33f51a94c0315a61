"""The agent documentation made from the code: the README's agent table and the settings reference of
``docs/agents.md``, from the registry (``agents.SUMMARIES``) and each settings dataclass's field docs
(``config.param(doc=, unit=, thesis=)``).

Each lives between two markers in its file; ``tests/test_agent_docs.py`` fails when a file drifts from the
code, and ``python -m cagefree.agents.reference --write`` rewrites both blocks.
"""
from __future__ import annotations

import argparse
import inspect
import re
from pathlib import Path

from cagefree.config import CONFIG_DIR, Bounds, FieldDoc, field_docs, load_yaml

ROOT = Path(__file__).resolve().parents[2]
TABLE = ("README.md", "agent-table")                   # (file under the repository root, marker name)
REFERENCE = ("docs/agents.md", "settings-reference")


def _settings_class(factory) -> type | None:
    from cagefree.agents import _settings_class

    return _settings_class(factory)


def _factories() -> dict[str, object]:
    from cagefree import agents

    return {name: agents.factory_of(name) for name in agents.REGISTRY}


def _value(value) -> str:
    if isinstance(value, tuple):
        return "(" + ", ".join(_value(v) for v in value) + ")"
    if isinstance(value, float):
        return f"{value:g}"
    if value == "":
        return '""'
    return "None" if value is None else str(value)


def _allowed(bounds: Bounds) -> str:
    return bounds.describe() or ""


def _settings_keys(factory) -> str:
    """``field`` default, ... of the factory's settings (or of its keyword parameters, for a function)."""
    settings = _settings_class(factory)
    if settings is not None:
        items = [(name, default) for name, (default, _, _) in field_docs(settings).items()]
    elif isinstance(factory, type):
        items = []
    else:
        items = [(p.name, p.default) for p in inspect.signature(factory).parameters.values()
                 if p.kind is p.KEYWORD_ONLY or (p.default is not p.empty)]
    return ", ".join(f"`{name}` {_value(default)}" for name, default in items)


def readme_table() -> str:
    """The README's agent table: name, what (the registry's summary), class and settings with defaults."""
    from cagefree import agents

    rows = ["| name (`agents.make`) | what | settings (defaults; a scenario's in `configs/<scenario>.yaml`) |",
            "|---|---|---|"]
    for name, factory in _factories().items():
        rows.append(f"| `{name}` | {agents.SUMMARIES.get(name, '')} | {_settings_keys(factory)} |")
    return "\n".join(rows)


def scenario_settings() -> dict[str, dict[str, dict]]:
    """Agent name -> scenario config name -> the settings its ``agents:`` section gives (the thesis' settings,
    ``configs/<scenario>.yaml``)."""
    found: dict[str, dict[str, dict]] = {}
    for path in sorted(CONFIG_DIR.glob("*.yaml")):
        for name, settings in ((load_yaml(path.stem).get("agents") or {}).items()):
            found.setdefault(name, {})[path.stem] = settings or {}
    return found


def settings_reference() -> str:
    """One table per settings dataclass: field, default, unit, allowed values, the thesis' value (the field's
    own note and every scenario config's value), meaning."""
    by_class: dict[type, list[str]] = {}
    for name, factory in _factories().items():
        settings = _settings_class(factory)
        if settings is not None:
            by_class.setdefault(settings, []).append(name)
    configs = scenario_settings()
    parts = []
    for settings, names in by_class.items():
        parts.append(f"### {', '.join(f'`{n}`' for n in names)}: `{settings.__module__}.{settings.__name__}`\n")
        parts.append("| field | default | unit | allowed | thesis / authors (`configs/<scenario>.yaml`) | meaning |")
        parts.append("|---|---|---|---|---|---|")
        for field, (default, bounds, doc) in field_docs(settings).items():
            used = [f"{scenario}{'' if len(names) == 1 else f' `{name}`'}: {_value(given[field])}"
                    for name in names for scenario, given in configs.get(name, {}).items() if field in given]
            thesis = "; ".join(([doc.thesis] if doc.thesis else []) + used)
            parts.append(f"| `{field}` | {_value(default)} | {doc.unit} | {_allowed(bounds)} | {thesis} | {doc.doc} |")
        parts.append("")
    return "\n".join(parts).rstrip() + "\n"


def undocumented() -> list[str]:
    """``Settings.field`` of every registered agent's settings field without a ``doc``."""
    missing = []
    for factory in _factories().values():
        settings = _settings_class(factory)
        for field, (_, _, doc) in (field_docs(settings).items() if settings else ()):
            if not isinstance(doc, FieldDoc) or not doc.doc:
                missing.append(f"{settings.__name__}.{field}")
    return sorted(set(missing))


def _pattern(marker: str) -> re.Pattern:
    return re.compile(rf"(<!-- {marker}: generated[^>]*-->\n)(.*?)(<!-- /{marker} -->)", re.S)


def block(path: Path, marker: str) -> str | None:
    """The generated block between the markers of ``path`` (None if it has none)."""
    match = _pattern(marker).search(path.read_text(encoding="utf-8"))
    return None if match is None else match.group(2)


def write(path: Path, marker: str, content: str) -> bool:
    """Replace the block of ``path``; True if the file changed (ValueError if it has no markers)."""
    text = path.read_text(encoding="utf-8")
    pattern = _pattern(marker)
    if not pattern.search(text):
        raise ValueError(f"{path} has no '<!-- {marker}: generated ... -->' ... '<!-- /{marker} -->' markers")
    new = pattern.sub(lambda m: m.group(1) + content.rstrip("\n") + "\n" + m.group(3), text, count=1)
    if new != text:
        path.write_text(new, encoding="utf-8")
    return new != text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help="rewrite the blocks (default: report drift)")
    args = parser.parse_args(argv)
    drift = 0
    for (file, marker), content in ((TABLE, readme_table()), (REFERENCE, settings_reference())):
        path = ROOT / file
        if args.write:
            print(f"{file}: {'rewritten' if write(path, marker, content) else 'up to date'}")
        elif (block(path, marker) or "").rstrip("\n") != content.rstrip("\n"):
            print(f"{file}: the {marker} block drifted from the code (python -m cagefree.agents.reference --write)")
            drift = 1
    return drift


if __name__ == "__main__":
    raise SystemExit(main())
