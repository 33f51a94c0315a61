"""The Python examples of README.md and docs/**/*.md run as written; a block inside a list item runs dedented.
A block runs with `__name__ == "readme"`, so code under `if __name__ == "__main__":` (the spawn example) is
compiled but not run. Every relative link resolves, and CI (.ci/run) reads the README's install and test
commands."""
import re
import subprocess
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
BLOCKS = [(page, index, block)
          for page in PAGES
          for index, block in enumerate(re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S))]
# Linked before they exist: pages written on another branch. A path here is checked like any other once it exists.
PENDING: set[str] = set()


def _name(page):
    return page.relative_to(ROOT).as_posix()


def test_readme_has_examples():
    assert sum(page.name == "README.md" for page, _, _ in BLOCKS) >= 2


@pytest.mark.parametrize("page, index, block", BLOCKS, ids=[f"{_name(p)}:{i}" for p, i, _ in BLOCKS])
def test_example_runs(page, index, block):
    exec(compile(textwrap.dedent(block), f"{_name(page)} python block {index}", "exec"), {"__name__": "readme"})


def _anchors(page):
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return {re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
            for heading in re.findall(r"^#+ (.*)$", text, flags=re.M)}


def test_relative_links_resolve():
    problems = []
    for page in PAGES:
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http(s), mailto
                continue
            path, _, anchor = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            if not file.exists():
                if file.relative_to(ROOT).as_posix() not in PENDING:
                    problems.append(f"{_name(page)}: {target} (no such file)")
            elif anchor and file.suffix == ".md" and anchor not in _anchors(file):
                problems.append(f"{_name(page)}: {target} (no such heading)")
    assert not problems, "\n".join(problems)


def test_ci_reads_install_and_test_commands():
    """.ci/run runs the README's install line as written (the install, then `cagefree leaderboard`: a fresh
    clone's first command must work) and its test command."""
    readme_block = re.search(r"^```bash\n(.*?)^```$", (ROOT / "README.md").read_text(), flags=re.S | re.M).group(1)
    install, test_cmd = readme_block.strip("\n").split("\n")
    assert install.startswith("pip install ") and install.endswith(" && cagefree leaderboard")
    ci = subprocess.run(["bash", str(ROOT / ".ci" / "run"), "--print"], capture_output=True, text=True, check=True)
    assert ci.stdout.split("\n")[:2] == [install, test_cmd]
