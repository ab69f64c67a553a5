"""Every algorithm by name: its config class, its default config, its constructor and its learner kind.

``make_algo(name, config, env, env_params, spec)`` builds any of them. Which learner an algorithm trains
with (PPO, DDPG + HER or a DQN) is decided here and nowhere else: on a goal-conditioned env (``HER_ENVS``)
``lsts``, ``dirl`` and ``dirl_c`` (``HER_ALGOS``) are their DDPG + HER variants and the others are not
supported; elsewhere the PPO-based curricula are PPO and QRM is a DQN.
``lsts train``, ``lsts table``, the config loader and the playback of a saved run all ask this module.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import jax

from lsts_jax.curricula import dirl, dirl_her, gsrs, lsts, lsts_her, qrm, scratch, tscl
from lsts_jax.evaluate import EvalResult
from lsts_jax.spec import SpecGraph

#: Every algorithm name, in the order of the paper's Table 1 rows.
ALGOS = ("lsts", "lsts_ct", "dirl", "dirl_c", "tscl", "qrm", "gsrs", "scratch")
#: The LSTS rows (the t-tests compare them with the best of the others).
LSTS_FAMILY = ("lsts", "lsts_ct")
#: Envs whose edges are learned by DDPG + HER (goal-conditioned, continuous actions) instead of PPO.
HER_ENVS = ("panda_push2",)
#: The algorithms with a DDPG + HER variant (the only ones on ``HER_ENVS``).
HER_ALGOS = ("lsts", "dirl", "dirl_c")
LEARNERS = ("ppo", "ddpg_her", "dqn")

#: Sizes of the baselines that the LSTS preset does not hold, per preset: DiRL's K (learning steps per
#: edge; paper: 20000 episodes x 100 steps) and the full-task episode length (paper: 500 steps).
BASELINE_PRESETS: dict[str, dict[str, int]] = {
    "quick": {"edge_interactions": 40_000, "episode_budget": 500},
    "paper": {"edge_interactions": 2_000_000, "episode_budget": 500},
    "reference": {"edge_interactions": 2_000_000, "episode_budget": 500},
}
#: DiRL's K with DDPG + HER edges, per preset: quick = 20 edge episodes of 50 steps (its budget is 4000
#: interactions), paper = the PPO preset's 2e6 (a cap: DiRL^c stops an edge at the convergence test).
HER_EDGE_INTERACTIONS: dict[str, int] = {"quick": 1_000, "paper": 2_000_000}


@runtime_checkable
class Algorithm(Protocol):
    """A curriculum as pure functions of one seed's key or state (``jax.vmap`` adds the seed axis).

    Every state has ``interactions`` (every env step), ``nan`` and ``finished``.
    """

    name: str
    config: Any
    env: Any
    env_params: Any
    spec: SpecGraph
    learner: str  # "ppo" | "ddpg_her" | "dqn"
    eval_modes: tuple[bool, ...]  # the policy modes the final evaluation reports (greedy False / True)

    def init(self, key: jax.Array) -> Any: ...

    def chunk(self, state: Any) -> Any: ...

    def running(self, state: Any) -> jax.Array: ...

    def run(self, key: jax.Array) -> Any: ...

    def converged(self, state: Any) -> jax.Array: ...

    def evaluator(self, episodes: int, greedy: bool) -> Callable[[Any, jax.Array], EvalResult]: ...


@dataclass(frozen=True)
class AlgoEntry:
    """One registered algorithm: ``derive(base, preset)`` turns the preset's LSTS config (shared overrides
    applied) into this algorithm's config; ``cls(config, env, env_params, spec)`` builds it."""

    name: str
    config_class: type
    derive: Callable[[Any, str], Any]
    cls: type

    @property
    def learner(self) -> str:
        """"ppo" | "ddpg_her" | "dqn": what the constructor's class trains with."""
        return self.cls.learner


def _dirl(stop_on_converge: bool) -> Callable[[lsts.LSTSConfig, str], dirl.DiRLConfig]:
    def derive(base: lsts.LSTSConfig, preset: str) -> dirl.DiRLConfig:
        return dirl.DiRLConfig(teacher=base.teacher, task=base.task, ppo=base.ppo,
                               edge_interactions=BASELINE_PRESETS[preset]["edge_interactions"],
                               stop_on_converge=stop_on_converge, budget=base.budget,
                               chunk_iterations=base.chunk_iterations)
    return derive


def _dirl_her(stop_on_converge: bool) -> Callable[[lsts_her.LSTSHERConfig, str], dirl_her.DiRLHERConfig]:
    def derive(base: lsts_her.LSTSHERConfig, preset: str) -> dirl_her.DiRLHERConfig:
        return dirl_her.DiRLHERConfig.from_lsts(base, edge_interactions=HER_EDGE_INTERACTIONS[preset],
                                                stop_on_converge=stop_on_converge)
    return derive


def _full_task(base: lsts.LSTSConfig, preset: str) -> scratch.FullTaskConfig:
    return scratch.FullTaskConfig(ppo=base.ppo, episode_budget=BASELINE_PRESETS[preset]["episode_budget"],
                                  window=base.teacher.window, threshold=base.teacher.threshold, budget=base.budget,
                                  chunk_iterations=base.chunk_iterations, train_until=base.train_until)


def _tscl(base: lsts.LSTSConfig, preset: str) -> tscl.TSCLConfig:
    return tscl.TSCLConfig(ppo=base.ppo, episode_budget=BASELINE_PRESETS[preset]["episode_budget"],
                           window=base.teacher.window, threshold=base.teacher.threshold, budget=base.budget,
                           chunk_iterations=base.chunk_iterations, train_until=base.train_until)


