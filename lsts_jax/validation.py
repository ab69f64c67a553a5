"""Host-side checks shared by the frozen config dataclasses (run before anything is traced)."""

from __future__ import annotations

import numbers
from collections.abc import Iterable
from typing import Any


def require_positive_int(name: str, v: Any, kinds: type | tuple[type, ...] = numbers.Integral) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``v`` is an integer >= 1 of ``kinds`` (bools rejected).

    Arguments accept numpy integers too (``numbers.Integral``); config fields pass ``kinds=int``.
    """
    if isinstance(v, bool) or not isinstance(v, kinds) or v < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {v!r}")


def require_positive_ints(obj: Any, names: Iterable[str], prefix: str = "") -> None:
    """Raise ``ValueError`` naming the field unless every ``obj.<name>`` is an int >= 1 (bools rejected).

    Python ints only: configs go to JSON (summary.json, checkpoint metadata), which has no numpy integers.
    """
    for name in names:
        require_positive_int(prefix + name, getattr(obj, name), kinds=int)


def require_train_until(obj: Any) -> None:
    """Raise ``ValueError`` unless ``obj.train_until`` is an int with 0 <= train_until <= ``obj.budget``.

    ``train_until`` (0: off) is the interaction count to which a converged run keeps training: the fixed
    budget at which the table evaluates every algorithm. It cannot exceed the run's own budget.
    """
    v = obj.train_until
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"train_until must be an integer >= 0 (0: stop at convergence), got {v!r}")
    if v > obj.budget:
        raise ValueError(f"train_until ({v}) must not exceed budget ({obj.budget}): raise the budget as well")


def require_unit_interval(obj: Any, names: Iterable[str], prefix: str = "") -> None:
    """Raise ``ValueError`` naming the field unless every ``obj.<name>`` lies in [0, 1]."""
    for name in names:
        v = getattr(obj, name)
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{prefix}{name} must be in [0, 1], got {v}")


def require_choice(obj: Any, name: str, choices: Iterable[str], prefix: str = "") -> None:
    """Raise ``ValueError`` naming the field and the allowed values unless ``obj.<name>`` is one of them."""
    choices = tuple(choices)
    v = getattr(obj, name)
    if v not in choices:
        raise ValueError(f"{prefix}{name} must be one of {', '.join(map(repr, choices))}, got {v!r}")
