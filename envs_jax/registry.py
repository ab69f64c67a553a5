"""make(id) -> (env, params): one place that knows every environment, imported lazily.

Modules are imported only when their environment is made, so ``make("doorkey")`` never imports MuJoCo.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class EnvEntry:
    """Where an environment lives and the short name the command line uses for it."""

    env_id: str
    cli_name: str
    module: str
    cls: str
    kwargs: tuple[tuple[str, Any], ...] = ()


_ENTRIES: tuple[EnvEntry, ...] = (
    EnvEntry("DoorKey-LSTS-v0", "doorkey", "envs_jax.gridworld.doorkey", "DoorKey"),
    EnvEntry("SearchRescue-LSTS-v0", "search_rescue", "envs_jax.gridworld.search_rescue", "SearchRescue"),
    EnvEntry("PandaReach-v0", "panda_reach", "envs_jax.panda.reach", "PandaReach"),
    EnvEntry("PandaPush-v0", "panda_push", "envs_jax.panda.push", "PandaPush"),
    EnvEntry("PandaPush2-v0", "panda_push2", "envs_jax.panda.push2", "PandaPush2"),
    EnvEntry("Nav-LSTS-v0", "nav", "envs_jax.nav.nav", "Nav"),
)
_BY_NAME = {e.env_id: e for e in _ENTRIES} | {e.cli_name: e for e in _ENTRIES}


def list_envs() -> list[str]:
    """Registry ids and CLI names of every environment."""
    return [e.env_id for e in _ENTRIES] + [e.cli_name for e in _ENTRIES]


def entry(name: str) -> EnvEntry:
    """The registry entry for an id or CLI name, with an error that lists the allowed names."""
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

