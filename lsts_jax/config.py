"""The one config system: presets as data, dotted overrides, scoped overrides (``--set ppo.lr=3e-4``).

``load_config(algo, env, preset, overrides)`` gives any registered algorithm's config. Configs are nested
frozen dataclasses validated in ``__post_init__``; overrides are applied on the host before anything is
traced, so a bad name or value fails with a message that names the field. Every field carries a one-line
meaning (``field_doc``), which ``lsts config show`` prints beside its value.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import re
from collections.abc import Mapping
from typing import Any

from lsts_jax.agents.ddpg_her import DDPGHERConfig
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.curricula.lsts import LSTSConfig
from lsts_jax.curricula.lsts_her import LSTSHERConfig
from lsts_jax.tasks import TaskConfig
from lsts_jax.teacher import TeacherConfig
from lsts_jax.validation import check_config

PRESETS = ("quick", "paper", "reference")

#: Environment constructor options a preset selects; ``lsts train`` / ``lsts table`` apply them under the
#: user's ``--env-set`` (which wins) and record them with the run's env options (``preset_env_options``).
PRESET_ENV_OPTIONS: dict[str, dict[str, Any]] = {"reference": {"obs_mode": "minigrid", "key_colours": "same"}}

#: The quick preset on ``nav``: 64 envs, 8 minibatches, entropy 0.01, budget 2e7, and roll-in failures not
#: counted against the edge being learned (``rollin_failures_count=False``, the reference run's outcome).
#: Why the last: a learned edge is frozen, and on nav's continuous, jittered map a greedy edge policy passes
#: the 0.93 test at about 0.94, not 1.0 as on Door-Key; counted from S0 (roll-in included), the next edge's
#: success is then capped near 0.94 x its own, at the threshold, and on one of 4 CPU seeds Key2 -> Goal sat
#: at 0.84-0.93 for 1.2e6 interactions without converging (the other 3 converged at 1.5e5-5.3e5); without
#: the count the same 4 seeds converged at 1.5e5-4.3e5, composed success 0.99-1.00 (2-core CPU, compact map).
NAV_QUICK = {"ppo.num_envs": 64, "ppo.num_minibatches": 8, "ppo.ent_coef": 0.01, "budget": 20_000_000,
             "rollin_failures_count": False}
#: The paper preset on ``nav``: the appendix-E learner, with roll-in failures not counted (same reason).
NAV_PAPER = {"rollin_failures_count": False}

#: The quick preset on ``search_rescue``: entropy 0.01, learning rate 3e-4 and gamma 0.95 instead of 0.001,
#: 1e-3 and 0.99; each fixes a stall of a greedy convergence test (2-core CPU):
#:
#: * entropy: with 0.001 the first edge (Key) collapsed: after 9.5e5 interactions the sampled policy
#:   succeeded on 11-17 % of its episodes and the greedy policy stood still (a no-op) on every heading;
#:   with 0.01 the same seed learned Key at 1.8e5.
#: * learning rate: the one-hot observation has 198 active inputs (Door-Key's: 102), and Adam moves each
#:   of their first-layer weights by about lr per step in the same direction, so the actor's tanh units
#:   drift into saturation: at 1e-3 the actor of the last good-order edge (q4 -Fire-> q7) was saturated
#:   in 100 % of its first-layer units and gave the same action distribution in every state (forward
#:   0.61, extinguish 0.21), so its greedy policy walked into a wall (after 4.0e5 interactions on it:
#:   greedy 0 of 400 episodes, sampled 0.34); at 3e-4 the actor stays state-dependent.
#: * gamma: facing the fire, forward (a no-op) only delays extinguishing by a step, which costs about 1 %
#:   of the return at 0.99; the actor then gave the cell before the fire and the fire-facing cell the same
#:   distribution (forward 0.64, extinguish 0.32; sampled success 0.97, greedy 0.00). At 0.95 a wasted step
#:   costs about 5 % and the greedy policy extinguishes.
#:
#: Only both of the last two together learned that edge on its own (q4's world as the start, 4e5
#: interactions: 3 of 3 seeds at 2.0e5-2.8e5; lr 3e-4 or 1e-4 alone, gamma alone, 64 envs x 8
#: minibatches, lr 3e-4 with entropy 0.001: greedy 0); with all three, LSTS converged on the whole spec on
#: 4 of 4 seeds, at 1.5e6-2.5e6 interactions, along the rescue-first route (greedy success 1.00).
SEARCH_RESCUE_QUICK = {"ppo.ent_coef": 0.01, "ppo.lr": 3e-4, "ppo.gamma": 0.95}

#: Env-specific overrides of the quick preset (applied on top of the shared quick config).
QUICK_ENV_OVERRIDES: dict[str, dict[str, Any]] = {"nav": NAV_QUICK, "search_rescue": SEARCH_RESCUE_QUICK}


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
      per 40 updates when ``num_envs`` / ``n_batches`` are scaled up: PandaPush reached 0.90 after 1.29e6
      steps with it, after 6.16e6 with one sync per 320-update cycle); a quarter of each cycle's
      episodes (``greedy_fraction``) run the deterministic policy and are the teacher's signal (exploring
      episodes saturate below the 0.93 threshold).
    Both: 50-step edge episodes and roll-in segments (panda-gym), reach-avoid on (another out-edge of q
    must not trigger, a placed cube must stay placed) in the teacher's outcomes and in the HER reward
    (``avoid_reward``: -1 wherever it is broken), roll-in starts from S0.
    """
    if name not in ("quick", "paper"):
        raise ValueError(f"preset on the DDPG + HER envs must be quick or paper, got {name!r}")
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


