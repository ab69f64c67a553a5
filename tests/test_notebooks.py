"""The committed notebooks: outputs cleared, size knob read, figure check last; the README test runs them.

The notebooks themselves are executed by ``pytest --nbmake notebooks/`` (part of the README's test command):
each one ends with a cell that fails unless every figure it lists produced an image output.
"""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
EXPECTED = ["01_quickstart", "02_paper_table", "03_panda", "04_your_own_task"]


def test_the_four_notebooks_exist():
    assert [p.stem for p in NOTEBOOKS] == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_clean_and_checks_its_figures(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    for c in code:
        assert c.outputs == [] and c.execution_count is None, f"{path.name}: commit notebooks with outputs cleared"
    text = "\n".join(c.source for c in code)
    assert "from lsts_jax.notebook import FigureCheck" in text  # the size knob and the figure check
    assert "google.colab" in code[0].source  # the Colab install cell comes first
    assert code[-1].source.strip().endswith("figs.check()")  # ... and the figure check last
    figures = re.search(r"^figs = FigureCheck\((\[.*?\])\)", text, re.M)
    assert figures, "the plumbing cell declares its figures"
    for name in eval(figures.group(1)):  # noqa: S307  (a literal list written by us)
        assert f'"{name}")' in text, f"{path.name}: no show(..., {name!r}) for a declared figure"


def test_figure_check_reads_the_size_and_fails_on_a_missing_figure(monkeypatch):
    """``lsts_jax.notebook.FigureCheck`` outside a kernel: the size knob is checked, a declared figure that was
    never shown fails the last cell, and at ci size a front end that cannot count images fails too."""
    from lsts_jax.notebook import FigureCheck

    monkeypatch.setenv("LSTS_NB_SIZE", "huge")
    with pytest.raises(ValueError, match="LSTS_NB_SIZE must be one of ci, full"):
        FigureCheck(["a"])
    monkeypatch.setenv("LSTS_NB_SIZE", "full")
    figs = FigureCheck(["a", "b"])
    assert (figs.size, figs.ci, figs.hooked) == ("full", False, False)
    figs.show("not a figure", "a")  # no kernel: displayed as text, nothing to count
    with pytest.raises(AssertionError, match=r"figures not shown: \['b'\]"):
        figs.check()
    figs.expected.remove("b")
    figs.check()
    monkeypatch.setenv("LSTS_NB_SIZE", "ci")
    with pytest.raises(AssertionError, match="display hook"):
        FigureCheck([]).check()


def test_readme_test_command_runs_the_notebooks():
    readme = (ROOT / "README.md").read_text()
    cmd = readme.split("<!-- test-command -->", 1)[1].split("```", 2)[1]
    assert "LSTS_NB_SIZE=ci pytest --nbmake notebooks/" in cmd
