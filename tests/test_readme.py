"""The README is what a user reads first: its Python runs as written, it stays short, and CI finds its test command.

``test_readme_python_blocks_run`` executes every ```python block of README.md, in order and in one namespace
(a later block may use names an earlier one defined), in a temporary working directory so run directories
land there. To stay fast on CI it substitutes a small interaction budget: the literal ``400_000`` becomes
``20_000`` (nothing converges at that size; every call still runs end to end). No other change is made.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SMALL_BUDGET = {"400_000": "20_000"}
MAX_WORDS = 1500


def python_blocks(text: str) -> list[str]:
    """The bodies of the README's fenced ```python blocks, in order."""
    return re.findall(r"^```python\n(.*?)^```\s*$", text, flags=re.S | re.M)


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    blocks = python_blocks(README.read_text())
    assert blocks, "README.md has no ```python block"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for i, block in enumerate(blocks):
        for literal, small in SMALL_BUDGET.items():
            block = block.replace(literal, small)
        try:
            exec(compile(block, f"README.md python block {i}", "exec"), namespace)  # noqa: S102
        except Exception as e:  # noqa: BLE001  (name the block that failed)
            pytest.fail(f"README.md python block {i} raised {type(e).__name__}: {e}\n{block}")


def test_readme_is_short():
    words = len(README.read_text().split())  # what ``wc -w`` counts
    assert words <= MAX_WORDS, f"README.md has {words} words; keep it at most {MAX_WORDS}"


def test_readme_test_command_follows_its_marker():
    """``.ci/run`` reads the line after the ```bash line that follows ``<!-- test-command -->``."""
    lines = README.read_text().splitlines()
    assert "<!-- test-command -->" in lines
    i = lines.index("<!-- test-command -->")
    assert lines[i + 1].strip() == "```bash", lines[i + 1]
    assert "pytest" in lines[i + 2], lines[i + 2]
    assert lines[i + 3].strip() == "```", lines[i + 3]