def reference_preset(env: str = "doorkey") -> LSTSConfig:
    """The published experiment code's learner and observation on a gridworld (``reference``).

    The observation is the raw MiniGrid (object, colour, state) integer grid with both keys yellow
    (``PRESET_ENV_OPTIONS``: ``obs_mode=minigrid``, ``key_colours=same``), so the carried key is invisible.
    The learner: the reference network (``network.arch=reference``: separate actor and critic, each
    Conv(3x3, 8)-ReLU-MaxPool2 -> Conv(3x3, 16)-ReLU-MaxPool2 -> Linear 64 -> Linear 36, ReLU) and the
    reference PPO: normalised Monte-Carlo returns instead of GAE (``ppo.advantage=mc``), one env, an update
    every 3000 steps of 15 full-batch epochs, entropy 0.01, Adam lr 4e-4 for the actor and 1e-3 for the
    critic; gamma 0.99 and clip 0.2 from appendix E. Edge episodes have T = 500 steps (``task.edge_budget``),
    as the reference run used everywhere. The teacher is the reference run's (as in every preset).

    Choices where the published description leaves things open:

    * advantage = normalised return - the rollout's value (fixed for the 15 epochs), not normalised again
      (``ppo.norm_adv=false``); returns normalised per edge over its own learning steps, std + 1e-7;
      a segment cut by the rollout's end is not bootstrapped (``lsts_jax.agents.ppo.mc_returns``).
    * no gradient clipping, no value-loss clipping, no KL rollback (none is described; they are our
      additions), Adam eps 1e-8 (PyTorch's default); value loss weight 0.5 as ours (with separate
      actor and critic and their own Adam it only scales the critic's gradient, which Adam undoes).
    * weight init and the value head's 0.01 gain stay ours (the published init is not described).
    * edge episodes start by roll-in from S0 and reach-avoid stays on (the paper's, every step counted):
      the issue is which learner and observation make the difference; ``--set task.start=reset`` and
      ``task.avoid_other_edges=false`` give the reference run's hand-built starts and no avoid test.
    * the env's grid is [y, x] where MiniGrid's is [x, y]: a transposed image, the same network up to
      transposed kernels (both spatial axes pool alike).
    * an edge is learned at its first passed test (``confirm_learned=false``, Algorithm 1 as written).
    * DiRL's K and the full-task baselines' 500-step episodes are the paper preset's; QRM keeps the paper
      preset's DQN (it has no PPO).
    """
    from envs_jax.gridworld.base import GridEnv
    from envs_jax.registry import env_class

    if not issubclass(env_class(env), GridEnv):
        raise ValueError(f"preset 'reference' is for the gridworlds (MiniGrid observation), not {env!r}")
    ppo = PPOConfig(
        num_envs=1, num_steps=3000, update_epochs=15, num_minibatches=1, advantage="mc", lr=4e-4,
        critic_lr=1e-3, ent_coef=0.01, norm_adv=False, vf_clip=False, max_grad_norm=None, adam_eps=1e-8,
        rollback_kl=None, network=NetworkConfig(arch="reference", conv_channels=(8, 16)),
    )
    return LSTSConfig(teacher=TeacherConfig(), task=TaskConfig(edge_budget=500), ppo=ppo, budget=50_000_000,
                      chunk_iterations=10, train_edges="current", confirm_learned=False)


