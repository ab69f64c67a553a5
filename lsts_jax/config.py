"""Presets and dotted overrides for run configurations (``--preset quick --set ppo.lr=3e-4``).

Configs are nested frozen dataclasses validated in ``__post_init__``; overrides are applied on the host
before anything is traced, so a bad name or value fails with a message that names the field.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Mapping
from typing import Any

from lsts_jax.agents.ddpg_her import DDPGHERConfig
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.curricula.lsts import LSTSConfig
from lsts_jax.curricula.lsts_her import LSTSHERConfig
from lsts_jax.tasks import TaskConfig
from lsts_jax.teacher import TeacherConfig

PRESETS = ("quick", "paper")

#: The quick preset on ``nav``: the 2.4-4.4 m sparse edges need more exploration than Door-Key's. With
#: these (2-core CPU, 2 seeds, 2026-12-15) both seeds converged at 4.3e6 / 4.8e6 interactions with composed
#: success 0.97 / 0.90 and the long Key1 -> Goal edge discarded; with the Door-Key quick settings and a 5e6
#: budget only 2/10 and 6/10 seeds converged on an H100 (bench/RESULTS.md, "Continuous navigation").
NAV_QUICK = {"ppo.num_envs": 64, "ppo.num_minibatches": 8, "ppo.ent_coef": 0.01, "budget": 20_000_000}


#: Envs whose edges are learned by DDPG + HER (``curricula.lsts_her``) instead of PPO.
HER_ENVS = ("panda_push2",)


def her_preset(name: str) -> LSTSHERConfig:
    """LSTS + DDPG/HER presets (PandaPush2, spec ``(p1 ; p2) | (p2 ; p1)``).

    * ``quick``: a CPU smoke run, it does not learn: 2 envs per cycle (``lax.map``, XLA:CPU runs vmapped
      MJX ~30x slower), 2 x 64 MLPs, 4 updates of batch 64 per cycle, 200-episode rings, teacher steps of
      10 episodes, budget 4000 interactions (~40 edge episodes), 4 cycles per chunk.
    * ``paper``: baselines' HER settings for 19 MPI workers x 2 rollouts, on one GPU: 38 episodes per cycle
      (vmapped), 3 x 256 MLPs, 40 updates of batch 4864 (19 x 256) per cycle, Adam 1e-3, polyak 0.95,
      'future' k = 4, 20 000-episode (1e6-transition) ring per edge; the reference run's teacher (eps 0.5,
      alpha 0.1, progress, x = 200 episodes, window 100, threshold 0.93); budget 2e7 per seed; 50 cycles
      per chunk; polyak syncs every 40 updates (``ddpg.target_every``: one per cycle here, and still one
      per 40 updates when ``num_envs`` / ``n_batches`` are scaled up: session 29 measured PandaPush at 0.90
      after 1.29e6 steps with it, 6.16e6 with one sync per 320-update cycle); a quarter of each cycle's
      episodes (``greedy_fraction``) run the deterministic policy and are the teacher's signal (exploring
      episodes saturate below the 0.93 threshold).
    Both: 50-step edge episodes and roll-in segments (panda-gym), reach-avoid on (another out-edge of q
    must not trigger, a placed cube must stay placed) in the teacher's outcomes and in the HER reward
    (``avoid_reward``: -1 wherever it is broken), roll-in starts from S0.
    """
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")
    task = TaskConfig(edge_budget=50)
    if name == "quick":
        ddpg = DDPGHERConfig(hidden=(64, 64), batch_size=64, n_batches=4, num_envs=2, buffer_episodes=200,
                             env_batch="map")
        return LSTSHERConfig(teacher=TeacherConfig(episodes_per_step=10), task=task, ddpg=ddpg, budget=4000,
                             chunk_iterations=4)
    ddpg = DDPGHERConfig(hidden=(256, 256, 256), batch_size=4864, n_batches=40, num_envs=38,
                         buffer_episodes=20_000, env_batch="vmap", target_every=40)
    return LSTSHERConfig(teacher=TeacherConfig(), task=task, ddpg=ddpg, budget=20_000_000, chunk_iterations=50,
                         greedy_fraction=0.25)


def preset(name: str, env: str = "doorkey") -> LSTSConfig | LSTSHERConfig:
    """Named configurations (for the DDPG + HER envs in ``HER_ENVS`` see :func:`her_preset`).

    * ``quick``: a small MLP and 32 envs; converges on Door-Key on a 2-core CPU in about a minute.
    * ``paper``: the appendix-E network (2 conv [64, 64] + 2 dense) and a GPU-sized env batch.
    * ``env="nav"`` with ``quick``: 64 envs, 8 minibatches, entropy 0.01, budget 2e7 (``NAV_QUICK``).
    In both, each PPO update trains only the teacher's current edge (``train_edges="current"``, as
    Algorithm 1 does), which makes the update E x cheaper (H100, quick, 10 seeds: 10.3 s instead of 34 s,
    10/10 converged, composed success 0.94). ``with_ct`` switches back to training every edge with data.
    Both keep the paper's/reference run's teacher (eps 0.5, alpha 0.1, progress signal, x = 200 episodes,
    window 100, threshold 0.93) and PPO table (gamma 0.99, lr 1e-3, clip 0.2, GAE 0.95, entropy 0.001).
    """
    if env in HER_ENVS:
        return her_preset(name)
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


def _coerce(value: Any, current: Any, path: str, optional: bool = False) -> Any:
    optional = optional or current is None  # a field that is None now is an optional one
    if isinstance(value, str):
        if optional and value.lower() == "none":  # an optional number (``float | None``), on or off now: off
            return None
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
                kind = "a number or none" if optional else "a number"
                raise ValueError(f"{path} must be {kind}, got {value!r}") from None
        if isinstance(current, tuple):
            return tuple(int(v) for v in value.split(",") if v)
        if current is None:  # an optional number that is off now (e.g. ppo.target_kl)
            try:
                return int(value)
            except ValueError:
                pass
            try:
                return float(value)
            except ValueError:
                raise ValueError(f"{path} must be a number or none, got {value!r}") from None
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
    optional = "None" in str(fields[name].type)  # annotations are strings here (``from __future__``)
    return dataclasses.replace(obj, **{name: _coerce(value, current, path, optional)})


def parse_env_options(env: str, raw: Mapping[str, str]) -> dict[str, Any]:
    """Constructor options of environment ``env`` from ``KEY=VALUE`` text (``--env-set``), typed like their
    defaults by the same coercion as ``--set``.

    Unknown keys raise a ValueError that lists the options the environment takes, so a typo fails on the
    host before anything compiles; the values themselves are checked by the constructor.
    """
    from envs_jax.registry import env_class

    params = {
        k: p for k, p in inspect.signature(env_class(env).__init__).parameters.items()
        if k != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    }
    out: dict[str, Any] = {}
    for key, text in raw.items():
        if key not in params:
            allowed = ", ".join(f"{k}={p.default!r}" for k, p in params.items()) or "none"
            raise ValueError(f"unknown option {key!r} for environment {env!r}; allowed (default): {allowed}")
        p = params[key]
        out[key] = _coerce(text, p.default, key, optional="None" in str(p.annotation))
    return out


def parse_set_args(items: list[str] | None, flag: str = "--set") -> dict[str, str]:
    """``["ppo.lr=3e-4", ...]`` -> ``{"ppo.lr": "3e-4"}`` with a clear error (naming ``flag``) for malformed
    items."""
    out: dict[str, str] = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"{flag} expects key=value (e.g. ppo.lr=3e-4), got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def to_dict(config: Any) -> dict[str, Any]:
    """JSON-ready nested dict of a config."""
    return dataclasses.asdict(config)


def from_dict(template: Any, data: Mapping[str, Any], path: str = "") -> Any:
    """``template`` (a config dataclass) with every field that ``data`` names, e.g. summary.json's
    ``config`` (``to_dict``'s output): nested groups recursively, JSON lists back to tuples.

    Fields missing from ``data`` keep the template's value (a summary written before the field existed);
    an unknown field raises a ValueError naming it. The result is validated like any config.
    """
    if not dataclasses.is_dataclass(template):
        raise ValueError(f"config field {path.rstrip('.')!r} is not a group")
    if not isinstance(data, Mapping):
        raise ValueError(f"config group {path.rstrip('.') or '(top)'!r} must be a mapping, got {type(data).__name__}")
    fields = {f.name for f in dataclasses.fields(template)}
    unknown = sorted(set(data) - fields)
    if unknown:
        allowed = ", ".join(sorted(fields))
        raise ValueError(f"unknown config field {path + unknown[0]!r}; allowed at this level: {allowed}")

    def value(current: Any, v: Any, name: str) -> Any:
        if dataclasses.is_dataclass(current):
            return from_dict(current, v, f"{path}{name}.")
        return _tuples(v)

    return dataclasses.replace(template, **{k: value(getattr(template, k), v, k) for k, v in data.items()})


def _tuples(v: Any) -> Any:
    """JSON lists (of lists) as the tuples a frozen config holds."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v
