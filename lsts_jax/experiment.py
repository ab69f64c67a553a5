"""Algorithms x seeds -> results.json, the paper-format table, the t-test and a learning-curve figure.

Every algorithm is a run object with ``_init(key)``, ``_chunk(state)`` (pure, vmapped over seeds here),
``converged(state)``, ``make_evaluate(episodes) -> evaluate(state, key) -> success`` and a state with
``interactions`` (every env step), ``nan`` and ``finished`` (the run stopped: converged, NaN, or ended
without converging). ``run_algorithm`` drives any of them the same way: one
compile for all seeds, chunks until every seed stopped or spent the shared budget, then 100 evaluation
episodes per seed. By default converging algorithms stop at convergence (Algorithm 1), so "success at the
budget" is their final policy's success; with ``Settings.eval_budget`` (``lsts table --eval-budget 1e7``, the
paper's protocol: success "after 1e7 interactions") every algorithm that converges earlier keeps training
until that fixed budget and is evaluated there (DiRL, which ends when Dijkstra pops an accepting node, is
evaluated where it ends). The t-test compares LSTS with the best baseline on those per-seed success rates.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax.traverse_util import flatten_dict

from lsts_jax.checkpoint import RunCheckpointer
from lsts_jax.config import apply_overrides, preset, to_dict
from lsts_jax.curricula import dirl, gsrs, qrm, scratch, tscl
from lsts_jax.curricula.lsts import LSTSConfig, LSTSRun
from lsts_jax.evaluate import make_evaluator
from lsts_jax.spec import SpecGraph
from lsts_jax.stopping import StopRequest, sigterm_sets
from lsts_jax.validation import require_positive_int

ALGOS = ("lsts", "lsts_ct", "dirl", "dirl_c", "tscl", "qrm", "gsrs", "scratch")
LSTS_FAMILY = ("lsts", "lsts_ct")

#: lsts_facts.md section 4 (preprint Table 1, gridworld, 10 seeds): (interactions, success)
PAPER_ROWS = {
    "lsts_ct": ("LSTS^ct", "(5.75 +- 0.38) e6", "0.96 +- 0.02"),
    "lsts": ("LSTS", "(6.12 +- 0.25) e6", "0.95 +- 0.01"),
    "dirl_c": ("DiRL^c", "(7.97 +- 0.46) e6", "0.95 +- 0.03"),
    "dirl": ("DiRL", "(9.62 +- 0.42) e6", "0.94 +- 0.01"),
    "qrm": ("QRM", "5e7 budget", "0.05 +- 0.04"),
    "gsrs": ("GSRS", "5e7", "0"),
    "tscl": ("Teacher-Student", "5e7", "0"),
    "scratch": ("PPO from scratch", "5e7", "0"),
}


class _LSTSAdapter:
    """LSTS / LSTS^ct seen through the experiment interface (the run itself is unchanged)."""

    def __init__(self, run: LSTSRun):
        self.run, self._init, self._chunk, self._running = run, run._init, run._chunk, run._running

    def converged(self, s: Any) -> jax.Array:
        return s.teacher.done

    def make_evaluate(self, episodes: int = 100):
        r = self.run
        ev = make_evaluator(r.env, r.env_params, r.arrays, r.config.task, r.learner, episodes)
        return lambda s, key: ev(s.learner.params, s.teacher, key).success_rate


@dataclass(frozen=True)
class Settings:
    """Sizes shared by all algorithms of one table (``quick``: CPU-sized, ``paper``: GPU, paper budgets)."""

    preset: str = "quick"
    budget: int = 400_000  # shared interaction budget per seed
    dirl_edge_interactions: int = 40_000  # DiRL's K (paper: 2e6 = 20000 episodes x 100 steps)
    full_episode_budget: int = 500  # full-task baselines and TSCL (paper)
    # Env batch of the full-task baselines (scratch, GSRS, TSCL, QRM); None = the preset's. They spend the
    # whole 5e7 budget, so on a GPU a wide batch turns 1.5e5 small iterations into a few thousand large
    # ones (same interactions, counted the same way).
    full_task_envs: int | None = None
    # Env batch of DiRL and DiRL^c (None = the preset's). Fixed-budget DiRL spends K per edge plus the roll-in
    # steps along the path (about 3.5e7 interactions per seed at K = 2e6 on Door-Key), which the preset's
    # 32 envs make a latency-bound loop of ~1e5 iterations on a GPU.
    dirl_envs: int | None = None
    # Dotted overrides of the preset's LSTSConfig (``lsts table --set ppo.ent_coef=0.001``), applied before
    # the shared budget; they reach every PPO algorithm (LSTS, DiRL, TSCL, GSRS, scratch). QRM is a DQN
    # with its own config and ignores them. A key that starts with an algorithm's name
    # (``gsrs.shaping_terminal=zero``, ``qrm.lr=1e-4``) sets that field of that algorithm's own config only.
    overrides: tuple[tuple[str, str], ...] = ()
    # The fixed budget at which every algorithm is evaluated (None: each where it stops, at convergence or
    # the budget). A run converging earlier trains on until then (the configs' ``train_until``); LSTS trains
    # the learned path's edges, weakest first (``curricula.lsts.train_on_step``).
    eval_budget: int | None = None

    def __post_init__(self) -> None:
        if self.eval_budget is not None:
            require_positive_int("eval_budget", self.eval_budget, kinds=int)
            if self.eval_budget > self.budget:
                raise ValueError(f"eval_budget ({self.eval_budget}) must not exceed the budget ({self.budget})")

    def base_config(self, env_name: str = "doorkey") -> LSTSConfig:
        """The preset's LSTSConfig with the shared ``overrides`` and budget (ValueError names a bad field)."""
        shared = {k: v for k, v in self.overrides if _algo_scope(k) is None}
        return replace(apply_overrides(preset(self.preset, env_name), shared), budget=self.budget)

    def algo_overrides(self, algo: str) -> dict[str, str]:
        """The overrides scoped to ``algo`` (``<algo>.<field>=...``), keys without the prefix."""
        return {k.split(".", 1)[1]: v for k, v in self.overrides if _algo_scope(k) == algo}

    @staticmethod
    def quick(budget: int | None = None) -> Settings:
        """CPU-sized settings (quick preset; budget 4e5 unless given, DiRL K = 4e4)."""
        return Settings("quick", budget or 400_000, 40_000)

    @staticmethod
    def paper(budget: int | None = None) -> Settings:
        """The paper's settings (paper preset; budget 5e7 unless given, DiRL K = 2e6)."""
        return Settings("paper", budget or 50_000_000, 2_000_000)


