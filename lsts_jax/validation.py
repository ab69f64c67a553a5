"""Host-side checks shared by the frozen config dataclasses (run before anything is traced)."""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Iterable, Mapping
from typing import Any


def require_int_at_least(name: str, v: Any, low: int, kinds: type | tuple[type, ...] = numbers.Integral) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``v`` is an integer >= ``low`` of ``kinds`` (bools rejected).

    Arguments accept numpy integers too (``numbers.Integral``); config fields pass ``kinds=int``.
    """
    if isinstance(v, bool) or not isinstance(v, kinds) or v < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")


def require_positive_int(name: str, v: Any, kinds: type | tuple[type, ...] = numbers.Integral) -> None:
    """:func:`require_int_at_least` with ``low`` 1."""
    require_int_at_least(name, v, 1, kinds)


def require_positive_ints(obj: Any, names: Iterable[str], prefix: str = "") -> None:
    """Raise ``ValueError`` naming the field unless every ``obj.<name>`` is an int >= 1 (bools rejected).

    Python ints only: configs go to JSON (summary.json, checkpoint metadata), which has no numpy integers.
    """
    for name in names:
        require_positive_int(prefix + name, getattr(obj, name), kinds=int)


def require_bools(obj: Any, names: Iterable[str], prefix: str = "") -> None:
    """Raise ``ValueError`` naming the field unless every ``obj.<name>`` is a bool (not 0 / 1, not a string)."""
    for name in names:
        v = getattr(obj, name)
        if not isinstance(v, bool):
            raise ValueError(f"{prefix}{name} must be a bool, got {v!r}")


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


#: Head-room below 2**31 for counters that a chunk may carry past its budget (a chunk's interactions and
#: roll-ins are counted in full, and a run stops only between chunks).
COUNTER_MARGIN = 2**26


def counter_limit(x64: bool | None = None) -> int:
    """The largest integer a config field may hold: interaction counters are int32 on the device (int64
    with ``jax_enable_x64``), less :data:`COUNTER_MARGIN` for a chunk's overshoot."""
    if x64 is None:
        import jax

        x64 = bool(jax.config.jax_enable_x64)
    return (2**63 if x64 else 2**31) - COUNTER_MARGIN


def require_finite(name: str, v: Any) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``v`` is a finite real number (NaN slips past ``<``/``>``
    range checks, which is why every float field needs this)."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")


def require_counter_range(name: str, v: int, x64: bool | None = None) -> None:
    """Raise ``ValueError`` naming ``name`` and the allowed range unless ``|v|`` fits the device counters."""
    limit = counter_limit(x64)
    if not -limit <= v <= limit:
        why = "int64 on the device" if limit > 2**31 else "int32 on the device; jax_enable_x64 allows more"
        raise ValueError(f"{name} must be an integer in [-{limit}, {limit}] (counters are {why}), got {v}")


def _check_value(name: str, v: Any, x64: bool | None) -> None:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        check_config(v, prefix=name + ".", x64=x64)
    elif isinstance(v, bool) or v is None or isinstance(v, str):
        return
    elif isinstance(v, numbers.Integral):
        require_counter_range(name, int(v), x64)
    elif isinstance(v, numbers.Real):
        require_finite(name, v)
    elif isinstance(v, Mapping):
        for k, x in v.items():
            _check_value(f"{name}.{k}", x, x64)
    elif isinstance(v, (tuple, list)):
        for i, x in enumerate(v):
            _check_value(f"{name}[{i}]", x, x64)


def check_config(config: Any, prefix: str = "", x64: bool | None = None) -> None:
    """Walk a (nested) config dataclass and raise one-line ``ValueError`` naming the dotted field
    (``ppo.lr``, ``ddpg.hidden[1]``) for a non-finite float or an integer beyond the device counters' range.

    The configs' own ``__post_init__`` checks say what each field means; this catches what such checks let
    through (``nan`` compares false with every bound) and what would overflow silently once on the device.
    Call it on the host before tracing; ``x64`` defaults to ``jax_enable_x64``.
    """
    if not (dataclasses.is_dataclass(config) and not isinstance(config, type)):
        raise TypeError(f"check_config expects a config dataclass instance, got {type(config).__name__}")
    for f in dataclasses.fields(config):
        _check_value(prefix + f.name, getattr(config, f.name), x64)
