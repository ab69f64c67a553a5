"""What every notebook of ``notebooks/`` shares: the size knob and the figure check.

A plotting cell that silently shows nothing would pass ``pytest --nbmake``; so each notebook displays its
figures through :meth:`FigureCheck.show`, which counts the image outputs the kernel actually sends (an
ipykernel display hook), and its last cell calls :meth:`FigureCheck.check`, which fails unless every
figure the notebook declared was sent as an image. ``LSTS_NB_SIZE`` picks the size: ``full`` (the default,
in Jupyter and Colab) trains for real, ``ci`` runs tiny budgets (the test command).

::

    figs = FigureCheck(["spec DAG", "edge curves"])
    figs.show(fig, "spec DAG")
    ...
    figs.check()          # the last cell
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["SIZES", "FigureCheck", "notebook_size"]

SIZES = ("ci", "full")


def notebook_size() -> str:
    """``LSTS_NB_SIZE`` (default ``full``), checked."""
    size = os.environ.get("LSTS_NB_SIZE", "full")
    if size not in SIZES:
        raise ValueError(f"LSTS_NB_SIZE must be one of {', '.join(SIZES)}, got {size!r}")
    return size


class FigureCheck:
    """The figures a notebook must show (``expected``, which a cell may extend) and those it did show."""

    def __init__(self, expected: list[str]):
        self.size = notebook_size()
        self.ci = self.size == "ci"
        self.expected = list(expected)
        self.shown: list[str] = []
        self._images = 0
        try:
            from IPython import get_ipython

            pub = getattr(get_ipython(), "display_pub", None)
        except ImportError:  # plain Python: nothing to count
            pub = None
        self.hooked = hasattr(pub, "register_hook")
        if self.hooked:
            pub.register_hook(self._count)
        print(f"LSTS_NB_SIZE={self.size}; figure check {'on' if self.hooked else 'unavailable in this front end'}")

    def _count(self, msg: dict) -> dict:
        """Display hook: count the messages that carry an image/* part."""
        if msg.get("msg_type") in ("display_data", "execute_result"):
            if any(k.startswith("image/") for k in msg.get("content", {}).get("data", {})):
                self._images += 1
        return msg

    def show(self, obj: Any, name: str) -> None:
        """Display a matplotlib figure (then closed) or an IPython Image; fail unless an image was sent for it."""
        import matplotlib.figure
        import matplotlib.pyplot as plt
        from IPython.display import display

        before = self._images
        display(obj)
        if isinstance(obj, matplotlib.figure.Figure):
            plt.close(obj)
        if self.hooked and self._images == before:
            raise AssertionError(f"figure {name!r}: no image output was produced")
        self.shown.append(name)

    def check(self) -> None:
        """The last cell: every expected figure was shown as an image output (the CI run must be able to count)."""
        missing = [f for f in self.expected if f not in self.shown]
        if missing:
            raise AssertionError(f"figures not shown: {missing}")
        if self.ci and not self.hooked:
            raise AssertionError("the CI run must be able to count image outputs (ipykernel display hook)")
        print(f"all {len(self.expected)} figures shown as image outputs: {', '.join(self.expected)}")
