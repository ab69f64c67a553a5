"""Presets and dotted overrides for run configurations (``--preset quick --set ppo.lr=3e-4``).

Configs are nested frozen dataclasses validated in ``__post_init__``; overrides are applied on the host
before anything is traced, so a bad name or value fails with a message that names the field.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.curricula.lsts import LSTSConfig
from lsts_jax.tasks import TaskConfig
from lsts_jax.teacher import TeacherConfig

PRESETS = ("quick", "paper")

#: The quick preset on ``nav``: the 2.4-4.4 m sparse edges need more exploration than Door-Key's. With
#: these (2-core CPU, 2 seeds, 2026-12-15) both seeds converged at 4.3e6 / 4.8e6 interactions with composed
#: success 0.97 / 0.90 and the long Key1 -> Goal edge discarded; with the Door-Key quick settings and a 5e6
#: budget only 2/10 and 6/10 seeds converged on an H100 (bench/RESULTS.md, "Continuous navigation").
NAV_QUICK = {"ppo.num_envs": 64, "ppo.num_minibatches": 8, "ppo.ent_coef": 0.01, "budget": 20_000_000}


def preset(name: str, env: str = "doorkey") -> LSTSConfig:
    """Named configurations.

    * ``quick``: a small MLP and 32 envs; converges on Door-Key on a 2-core CPU in about a minute.
    * ``paper``: the appendix-E network (2 conv [64, 64] + 2 dense) and a GPU-sized env batch.
    * ``env="nav"`` with ``quick``: 64 envs, 8 minibatches, entropy 0.01, budget 2e7 (``NAV_QUICK``).
    In both, each PPO update trains only the teacher's current edge (``train_edges="current"``, as
    Algorithm 1 does), which makes the update E x cheaper (H100, quick, 10 seeds: 10.3 s instead of 34 s,
    10/10 converged, composed success 0.94). ``with_ct`` switches back to training every edge with data.
    Both keep the paper's/reference run's teacher (eps 0.5, alpha 0.1, progress signal, x = 200 episodes,
    window 100, threshold 0.93) and PPO table (gamma 0.99, lr 1e-3, clip 0.2, GAE 0.95, entropy 0.001).
    """
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")
    teacher = TeacherConfig()
    task = TaskConfig(edge_budget=100)
    if name == "quick":
        ppo = PPOConfig(num_envs=32, num_steps=32, update_epochs=4, num_minibatches=4, network=NetworkConfig())
        cfg = LSTSConfig(
            teacher=teacher, task=task, ppo=ppo, budget=5_000_000, chunk_iterations=32, train_edges="current"
        )
        if env == "nav":
            cfg = apply_overrides(cfg, NAV_QUICK)
        return cfg
    ppo = PPOConfig(
        num_envs=256,
        num_steps=32,
        update_epochs=4,
        num_minibatches=8,
        network=NetworkConfig(arch="paper", hidden=64, conv_channels=(64, 64)),
    )
    return LSTSConfig(
        teacher=teacher, task=task, ppo=ppo, budget=10_000_000, chunk_iterations=64, train_edges="current"
    )


def _coerce(value: Any, current: Any, path: str) -> Any:
    if isinstance(value, str):
        if isinstance(current, bool):
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"{path} must be a boolean (true/false), got {value!r}")
        if isinstance(current, int):
            try:
                return int(float(value)) if "e" in value.lower() else int(value)
            except ValueError:
                raise ValueError(f"{path} must be an integer, got {value!r}") from None
        if isinstance(current, float):
            try:
                return float(value)
            except ValueError:
                raise ValueError(f"{path} must be a number, got {value!r}") from None
        if isinstance(current, tuple):
            return tuple(int(v) for v in value.split(",") if v)
        if current is None:
            return None if value.lower() == "none" else int(value)
    return value


def apply_overrides(config: Any, overrides: Mapping[str, Any]) -> Any:
    """Return ``config`` with dotted-path overrides applied, e.g. ``{"ppo.network.arch": "paper"}``."""
    for path, value in overrides.items():
        config = _set(config, path.split("."), value, path)
    return config


def _set(obj: Any, parts: list[str], value: Any, path: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(obj)}
    name = parts[0]
    if name not in fields:
        raise ValueError(f"unknown config field {path!r}; allowed at this level: {', '.join(sorted(fields))}")
    current = getattr(obj, name)
    if len(parts) > 1:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"config field {'.'.join(parts[:1])!r} in {path!r} has no sub-fields")
        return dataclasses.replace(obj, **{name: _set(current, parts[1:], value, path)})
    if dataclasses.is_dataclass(current):
        raise ValueError(f"config field {path!r} is a group; set one of its fields, e.g. {path}.<field>")
    return dataclasses.replace(obj, **{name: _coerce(value, current, path)})


def parse_set_args(items: list[str] | None) -> dict[str, str]:
    """``["ppo.lr=3e-4", ...]`` -> ``{"ppo.lr": "3e-4"}`` with a clear error for malformed items."""
    out: dict[str, str] = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set expects key=value (e.g. ppo.lr=3e-4), got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def to_dict(config: Any) -> dict[str, Any]:
    """JSON-ready nested dict of a config."""
    return dataclasses.asdict(config)