def _algo_scope(key: str) -> str | None:
    """The algorithm an override key is scoped to (its first dotted part, if that names one), else None."""
    head, dot, _ = key.partition(".")
    return head if dot and head in ALGOS else None


def algo_config(algo: str, settings: Settings, env_name: str = "doorkey") -> Any:
    """The config ``algo`` runs with under ``settings``: the preset's PPO/teacher/task and the shared budget,
    then the overrides scoped to ``algo`` (``Settings.overrides``).

    A function of the settings alone (no env, no run object), so ``--resume`` can compare it cheaply with a
    stored row's config.
    """
    own = settings.algo_overrides(algo)
    cfg = _algo_config(algo, settings, env_name)
    if not own:
        return cfg
    try:
        return apply_overrides(cfg, own)
    except ValueError as e:  # e.g. "gsrs: unknown config field 'shaping_terminl'; allowed at this level: ..."
        raise ValueError(f"{algo}: {e}") from None


def _algo_config(algo: str, settings: Settings, env_name: str) -> Any:
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {algo!r}")
    base = settings.base_config(env_name)
    chunk = base.chunk_iterations
    until = settings.eval_budget or 0  # train on to the evaluation budget (0: stop at convergence)
    full_ppo = base.ppo if settings.full_task_envs is None else replace(base.ppo, num_envs=settings.full_task_envs)
    if algo in LSTS_FAMILY:
        return replace(base.with_ct(algo == "lsts_ct"), train_until=until)
    if algo in ("dirl", "dirl_c"):
        dirl_ppo = base.ppo if settings.dirl_envs is None else replace(base.ppo, num_envs=settings.dirl_envs)
        return dirl.DiRLConfig(
            teacher=base.teacher, task=base.task, ppo=dirl_ppo, edge_interactions=settings.dirl_edge_interactions,
            stop_on_converge=algo == "dirl_c", budget=settings.budget, chunk_iterations=chunk,
        )
    if algo in ("scratch", "gsrs"):
        return scratch.FullTaskConfig(
            ppo=full_ppo, episode_budget=settings.full_episode_budget, window=base.teacher.window,
            threshold=base.teacher.threshold, budget=settings.budget, chunk_iterations=chunk, train_until=until,
        )
    if algo == "tscl":
        return tscl.TSCLConfig(
            ppo=full_ppo, episode_budget=settings.full_episode_budget, window=base.teacher.window,
            threshold=base.teacher.threshold, budget=settings.budget, chunk_iterations=chunk, train_until=until,
        )
    # The same full-task convergence test as the PPO baselines (``--set teacher.threshold=`` reaches QRM too).
    cfg = qrm.QRMConfig.from_preset(settings.preset, budget=settings.budget,
                                    episode_budget=settings.full_episode_budget, chunk_iterations=chunk,
                                    window=base.teacher.window, threshold=base.teacher.threshold,
                                    train_until=until)
    if settings.full_task_envs is not None:
        # Keep the replay ratio (sampled transitions per collected transition) of the default config.
        n = settings.full_task_envs
        ratio = cfg.updates_per_iteration * cfg.batch_size / cfg.steps_per_iteration
        cfg = replace(cfg, num_envs=n, batch_size=n, updates_per_iteration=max(1, round(ratio * cfg.num_steps)),
                      buffer_capacity=max(cfg.buffer_capacity, 64 * n))
    return cfg


