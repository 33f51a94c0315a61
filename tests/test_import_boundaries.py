"""The house's one boundary: generic modules (evaluation, benchmark, reports' core, agents, filters, wrappers,
training, ...) never import a scenario's module nor name a scenario, a state index or a thesis figure.

One list of generic modules and one word list, both here; every other test relies on this one."""
import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "cagefree"
GENERIC = ["evaluation.py", "benchmark.py", "leaderboard.py", "protocols.py", "actions.py",
           "config.py", "geometry.py", "ergodic.py", "jax_setup.py", "seeding.py", "precompile.py", "reports/__init__.py",
           "envs/_base.py", "envs/rendering.py", "functional/_base.py", "functional/batch.py",
           "functional/vector.py", "functional/sb3.py", "agents", "filters", "wrappers", "training",
           "predictors/__init__.py", "predictors/constant_velocity.py", "predictors/learned.py", "predictors/gaussian_velocity.py", "predictors/metrics.py"]
# scenario words, state names, env ids, figure and table numbers, short aliases of scenario modules
SCENARIO_WORDS = re.compile(
    r"pedestrian|crowd|crossing|tracking|unicycle|collision|worst_entropy|RangeOnly|num_targets|manipulat|"
    r"\bplate\b|pymunk|highway|\bsender|\breceiver|codebook|\btargets\b|\bfig(ure)?\s?\d|\btable\s?\d|"
    r"cagefree/\w+-v\d|models\.(?!__)|\bpc\.|\btt\.", re.I)
# scenario-specific packages: a generic module imports none of their modules (their generic parts excepted)
SCENARIO_PACKAGES = ("cagefree.models", "cagefree.envs", "cagefree.reports", "cagefree.functional")
GENERIC_MODULES = {"cagefree.envs._base", "cagefree.envs.rendering", "cagefree.reports",
                   "cagefree.functional._base", "cagefree.functional.batch", "cagefree.functional.vector",
                   "cagefree.functional.sb3"}


def generic_files() -> list[Path]:
    files = []
    for entry in GENERIC:
        path = PACKAGE / entry
        assert path.exists(), f"{entry} is listed as generic but does not exist"
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return files


def _is_module(name: str) -> bool:
    path = PACKAGE.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").exists() or (path / "__init__.py").exists()


def _imported(tree: ast.AST) -> list[str]:
    """Every module an import statement loads (``from a import b`` counts ``a.b`` only where b is a module)."""
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names += [node.module] + [f"{node.module}.{a.name}" for a in node.names
                                      if _is_module(f"{node.module}.{a.name}")]
    return names


def _is_scenario_module(name: str) -> bool:
    return any(name.startswith(pkg + ".") for pkg in SCENARIO_PACKAGES) and name not in GENERIC_MODULES \
        and not any(name.startswith(g + ".") for g in GENERIC_MODULES - {"cagefree.reports"})


def test_generic_modules_import_no_scenario_module():
    hits = [f"{path.relative_to(PACKAGE)} imports {name}" for path in generic_files()
            for name in _imported(ast.parse(path.read_text())) if _is_scenario_module(name)]
    assert not hits, "\n".join(hits)
    assert len(generic_files()) >= 40


def test_generic_modules_name_no_scenario():
    hits = [f"{path.relative_to(PACKAGE)}:{n}: {line.strip()}" for path in generic_files()
            for n, line in enumerate(path.read_text().splitlines(), 1) if SCENARIO_WORDS.search(line)]
    assert not hits, "generic modules name a scenario:\n" + "\n".join(hits)


def test_the_checks_can_fail():
    assert _is_scenario_module("cagefree.models.crowd_navigation")
    assert _is_scenario_module("cagefree.reports.target_tracking")
    assert not _is_scenario_module("cagefree.envs._base") and not _is_scenario_module("cagefree.functional.batch")
    assert _imported(ast.parse("from cagefree.envs import crowd_navigation")) == [
        "cagefree.envs", "cagefree.envs.crowd_navigation"]
    assert SCENARIO_WORDS.search("see Fig 3.1") and SCENARIO_WORDS.search('gym.make("cagefree/Foo-v0")')