def preset_env_options(name: str, env: str) -> dict[str, Any]:
    """The env constructor options preset ``name`` selects on ``env`` (those its constructor takes; none for
    an environment of the user's own, ``module:attr``)."""
    from envs_jax.registry import env_class

    if ":" in env or not PRESET_ENV_OPTIONS.get(name):
        return {}
    params = inspect.signature(env_class(env).__init__).parameters
    return {k: v for k, v in PRESET_ENV_OPTIONS.get(name, {}).items() if k in params}


def preset(name: str, env: str = "doorkey") -> LSTSConfig | LSTSHERConfig:
    """Named LSTS configurations (for the DDPG + HER envs, ``algorithms.HER_ENVS``, see :func:`her_preset`).

    * ``quick``: a small MLP and 32 envs; converges on Door-Key on a 2-core CPU in about a minute.
    * ``paper``: the appendix-E network (2 conv [64, 64] + 2 dense) and a GPU-sized env batch.
    * ``env="nav"`` with ``quick``: 64 envs, 8 minibatches, entropy 0.01, budget 2e7, roll-in failures
      not counted against the learned edge (``NAV_QUICK``); with ``paper`` the last only (``NAV_PAPER``).
    * ``env="search_rescue"`` with ``quick``: entropy 0.01, lr 3e-4, gamma 0.95 (``SEARCH_RESCUE_QUICK``).
    * ``reference``: the published code's learner and observation (:func:`reference_preset`).
    In both, each PPO update trains only the teacher's current edge (``train_edges="current"``, as
    Algorithm 1 does), which makes the update E x cheaper (H100, quick, 10 seeds: 10.3 s instead of 34 s,
    10/10 converged, composed success 0.94). ``with_ct`` switches back to training every edge with data.
    Both keep the paper's/reference run's teacher (eps 0.5, alpha 0.1, progress signal, x = 200 episodes,
    window 100, threshold 0.93) and PPO table (gamma 0.99, lr 1e-3, clip 0.2, GAE 0.95, entropy 0.001).
    """
    from lsts_jax.algorithms import uses_her

    if uses_her(env):
        return her_preset(name)
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")
    if name == "reference":
        return reference_preset(env)
    teacher = TeacherConfig()
    task = TaskConfig(edge_budget=100)
    if name == "quick":
        ppo = PPOConfig(num_envs=32, num_steps=32, update_epochs=4, num_minibatches=4, network=NetworkConfig())
        cfg = LSTSConfig(
            teacher=teacher, task=task, ppo=ppo, budget=5_000_000, chunk_iterations=32, train_edges="current"
        )
        if env in QUICK_ENV_OVERRIDES:
            cfg = apply_overrides(cfg, QUICK_ENV_OVERRIDES[env])
        return cfg
    ppo = PPOConfig(
        num_envs=256,
        num_steps=32,
        update_epochs=4,
        num_minibatches=8,
        network=NetworkConfig(arch="paper", hidden=64, conv_channels=(64, 64)),
    )
    cfg = LSTSConfig(
        teacher=teacher, task=task, ppo=ppo, budget=10_000_000, chunk_iterations=64, train_edges="current"
    )
    return apply_overrides(cfg, NAV_PAPER) if env == "nav" else cfg


