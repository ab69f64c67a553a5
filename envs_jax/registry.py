"""make(id) -> (env, params): one place that knows every environment, imported lazily.

Modules are imported only when their environment is made, so ``make("doorkey")`` never imports MuJoCo.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class EnvEntry:
    """Where an environment lives, the short name the command line uses for it and, for gymnax-style
    envs, its Gymnasium id (``gymnasium.make(gym_id)``, see ``envs_jax.gymnasium_env``)."""

    env_id: str
    cli_name: str
    module: str
    cls: str
    kwargs: tuple[tuple[str, Any], ...] = ()
    gym_id: str | None = None


_ENTRIES: tuple[EnvEntry, ...] = (
    EnvEntry("DoorKey-LSTS-v0", "doorkey", "envs_jax.gridworld.doorkey", "DoorKey", gym_id="lsts/DoorKey-v0"),
    EnvEntry(
        "SearchRescue-LSTS-v0", "search_rescue", "envs_jax.gridworld.search_rescue", "SearchRescue",
        gym_id="lsts/SearchRescue-v0",
    ),
    EnvEntry("PandaReach-v0", "panda_reach", "envs_jax.panda.reach", "PandaReach"),
    EnvEntry("PandaPush-v0", "panda_push", "envs_jax.panda.push", "PandaPush"),
    EnvEntry("PandaPush2-v0", "panda_push2", "envs_jax.panda.push2", "PandaPush2"),
    EnvEntry("Nav-LSTS-v0", "nav", "envs_jax.nav.nav", "Nav", gym_id="lsts/Nav-v0"),
)
_BY_NAME = (
    {e.env_id: e for e in _ENTRIES} | {e.cli_name: e for e in _ENTRIES} | {e.gym_id: e for e in _ENTRIES if e.gym_id}
)


def list_envs() -> list[str]:
    """Registry ids and CLI names of every environment."""
    return [e.env_id for e in _ENTRIES] + [e.cli_name for e in _ENTRIES]


def gymnasium_entries() -> list[EnvEntry]:
    """The entries with a Gymnasium id (the gymnax-style envs)."""
    return [e for e in _ENTRIES if e.gym_id]


def register_gymnasium() -> list[str]:
    """Register the Gymnasium id of every gymnax-style env (``lsts/DoorKey-v0``, ``lsts/SearchRescue-v0``,
    ``lsts/Nav-v0``); returns the ids. Idempotent, and imports no environment: ``gymnasium.make`` builds
    the env through ``envs_jax.gymnasium_env.make_gymnasium``. ``import envs_jax`` calls it."""
    import gymnasium

    for e in gymnasium_entries():
        if e.gym_id not in gymnasium.registry:
            gymnasium.register(id=e.gym_id, entry_point="envs_jax.gymnasium_env:make_gymnasium",
                               kwargs={"name": e.cli_name})
    return [e.gym_id for e in gymnasium_entries()]


def entry(name: str) -> EnvEntry:
    """The registry entry for an id, CLI name or Gymnasium id, with an error that lists the allowed names."""
    if name not in _BY_NAME:
        allowed = ", ".join(e.cli_name for e in _ENTRIES)
        raise ValueError(f"unknown environment {name!r}; allowed: {allowed} (or their registry ids)")
    return _BY_NAME[name]


def make(name: str, **overrides: Any) -> tuple[Any, Any]:
    """Build an environment by registry id or CLI name; returns ``(env, default_params)``.

    ``overrides`` are passed to the environment's constructor (for example ``obs_mode="minigrid"``).
    """
    env = env_class(name)(**(dict(entry(name).kwargs) | overrides))
    return env, env.default_params


def env_class(name: str) -> type:
    """The environment's class (imports its module)."""
    e = entry(name)
    return getattr(importlib.import_module(e.module), e.cls)


def constructor_options(name: str, options: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """Every constructor option the registry env ``name`` is built with: the signature's defaults, the
    entry's kwargs, then ``options`` (JSON-able values only). A run records it, so a later change of an
    env's default (the Panda physics step) makes the run stale (``bench/stale.py``); None for
    ``module:attr`` envs, whose defaults are the user's."""
    if name not in _BY_NAME:
        return None
    params = inspect.signature(env_class(name).__init__).parameters
    out = {k: p.default for k, p in params.items()
           if k != "self" and p.default is not inspect.Parameter.empty and p.kind is p.POSITIONAL_OR_KEYWORD}
    out |= dict(entry(name).kwargs) | dict(options or {})
    return {k: v for k, v in out.items() if v is None or isinstance(v, (bool, int, float, str))}



def _is_env(obj: Any) -> bool:
    """An env instance (even a callable one), not a factory: it has an env's API."""
    return any(hasattr(obj, m) for m in ("labels", "reset_env", "step"))


def import_attr(name: str) -> Any:
    """The object ``"module:attr"`` names (``attr`` dotted for nested attributes), with one-line errors."""
    module, _, attr = name.partition(":")
    if not module or not attr:
        raise ValueError(f"environment {name!r}: expected 'module:attr', e.g. 'my_envs:make_env'")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as e:
        raise ValueError(f"environment {name!r}: cannot import module {module!r} ({e})") from None
    where = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"environment {name!r}: {where} has no attribute {part!r}")
        obj, where = getattr(obj, part), f"{where}.{part}"
    return obj


def resolve(name: str, **options: Any) -> tuple[Any, Any]:
    """``(env, params)`` from a registry name or id (as :func:`make`), or from ``"module:attr"``.

    ``attr`` (dotted for nested attributes) names an env instance, an ``(env, params)`` pair, a class or a
    factory; a class or factory is called with ``options`` and may return an env or ``(env, params)``
    (``params`` defaults to ``env.default_params``). The result must be labelled (``propositions`` and
    ``labels``; see ``envs_jax.labelled`` for a gymnax env without them). Errors are one-line ValueErrors.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"environment must be a registry name or 'module:attr', got {name!r}")
    if ":" not in name or name in _BY_NAME:
        if name not in _BY_NAME:
            allowed = ", ".join(e.cli_name for e in _ENTRIES)
            raise ValueError(f"unknown environment {name!r}; allowed: {allowed} (or their ids, or 'module:attr')")
        return make(name, **options)
    obj = import_attr(name)
    attr = name.partition(":")[2]
    if isinstance(obj, type) or (callable(obj) and not _is_env(obj)):
        try:
            obj = obj(**options)
        except TypeError as e:
            raise ValueError(f"environment {name!r}: calling {attr} failed ({e})") from None
    elif options:
        raise ValueError(f"environment {name!r} is an env instance; it takes no options, got {sorted(options)}")
    env, params = obj if isinstance(obj, tuple) and len(obj) == 2 else (obj, None)
    missing = [m for m in ("propositions", "labels") if not hasattr(env, m)]
    if missing:
        raise ValueError(f"environment {name!r} gave a {type(env).__name__} without {' and '.join(missing)}; "
                         "wrap a gymnax env with envs_jax.labelled(env, propositions, labels_fn)")
    return env, getattr(env, "default_params", None) if params is None else params