def build(algo: str, settings: Settings, env: Any, env_params: Any, spec: SpecGraph,
          env_name: str = "doorkey") -> tuple[Any, Any]:
    """(run object, its config) for ``algo``: ``algo_config`` turned into the algorithm's run."""
    cfg = algo_config(algo, settings, env_name)
    if algo in LSTS_FAMILY:
        return _LSTSAdapter(LSTSRun(cfg, env, env_params, spec)), cfg
    return _MAKE_RUN[algo](cfg, env, env_params, spec), cfg


#: The baselines' run constructors (``algo_config`` chose each one's config).
_MAKE_RUN = {"dirl": dirl.make_run, "dirl_c": dirl.make_run, "scratch": scratch.make_run, "gsrs": gsrs.make_run,
             "tscl": tscl.make_run, "qrm": qrm.make_run}


def curve_of(algo: str, run: Any, host: Any, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(interactions, success) of seed ``i``: the algorithm's training-time success measure.

    Baselines log one row per chunk (``state.curve``; TSCL: the Goal task's, in its test's window order).
    LSTS logs per teacher step per-edge windowed success; its curve is the best path's product of those (the
    same estimate DiRL logs).
    """
    if hasattr(host, "curve"):
        n = int(host.curve.length[i])
        return np.asarray(host.curve.interactions[i, :n]), np.asarray(host.curve.success[i, :n])
    n = int(host.log.length[i])
    x = np.asarray(host.log.interactions[i, :n])
    succ = np.asarray(host.log.success[i, :n])
    r = run.run
    order = jnp.asarray(dirl.topological_edge_order(r.spec))
    est = jax.vmap(lambda sr: dirl.chain_success(sr, r.arrays, order))(jnp.asarray(succ)) if n else np.zeros(0)
    return x, np.asarray(est)


def seed_extras(host: Any, i: int) -> dict[str, Any]:
    """Per-seed fields only some algorithms have: ``edge_interactions`` (learning steps per spec edge, like
    ``lsts train``'s summary) where the state counts them (LSTS, LSTS^ct, DiRL, DiRL^c), and
    ``completion_passed_at`` (interactions at which a completion-ordered success window first passed the
    test, None if never; the full-task baselines and TSCL, whose test reads start order: lsts_jax.cohorts)."""
    extras: dict[str, Any] = {}
    if hasattr(host, "edge_interactions"):
        extras["edge_interactions"] = [int(v) for v in np.asarray(host.edge_interactions[i])]
    if hasattr(host, "completion_passed_at"):
        at = int(host.completion_passed_at[i])
        extras["completion_passed_at"] = at if at >= 0 else None
    return extras


COMPACT_SEEDS = ("auto", "on", "off")


def _take(state: Any, idx: np.ndarray) -> Any:
    return jax.tree.map(lambda x: x[idx], state)


def _put(state: Any, idx: np.ndarray, sub: Any) -> Any:
    return jax.tree.map(lambda x, y: x.at[idx].set(y), state, sub)


class RowInterrupted(Exception):
    """A row stopped before its end (deadline or SIGTERM) after saving its state; ``--resume`` continues it."""

    def __init__(self, algo: str, interactions_mean: float, checkpoint_dir: str | None):
        where = f"its state is in {checkpoint_dir}" if checkpoint_dir else "no checkpoint was kept"
        super().__init__(f"{algo} stopped at {interactions_mean:,.0f} interactions per seed (mean); {where}")
        self.algo, self.interactions_mean, self.checkpoint_dir = algo, interactions_mean, checkpoint_dir


def _row_meta(algo: str, cfg: Any, seeds: list[int]) -> dict[str, Any]:
    return {"algo": algo, "config": _jsonable(to_dict(cfg)), "seeds": [int(s) for s in seeds]}


def run_algorithm(algo: str, settings: Settings, env: Any, env_params: Any, spec: SpecGraph, seeds: list[int],
                  env_name: str = "doorkey", eval_episodes: int = 100, progress: bool = True,
                  compact_seeds: str = "auto", checkpoint_dir: str | None = None, checkpoint_every: float = 300.0,
                  resume: bool = False, stop: StopRequest | None = None) -> dict[str, Any]:
    """Run one algorithm for every seed (vmapped); returns its results entry.

    ``compact_seeds``: once at most half of the seeds in the batch still run, continue with only those (one
    more compile per batch size, at most log2(seeds) of them). Under ``vmap`` a stopped seed still costs a
    full share of every chunk, so on a CPU a table whose slowest seed needs 10x the median spends most of
    its time on stopped seeds. ``auto`` compacts on CPU backends only: on a GPU the stopped seeds run in
    parallel and a recompile costs more than it saves. Every seed's computation is independent of the
    others' (tested), but XLA may pick other kernels for another batch size, so a seed's float round-off,
    and through it its trajectory, can differ from the uncompacted run's, as it already differs between a
    4-seed and a 10-seed run of the same seed (measured: bench/RESULTS.md). Runs stay deterministic for a
    given command; the row's ``batch_sizes`` records the sizes used.

    ``checkpoint_dir``: the row saves its whole state (all seeds, the batch being stepped, its timings) there
    every ``checkpoint_every`` seconds of running and when ``stop`` asks it to stop; it then raises
    :class:`RowInterrupted`. ``resume=True`` continues from the latest checkpoint there if it was written for
    the same algorithm, config and seeds (else the row starts over); the continued row is the one an
    uninterrupted run gives (same chunk function, same batch sizes: tested). A finished row deletes its
    checkpoints. A row of a long table on a CPU (hours per row) can so be run over several sessions.
    """
    if compact_seeds not in COMPACT_SEEDS:
        raise ValueError(f"compact_seeds must be one of {', '.join(COMPACT_SEEDS)}, got {compact_seeds!r}")
    compact = compact_seeds == "on" or (compact_seeds == "auto" and jax.default_backend() == "cpu")
    t_start = time.time()
    run, cfg = build(algo, settings, env, env_params, spec, env_name)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    state = jax.jit(jax.vmap(run._init))(keys)
    chunk_jit = jax.jit(jax.vmap(run._chunk))
    chunks = {len(seeds): chunk_jit.lower(state).compile()}  # compiled chunk per batch size
    conv_fn = jax.jit(jax.vmap(run.converged))
    # Whether a seed still runs is the run's own loop condition (with ``train_until`` a converged seed
    # trains on); a run object without one stops at convergence, a NaN or the budget.
    running_fn = jax.jit(jax.vmap(run._running)) if hasattr(run, "_running") else None
    compile_seconds = time.time() - t_start
    budget = settings.budget
    meta = _row_meta(algo, cfg, seeds)
    ckpt = None
    batch = np.arange(len(seeds))  # the seeds each chunk steps (all of them unless compacted)
    before = {"run_seconds": 0.0, "compile_seconds": 0.0, "wall_seconds": 0.0, "chunks": 0, "batch_sizes": []}
    if checkpoint_dir:
        if not resume and os.path.isdir(checkpoint_dir):
            shutil.rmtree(checkpoint_dir)  # a fresh row: an old row's state must not be continued later
        ckpt = RunCheckpointer(checkpoint_dir, max_to_keep=1)
        saved_meta = ckpt.meta() if resume else None
        if saved_meta is not None:
            if {k: saved_meta.get(k) for k in meta} == meta:
                state, _ = ckpt.restore(state)
                batch = np.asarray(saved_meta["batch"], int)
                before = {k: saved_meta[k] for k in before}
                if len(batch) not in chunks:
                    t_c = time.time()
                    chunks[len(batch)] = chunk_jit.lower(_take(state, batch)).compile()
                    compile_seconds += time.time() - t_c
                if progress:
                    print(f"  [{algo}] resumed from {checkpoint_dir} at "
                          f"{np.asarray(state.interactions).mean():,.0f} interactions per seed, "
                          f"{len(batch)} seeds in the batch", file=sys.stderr, flush=True)
            else:
                if progress:
                    print(f"  [{algo}] the checkpoint in {checkpoint_dir} is for another algorithm, config or "
                          "seed list; starting the row over", file=sys.stderr, flush=True)
                ckpt.close()
                shutil.rmtree(checkpoint_dir)
                ckpt = RunCheckpointer(checkpoint_dir, max_to_keep=1)
    sizes_used = {len(seeds), len(batch), *before["batch_sizes"]}
    n_chunks = int(before["chunks"])

    saved_chunks = ckpt.latest_step() if ckpt is not None else None  # the chunk count of the newest checkpoint

    def save(st: Any, run_seconds: float) -> None:
        nonlocal saved_chunks
        if saved_chunks == n_chunks:  # already saved after this chunk (a periodic save, then a stop)
            return
        saved_chunks = n_chunks
        ckpt.save(n_chunks, st, {**meta, "batch": [int(b) for b in batch], "run_seconds": run_seconds,
                                 "compile_seconds": before["compile_seconds"] + compile_seconds + recompile_seconds,
                                 "wall_seconds": before["wall_seconds"] + time.time() - t_start,
                                 "chunks": n_chunks, "batch_sizes": sorted(sizes_used)})

    def active(st: Any) -> np.ndarray:
        # Every run state's ``finished`` covers its NaN stop (and DiRL's ``stuck``); a seed can also stop
        # without converging (DiRL: the popped accepting path has an edge that fails the LSTS test).
        if running_fn is not None:
            return np.asarray(running_fn(st))
        act = ~np.asarray(conv_fn(st)) & ~np.asarray(st.finished)
        return act & (np.asarray(st.interactions) < budget)

    recompile_seconds = 0.0
    t_run = time.time()
    last_save = time.time()

    def run_so_far() -> float:
        return before["run_seconds"] + time.time() - t_run - recompile_seconds

    while (act := active(state)).any():
        if stop is not None and stop():
            if ckpt is not None:
                save(state, run_so_far())
                ckpt.close()
            raise RowInterrupted(algo, float(np.asarray(state.interactions).mean()), checkpoint_dir)
        if compact and act.sum() <= len(batch) // 2:
            batch = np.flatnonzero(act)
            if len(batch) not in chunks:
                t_c = time.time()
                chunks[len(batch)] = chunk_jit.lower(_take(state, batch)).compile()
                recompile_seconds += time.time() - t_c
            sizes_used.add(len(batch))
        if len(batch) == len(seeds):
            state = chunks[len(batch)](state)
        else:
            state = _put(state, batch, chunks[len(batch)](_take(state, batch)))
        jax.block_until_ready(state)
        n_chunks += 1
        if ckpt is not None and time.time() - last_save >= checkpoint_every:
            save(state, run_so_far())
            last_save = time.time()
        if progress:
            inter = np.asarray(state.interactions)
            in_batch = f", {len(batch)} in the batch" if len(batch) < len(seeds) else ""
            print(f"  [{algo} {time.time() - t_start:6.0f}s] interactions {inter.mean():,.0f} "
                  f"({100 * min(inter.mean() / budget, 1):.0f}% of budget), converged "
                  f"{int(np.asarray(conv_fn(state)).sum())}/{len(seeds)}{in_batch}", file=sys.stderr, flush=True)
    run_seconds = run_so_far()
    compile_seconds += recompile_seconds + before["compile_seconds"]
    if ckpt is not None:
        ckpt.close()
        shutil.rmtree(checkpoint_dir, ignore_errors=True)
    eval_keys = jnp.stack([jax.random.PRNGKey(10_000 + s) for s in seeds])
    success = np.asarray(jax.jit(jax.vmap(run.make_evaluate(eval_episodes)))(state, eval_keys))
    converged = np.asarray(conv_fn(state))
    host = jax.device_get(state)
    per_seed = []
    for i, s in enumerate(seeds):
        x, y = curve_of(algo, run, host, i)
        conv_at = int(host.converged_at[i]) if converged[i] else None
        per_seed.append({
            "seed": int(s),
            "converged": bool(converged[i]),
            "converged_at": conv_at,
            "interactions": int(host.interactions[i]),  # every env step spent (train-on included)
            # what the table's "interactions to converge" reads: the spent steps where it did not converge
            "interactions_to_converge": conv_at if conv_at is not None else int(host.interactions[i]),
            "success_rate": float(success[i]),
            "eval_episodes": eval_episodes,
            "nan": bool(host.nan[i]),
            "curve": {"interactions": [int(v) for v in x], "success": [round(float(v), 4) for v in y]},
            **seed_extras(host, i),
        })
    inter = np.array([e["interactions_to_converge"] for e in per_seed], float)
    spent = np.array([e["interactions"] for e in per_seed], float)
    succ = np.array([e["success_rate"] for e in per_seed], float)
    return {
        "algo": algo,
        "config": to_dict(cfg),
        "device": _device_name(),
        "compile_seconds": compile_seconds,
        "run_seconds": run_seconds,
        "batch_sizes": sorted(sizes_used, reverse=True),  # seeds per chunk: more than one size = compacted
        "wall_seconds": before["wall_seconds"] + time.time() - t_start,
        "resumed_chunks": int(before["chunks"]),  # chunks run by earlier calls (0: one uninterrupted call)
        "wall_seconds_before_resume": float(before["wall_seconds"]),  # the earlier calls' share of wall_seconds
        "seeds": per_seed,
        "aggregate": {
            "interactions_mean": float(inter.mean()),  # to converge (the spent budget where it did not)
            "interactions_std": float(inter.std()),
            "spent_interactions_mean": float(spent.mean()),  # > interactions_mean: it trained on (eval_budget)
            "success_mean": float(succ.mean()),
            "success_std": float(succ.std()),
            "converged_fraction": float(np.mean([e["converged"] for e in per_seed])),
        },
    }


def _seed_values(result: dict[str, Any], field: str) -> np.ndarray:
    # Rows stored before ``interactions_to_converge`` existed stopped at convergence: there it equals
    # ``interactions``.
    fallback = {"interactions_to_converge": "interactions"}
    return np.array([float(s[field] if field in s else s[fallback[field]]) for s in result["seeds"]])


def _unpaired(results: dict[str, dict[str, Any]], field: str, best: str) -> dict[str, Any]:
    """scipy.stats.ttest_ind of LSTS vs ``best`` on the per-seed ``field``."""
    from scipy import stats

    a, b = _seed_values(results["lsts"], field), _seed_values(results[best], field)
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        # No spread within either sample: the t statistic is 0/0 (equal means) or +-inf (different means),
        # and scipy would call two seeds at 0.91 vs two at 1.00 "p = 0". Neither is evidence; say so.
        t_stat, p = float("nan"), float("nan")
    else:
        with warnings.catch_warnings():  # one constant sample (every seed at 1.00) is fine; scipy warns anyway
            warnings.simplefilter("ignore", RuntimeWarning)
            res = stats.ttest_ind(a, b)
        t_stat, p = float(res.statistic), float(res.pvalue)
    return {
        "field": field, "lsts_mean": float(a.mean()), "baseline": best, "baseline_mean": float(b.mean()),
        "t": t_stat, "p": p, "significant_95": bool(np.isfinite(p) and p < 0.05),
        "n": [len(a), len(b)],
    }


def _baselines(results: dict[str, dict[str, Any]]) -> list[str]:
    return [a for a in results if a not in LSTS_FAMILY] if "lsts" in results else []


def ttest(results: dict[str, dict[str, Any]], eval_budget: int | None = None) -> dict[str, Any] | None:
    """Unpaired t-test (scipy.stats.ttest_ind) of LSTS vs the baseline with the highest mean success
    (evaluated at ``eval_budget`` interactions, recorded in the result; None: where each run stopped)."""
    base = _baselines(results)
    if not base:
        return None
    best = max(base, key=lambda a: results[a]["aggregate"]["success_mean"])
    return {**_unpaired(results, "success_rate", best), "eval_budget": eval_budget}


def ttest_interactions(results: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The same test on interactions to converge, LSTS vs the baseline with the fewest on average.

    A seed that did not converge counts the interactions it spent (the budget), a lower bound of its true
    cost, so the test errs in the baseline's favour. The paper tests success only; where a flat baseline
    also converges (Door-Key here), this is the half of the comparison that success alone does not show.
    """
    base = _baselines(results)
    if not base:
        return None
    field = "interactions_to_converge"
    return _unpaired(results, field, min(base, key=lambda a: float(_seed_values(results[a], field).mean())))


def _fmt_e6(mean: float, std: float) -> str:
    return f"({mean / 1e6:.3f} +- {std / 1e6:.3f}) e6"


def markdown_table(results: dict[str, dict[str, Any]], budget: int, with_paper: bool = True) -> str:
    """The paper's Table 1 format, our rows beside the paper's."""
    head = "| approach | interactions to converge | success of final policy | converged |"
    sep = "|---|---|---|---|"
    if with_paper:
        head += " paper: interactions | paper: success |"
        sep += "---|---|"
    lines = [head, sep]
    for algo, r in results.items():
        a = r["aggregate"]
        conv = [s["converged_at"] for s in r["seeds"] if s["converged"]]
        if conv:
            inter = _fmt_e6(float(np.mean(conv)), float(np.std(conv)))
            if a["converged_fraction"] < 1:
                inter += f" ({len(conv)} conv.)"
        else:
            inter = f"{budget:.2g} budget"
        name = PAPER_ROWS.get(algo, (algo,))[0]
        row = f"| {name} | {inter} | {a['success_mean']:.2f} +- {a['success_std']:.2f} | " \
              f"{a['converged_fraction'] * 100:.0f}% |"
        if with_paper:
            p = PAPER_ROWS.get(algo, (algo, "-", "-"))
            row += f" {p[1]} | {p[2]} |"
        lines.append(row)
    return "\n".join(lines + _provenance(results))


def _provenance(results: dict[str, dict[str, Any]]) -> list[str]:
    """Footer: the table's wall time (sum of its rows) and, per device, the rows run there.

    A resumed table can join rows from several calls, so neither figure is the last call's alone.
    """
    walls = [float(r["wall_seconds"]) for r in results.values() if "wall_seconds" in r]
    by_device: dict[str, list[str]] = {}
    for algo, r in results.items():
        if r.get("device"):
            by_device.setdefault(r["device"], []).append(PAPER_ROWS.get(algo, (algo,))[0])
    out = []
    until = sorted({int((r.get("config") or {}).get("train_until") or 0) for r in results.values()} - {0})
    if until:
        out.append(f"Success evaluated at {', '.join(f'{u:.3g}' for u in until)} interactions: rows that converged "
                   "earlier trained on until then (LSTS: the learned path's edges); DiRL rows where they stopped.")
    if walls:
        out.append(f"Wall time: {sum(walls):.0f} s for the {len(walls)} rows (compile + run + evaluation).")
    if by_device:
        out.append("Rows ran on: " + "; ".join(f"{d} ({', '.join(n)})" for d, n in by_device.items()) + ".")
    return ["\n" + out[0], *out[1:]] if out else out


def plot_curves(path: str, results: dict[str, dict[str, Any]], budget: int, title: str = "",
                log_x: bool | None = None) -> None:
    """Success vs interactions: mean over seeds and a min-max band, one line per algorithm.

    Each seed's curve is held at its last value after it stopped (converged runs stop early). ``log_x``
    (default: for budgets of 5e6 and more) puts interactions on a log axis: at the paper's 5e7 budget the
    curricula converge within the first 1 % of a linear axis.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log_x = budget >= 5_000_000 if log_x is None else log_x
    grid = np.geomspace(min(1e4, budget / 100), budget, 200) if log_x else np.linspace(0, budget, 200)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for algo, r in results.items():
        ys = []
        for s in r["seeds"]:
            x = np.asarray(s["curve"]["interactions"], float)
            y = np.asarray(s["curve"]["success"], float)
            if x.size == 0:
                x, y = np.array([0.0]), np.array([0.0])
            ys.append(np.interp(grid, np.concatenate([[0.0], x]), np.concatenate([[0.0], y])))
        ys = np.array(ys)
        line = ax.plot(grid, ys.mean(0), label=PAPER_ROWS.get(algo, (algo,))[0], lw=1.6)[0]
        ax.fill_between(grid, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.15)
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel("environment interactions (roll-ins included)")
    ax.set_ylabel("success (training estimate)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _device_name() -> str:
    """'platform:kind' of the first device (e.g. 'gpu:NVIDIA H100 80GB HBM3'), as rows and tables record it."""
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')}"


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x))


# What each config field that was added later did before it existed, where its default changed the
# behaviour: a stored row without the field ran with this value. window_order (session 8): the full-task
# baselines' and TSCL's convergence windows were completion-ordered until then (``lsts_jax.cohorts``).
# ppo.rollback_kl (session 18, on by default since session 20): PPO had no update rollback before it.
# ppo.network.value_init_gain (session 21, default 0.01): the value head was initialised with gain 1.0.
LEGACY_FIELD_VALUES: dict[str, Any] = {"window_order": "completion", "ppo.rollback_kl": None,
                                       "ppo.network.value_init_gain": 1.0}


def _stale_fields(algo: str, row: dict[str, Any], old: dict[str, Any], settings: Settings,
                  env_name: str) -> list[str]:
    """Why a stored row cannot be reused: the config fields in which the current settings differ ([] = reuse).

    Comparing the row's own config (not the whole Settings) lets a resumed table change what only other
    rows use, e.g. ``--full-task-envs`` for a table whose LSTS rows are done. Rows written without a config
    compare the whole Settings (fields an old file lacks take their defaults).
    """
    if "config" in row:
        cfg = algo_config(algo, settings, env_name)
        want = flatten_dict(_jsonable(to_dict(cfg)), sep=".")
        have = flatten_dict(row["config"], sep=".")
        # A field the stored config lacks was added after it was written: the row ran with that field's
        # behaviour from before it existed, which is its LEGACY_FIELD_VALUES entry, or else the field's
        # dataclass default (fields are added with a default that keeps the old behaviour, e.g. DiRL's
        # focus_updates, tested equal to the all-edge update, or ppo.target_kl = None). Nested fields
        # compare by dotted path.
        defaults = flatten_dict(_jsonable(to_dict(type(cfg)())), sep=".")
        missing = (k for k in want
                   if k not in have and LEGACY_FIELD_VALUES.get(k, defaults.get(k, want[k])) != want[k])
        return sorted({*missing, *(k for k in have if want.get(k) != have[k])})
    stored = {**_jsonable(to_dict(Settings())), **(old.get("settings") or {})}
    now = _jsonable(to_dict(settings))
    return sorted(k for k in now if stored.get(k) != now[k])


def run_table(env: Any, env_params: Any, env_name: str, spec: SpecGraph, algos: list[str], seeds: list[int],
              settings: Settings, out: str | None = None, eval_episodes: int = 100,
              progress: bool = True, resume: bool = False, compact_seeds: str = "auto",
              checkpoint_every: float = 300.0, deadline: float | None = None,
              checkpoint_root: str | None = None) -> dict[str, Any]:
    """Every algorithm x seeds; writes results.json, table.md and curves.png under ``out``.

    The files are rewritten after every algorithm, so an interrupted table keeps what it finished;
    ``resume=True`` reuses the algorithms already in ``out/results.json`` (same env, spec and seeds, or an
    error) whose stored config the current settings reproduce, and runs the missing and changed ones.
    ``compact_seeds`` is :func:`run_algorithm`'s (same statistics; per-seed round-off may differ).

    A row being run checkpoints its state under ``<checkpoint_root>/<algo>`` (default root
    ``out/checkpoints``) every ``checkpoint_every``
    seconds (0: never). At ``deadline`` (a ``time.time()``) or on SIGTERM the row saves and stops between
    two chunks; the table is written as it stands (``complete`` false, ``interrupted`` names the row) and
    ``resume=True`` later continues that row where it stopped instead of starting it over.
    """
    if compact_seeds not in COMPACT_SEEDS:
        raise ValueError(f"--compact-seeds must be one of {', '.join(COMPACT_SEEDS)}, got {compact_seeds!r}")
    if not checkpoint_every >= 0:
        raise ValueError(f"--checkpoint-every must be >= 0 seconds, got {checkpoint_every}")
    require_positive_int("eval_episodes", eval_episodes)
    eval_episodes = int(eval_episodes)  # a numpy integer would stop json.dump of results.json
    for a in algos:
        if a not in ALGOS:
            raise ValueError(f"--algos: unknown algorithm {a!r}; allowed: {', '.join(ALGOS)}")
    with_paper = env_name == "doorkey"  # the paper's Table 1 is the Door-Key gridworld's
    t0 = time.time()
    load_before = os.getloadavg()
    results: dict[str, dict[str, Any]] = {}
    wall_before = 0.0
    path = os.path.join(out, "results.json") if out else None
    if resume and path and os.path.exists(path):
        with open(path) as f:
            old = json.load(f)
        for k, v in {"env": env_name, "spec": spec.text, "seeds": seeds}.items():
            if old.get(k) != v:
                raise ValueError(f"--resume: {path} has a different {k} ({old.get(k)!r} vs {v!r})")
        results = {a: r for a, r in old["results"].items() if a in algos}
        for a in list(results):
            stale = _stale_fields(a, results[a], old, settings, env_name)
            if stale:  # run again under the current settings rather than mix two configs in one row
                del results[a]
                print(f"--resume: {a} in {path} ran with a different {', '.join(stale)}; running it again",
                      file=sys.stderr, flush=True)
            else:
                results[a].setdefault("device", old.get("device"))
        # Rows dropped from the table (not in ``algos``) take their wall time with them.
        wall_before = sum(float(r.get("wall_seconds", 0.0)) for r in results.values())
        if progress and results:
            print(f"resumed {', '.join(results)} from {path}", file=sys.stderr, flush=True)

    def summarise() -> dict[str, Any]:
        ordered = {a: results[a] for a in algos if a in results}
        return {
            "env": env_name,
            "spec": spec.text,
            "settings": to_dict(settings),
            "seeds": seeds,
            "device": _device_name(),
            "jax_version": jax.__version__,
            "wall_seconds": wall_before + time.time() - t0,  # this call's plus the resumed rows' own
            "load_average_before": list(load_before),
            "load_average_after": list(os.getloadavg()),
            "results": ordered,
            "complete": all(a in results for a in algos),
            "interrupted": interrupted,
            "ttest": ttest(ordered, settings.eval_budget),
            "ttest_interactions": ttest_interactions(ordered),
            "paper_rows": {k: list(v) for k, v in PAPER_ROWS.items()} if with_paper else {},
            "table_markdown": markdown_table(ordered, settings.budget, with_paper=with_paper),
        }

    def write(summary: dict[str, Any], plot: bool) -> None:
        if not out:
            return
        os.makedirs(out, exist_ok=True)
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(summary, f, indent=1)
        os.replace(tmp, path)
        with open(os.path.join(out, "table.md"), "w") as f:
            f.write(summary["table_markdown"] + "\n\n" + format_ttests(summary) + "\n")
        if plot:
            plot_curves(os.path.join(out, "curves.png"), summary["results"], settings.budget,
                        title=f"{env_name}: {spec.text} ({len(seeds)} seeds, {settings.preset})")

    interrupted: dict[str, Any] | None = None
    stop = StopRequest(deadline)
    root = checkpoint_root or (os.path.join(out, "checkpoints") if out else None)
    checkpointing = bool(root) and checkpoint_every > 0

    message = f"SIGTERM: the row stops after its current chunk{' and saves its state' if checkpointing else ''}"
    with sigterm_sets(stop, message):
        for a in algos:
            if a in results:
                continue
            if progress:
                print(f"== {a}", file=sys.stderr, flush=True)
            ckpt_dir = os.path.join(root, a) if checkpointing else None
            try:
                results[a] = run_algorithm(a, settings, env, env_params, spec, seeds, env_name, eval_episodes,
                                           progress, compact_seeds, checkpoint_dir=ckpt_dir,
                                           checkpoint_every=checkpoint_every, resume=resume, stop=stop)
                # the share of the row spent by the calls that began it
                wall_before += results[a].get("wall_seconds_before_resume", 0.0)
            except RowInterrupted as e:
                interrupted = {"algo": a, "interactions_mean": e.interactions_mean, "checkpoint": ckpt_dir}
                if progress:
                    print(f"stopped: {e}; rerun with --resume to continue it", file=sys.stderr, flush=True)
                break
            write(summarise(), plot=False)
    summary = summarise()
    write(summary, plot=True)
    return summary


def format_ttests(summary: dict[str, Any]) -> str:
    """The table's t-test lines (success, then interactions where there is that test), for table.md and the CLI."""
    tests = [summary["ttest"]] + ([summary["ttest_interactions"]] if summary.get("ttest_interactions") else [])
    return "\n".join(format_ttest(t) for t in tests)


def format_ttest(t: dict[str, Any] | None) -> str:
    """One line describing a t-test result of :func:`ttest` / :func:`ttest_interactions` (or why there is none)."""
    if t is None:
        return "t-test: needs lsts and at least one baseline"
    on_interactions = t.get("field") in ("interactions", "interactions_to_converge")
    fmt = "{:.3g}" if on_interactions else "{:.3f}"
    means = f"LSTS {fmt.format(t['lsts_mean'])} vs {t['baseline']} {fmt.format(t['baseline_mean'])}"
    at = (f"at {t['eval_budget']:.3g} interactions (earlier converged runs trained on)" if t.get("eval_budget")
          else "at the budget")
    what = ("interactions to converge (a seed that did not converge counts its budget)" if on_interactions
            else f"success over eval episodes {at}")
    if not np.isfinite(t["p"]):
        return (f"t-test on {what}: undefined, {means} "
                "with no spread within either sample (in each, every seed scored the same)")
    verdict = "significant" if t["significant_95"] else "not significant"
    return f"t-test (unpaired, {what}): {means}: t = {t['t']:.3f}, p = {t['p']:.3g} ({verdict} at 95 %)"
