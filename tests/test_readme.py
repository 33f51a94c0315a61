"""The README's Python examples run as written (the quickstart and the pendulum on a user's own model); a block
inside a list item runs dedented."""
import re
import textwrap
from pathlib import Path

import pytest

BLOCKS = re.findall(r"```python\n(.*?)```", (Path(__file__).resolve().parents[1] / "README.md").read_text(), flags=re.S)


def test_readme_has_examples():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index):
    exec(compile(textwrap.dedent(BLOCKS[index]), f"README.md python block {index}", "exec"), {"__name__": "readme"})