_preset = preset  # load_config's argument ``preset`` shadows the function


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
    """Return ``config`` with dotted-path overrides applied, e.g. ``{"ppo.network.arch": "paper"}``.

    The overrides of one config level are applied together (one ``dataclasses.replace`` per level, innermost
    first), so fields that are only valid in combination (``window_order=completion`` with
    ``confirm_learned=false``) can be set in any order; a later override of the same path wins."""
    return _set_all(config, [(path.split("."), value, path) for path, value in overrides.items()])


def _set_all(obj: Any, items: list[tuple[list[str], Any, str]]) -> Any:
    fields = {f.name: f for f in dataclasses.fields(obj)}
    leaves: dict[str, Any] = {}
    groups: dict[str, list[tuple[list[str], Any, str]]] = {}
    for parts, value, path in items:
        name = parts[0]
        if name not in fields:
            raise ValueError(f"unknown config field {path!r}; allowed at this level: {', '.join(sorted(fields))}")
        current = getattr(obj, name)
        if len(parts) > 1:
            if not dataclasses.is_dataclass(current):
                raise ValueError(f"config field {'.'.join(parts[:1])!r} in {path!r} has no sub-fields")
            groups.setdefault(name, []).append((parts[1:], value, path))
            continue
        if dataclasses.is_dataclass(current):
            raise ValueError(f"config field {path!r} is a group; set one of its fields, e.g. {path}.<field>")
        optional = "None" in str(fields[name].type)  # annotations are strings here (``from __future__``)
        leaves[name] = _coerce(value, current, path, optional)
    changes = {name: _set_all(getattr(obj, name), sub) for name, sub in groups.items()} | leaves
    return dataclasses.replace(obj, **changes) if changes else obj