def _qrm(base: lsts.LSTSConfig, preset: str) -> qrm.QRMConfig:
    # The same full-task convergence test as the PPO baselines (``teacher.threshold`` reaches QRM too).
    return qrm.QRMConfig.from_preset(preset, budget=base.budget,
                                     episode_budget=BASELINE_PRESETS[preset]["episode_budget"],
                                     chunk_iterations=base.chunk_iterations, window=base.teacher.window,
                                     threshold=base.teacher.threshold, train_until=base.train_until)


_ENTRIES: tuple[AlgoEntry, ...] = (
    AlgoEntry("lsts", lsts.LSTSConfig, lambda base, preset: base, lsts.LSTSRun),
    AlgoEntry("lsts", lsts_her.LSTSHERConfig, lambda base, preset: base, lsts_her.LSTSHERRun),
    AlgoEntry("lsts_ct", lsts.LSTSConfig, lambda base, preset: base.with_ct(True), lsts.LSTSRun),
    AlgoEntry("dirl", dirl.DiRLConfig, _dirl(False), dirl.DiRLRun),
    AlgoEntry("dirl_c", dirl.DiRLConfig, _dirl(True), dirl.DiRLRun),
    AlgoEntry("dirl", dirl_her.DiRLHERConfig, _dirl_her(False), dirl_her.DiRLHERRun),
    AlgoEntry("dirl_c", dirl_her.DiRLHERConfig, _dirl_her(True), dirl_her.DiRLHERRun),
    AlgoEntry("tscl", tscl.TSCLConfig, _tscl, tscl.TSCLRun),
    AlgoEntry("qrm", qrm.QRMConfig, _qrm, qrm.QRMRun),
    AlgoEntry("gsrs", scratch.FullTaskConfig, _full_task, gsrs.GSRSRun),
    AlgoEntry("scratch", scratch.FullTaskConfig, _full_task, scratch.ScratchRun),
)


def _check_name(name: str) -> None:
    if name not in ALGOS:
        raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {name!r}")


def uses_her(env_name: str | None) -> bool:
    """Whether LSTS learns the edges of ``env_name`` (a registry CLI name or id) with DDPG + HER."""
    if env_name is None:
        return False
    from envs_jax.registry import entry as env_entry

    try:
        return env_entry(env_name).cli_name in HER_ENVS
    except ValueError:
        return env_name in HER_ENVS


def entry(name: str, env_name: str | None = None, learner: str | None = None) -> AlgoEntry:
    """The registry entry of algorithm ``name`` on environment ``env_name`` (ValueError lists the allowed).

    ``learner`` (a saved run's recorded kind, summary.json's ``learner``) replaces the decision by env name,
    for an environment the registry does not know.
    """
    _check_name(name)
    if learner is not None and learner not in LEARNERS:
        raise ValueError(f"learner must be one of {', '.join(LEARNERS)}, got {learner!r}")
    her = learner == "ddpg_her" if learner is not None else uses_her(env_name)
    if her and name not in HER_ALGOS:
        raise ValueError(f"algo {name!r} is not supported on {env_name} (DDPG + HER edges); use one of "
                         f"{', '.join(HER_ALGOS)}")
    return next(e for e in _ENTRIES if e.name == name and (e.learner == "ddpg_her") == her)


def learner_kind(name: str, env_name: str | None = None) -> str:
    """"ppo" | "ddpg_her" | "dqn": what algorithm ``name`` trains with on ``env_name``."""
    return entry(name, env_name).learner


def entry_for_config(name: str, config: Any) -> AlgoEntry:
    """The entry of ``name`` whose config class ``config`` is (lsts, dirl, dirl_c: PPO or DDPG + HER by its
    config). The class must match exactly: a DiRL + HER config (a subclass of LSTS-HER's) is no lsts config."""
    _check_name(name)
    candidates = [e for e in _ENTRIES if e.name == name]
    for e in candidates:
        if type(config) is e.config_class:
            return e
    allowed = " or ".join(e.config_class.__name__ for e in candidates)
    raise ValueError(f"algo {name!r} needs a {allowed}, got {type(config).__name__}")


def make_algo(name: str, config: Any, env: Any, env_params: Any, spec: SpecGraph) -> Algorithm:
    """Build algorithm ``name`` with ``config`` (from :func:`lsts_jax.config.load_config`) on an env and spec."""
    e = entry_for_config(name, config)
    if name == "lsts_ct" and not config.task.continue_tasks:
        config = config.with_ct(True)
    algo = e.cls(config, env, env_params, spec)
    algo.name = name
    return algo


def config_of(algo: Algorithm) -> Any:
    """The config ``algo`` was built with, as :func:`lsts_jax.config.load_config` gave it: its ``config``, or
    its ``algorithm_config`` where it runs as another algorithm (TSCL on the LSTS machinery)."""
    return getattr(algo, "algorithm_config", algo.config)


def derive_config(name: str, base: Any, preset: str, env_name: str | None = None) -> Any:
    """Algorithm ``name``'s default config built from the preset's LSTS config ``base``."""
    if preset not in BASELINE_PRESETS:
        raise ValueError(f"preset must be one of {', '.join(BASELINE_PRESETS)}, got {preset!r}")
    return entry(name, env_name).derive(base, preset)


__all__ = ["ALGOS", "HER_ALGOS", "HER_ENVS", "LEARNERS", "LSTS_FAMILY", "AlgoEntry", "Algorithm", "config_of",
           "derive_config", "entry", "entry_for_config", "learner_kind", "make_algo", "uses_her"]