def parse_env_options(env: str, raw: Mapping[str, str]) -> dict[str, Any]:
    """Constructor options of environment ``env`` from ``KEY=VALUE`` text (``--env-set``), typed like their
    defaults by the same coercion as ``--set``.

    Unknown keys raise a ValueError that lists the options the environment takes, so a typo fails on the
    host before anything compiles; the values themselves are checked by the constructor.
    """
    from envs_jax.registry import env_class, import_attr

    if ":" in env:  # "module:attr": the options of the factory or class it names (none for an instance)
        target = import_attr(env)
        target = target.__init__ if isinstance(target, type) else target
        signature = inspect.signature(target) if callable(target) else inspect.Signature()
    else:
        signature = inspect.signature(env_class(env).__init__)
    params = {
        k: p for k, p in signature.parameters.items()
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


def _scope(key: str) -> str | None:
    """The algorithm an override key is scoped to (its first dotted part, if that names one), else None."""
    from lsts_jax.algorithms import ALGOS

    head, dot, _ = key.partition(".")
    return head if dot and head in ALGOS else None


def has_field(config: Any, path: str) -> bool:
    """Whether the dotted ``path`` names a (leaf or group) field of ``config``."""
    obj = config
    for part in path.split("."):
        if not dataclasses.is_dataclass(obj) or part not in {f.name for f in dataclasses.fields(obj)}:
            return False
        obj = getattr(obj, part)
    return True


def load_config(algo: str = "lsts", env: str = "doorkey", preset: str = "quick",
                overrides: Mapping[str, Any] | None = None) -> Any:
    """Algorithm ``algo``'s config on ``env`` under ``preset`` with dotted ``overrides`` applied.

    The preset's LSTS config (``preset(preset, env)``) is the base: a shared key it has (``ppo.lr``,
    ``budget``, ``teacher.threshold``) is set there, so it reaches every algorithm built from it (DiRL's
    PPO, the full-task baselines' window and threshold). Then the algorithm's own config is derived
    (``lsts_jax.algorithms``), a shared key only it has is set on it (``edge_interactions``: DiRL's K), and
    last the keys scoped to it (``gsrs.shaping_terminal=zero``, ``qrm.lr=1e-4``). Keys scoped to other
    algorithms, and shared keys only other algorithms have, are ignored. A key no algorithm has, or a bad
    value, raises a ValueError naming the field.
    """
    from lsts_jax import algorithms

    algorithms.entry(algo, env)  # a bad name, or an algorithm the env's learner does not support
    overrides = dict(overrides or {})
    shared = {k: v for k, v in overrides.items() if _scope(k) is None}
    own = {k.split(".", 1)[1]: v for k, v in overrides.items() if _scope(k) == algo}
    base = _preset(preset, env)
    on_base = {k: v for k, v in shared.items() if has_field(base, k)}
    cfg = algorithms.derive_config(algo, apply_overrides(base, on_base), preset, env)
    rest = {k: v for k, v in shared.items() if k not in on_base}
    unknown = [k for k in rest if not any(has_field(c, k) for c in _all_defaults(env, preset))]
    if unknown:
        apply_overrides(base, {unknown[0]: rest[unknown[0]]})  # raises: unknown field, allowed ones listed
    cfg = apply_overrides(cfg, {k: v for k, v in rest.items() if has_field(cfg, k)})
    try:
        cfg = apply_overrides(cfg, own)
    except ValueError as e:  # e.g. "gsrs: unknown config field 'shaping_terminl'; allowed at this level: ..."
        raise ValueError(f"{algo}: {e}") from None
    check_config(cfg)  # nan and out-of-range counters, which the fields' own checks let through
    return cfg


def _all_defaults(env: str, preset_name: str) -> list[Any]:
    """Every algorithm's default config on ``env`` (those the env's learner supports)."""
    from lsts_jax import algorithms

    base = preset(preset_name, env)
    out = []
    for a in algorithms.ALGOS:
        try:
            out.append(algorithms.derive_config(a, base, preset_name, env))
        except ValueError:  # not supported on this env (DDPG + HER: lsts only)
            pass
    return out


def check_overrides(overrides: Mapping[str, Any], env: str = "doorkey", preset_name: str = "quick") -> None:
    """Validate overrides for every algorithm at once (a table's ``--set``): each key and value must be
    accepted by every algorithm it reaches. ValueError names the field (and the algorithm)."""
    from lsts_jax import algorithms

    for a in algorithms.ALGOS:
        try:
            algorithms.entry(a, env)
        except ValueError:
            continue
        load_config(a, env, preset_name, overrides)


_FIELD_LINE = re.compile(r"^    (\w+)\s*:[^=]*?(?:=.*?)?(?:\s+#\s*(.*))?$")


@functools.cache
def _source_docs(cls: type) -> dict[str, str]:
    """Field name -> the comment that documents it in ``cls``'s source (and its dataclass bases): the
    comment at the end of the field's line, else the comment lines right above it."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            lines = inspect.getsource(klass).splitlines()
        except (OSError, TypeError):
            continue
        above: list[str] = []
        for line in lines[1:]:
            stripped = line.strip()
            if line.startswith("    #") and not line.startswith("     "):
                above.append(stripped.lstrip("#").strip())
                continue
            m = _FIELD_LINE.match(line) if not stripped.startswith(("def ", "@", '"')) else None
            if m and m.group(1) in {f.name for f in dataclasses.fields(klass)}:
                docs[m.group(1)] = (m.group(2) or " ".join(above)).strip()
            above = []
    return docs


def field_doc(cls: type, name: str) -> str:
    """The one-line meaning of field ``name`` of config class ``cls``: ``field(metadata={"doc": ...})`` if
    given, else the comment beside (or above) the field in the source; "" when there is none."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    doc = str(f.metadata.get("doc") or _source_docs(cls).get(name, ""))
    return doc.split(". ")[0].rstrip(".")  # the first sentence of a longer comment


def describe(config: Any, prefix: str = "") -> list[tuple[str, Any, str]]:
    """(dotted key, value, meaning) of every leaf field of ``config``, groups flattened in field order."""
    out: list[tuple[str, Any, str]] = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out += describe(value, f"{prefix}{f.name}.")
        else:
            out.append((prefix + f.name, value, field_doc(type(config), f.name)))
    return out


def format_value(value: Any) -> str:
    """A value as ``--set`` takes it (tuples comma-separated, None as none)."""
    if value is None:
        return "none"
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value).lower() if isinstance(value, bool) else str(value)
