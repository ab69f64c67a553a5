"""Algorithms x seeds -> results.json, the paper-format table, the t-test and a learning-curve figure.

Every row is an ``Algorithm`` (``lsts_jax.algorithms``) run by the one host driver, ``lsts_jax.driver.train``:
one compile for all seeds, chunks until every seed stopped or spent the shared budget, then 100 evaluation
episodes per seed. By default converging algorithms stop at convergence (Algorithm 1), so "success at the
budget" is their final policy's success; with ``--set train_until=1e7`` (the paper's protocol: success
"after 1e7 interactions") every algorithm that converges earlier keeps training until that fixed budget and
is evaluated there (DiRL, which ends when Dijkstra pops an accepting node, is evaluated where it ends). The
t-test compares LSTS with the best baseline on those per-seed success rates.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs_jax.registry import constructor_options
from lsts_jax import prewarm, stats
from lsts_jax.algorithms import ALGOS, LSTS_FAMILY, Algorithm, config_of, derive_config, entry, make_algo
from lsts_jax.config import check_overrides, has_field, load_config, to_dict
from lsts_jax.config import preset as preset_config
from lsts_jax.curricula import dirl
from lsts_jax.driver import COMPACT_SEEDS, Background, Precompiled, RowInterrupted, evaluate_seeds, precompile, train
from lsts_jax.results import edge_tests, figure_png_bytes, route_fields
from lsts_jax.rundir import atomic_write_bytes, prepare_run_dir
from lsts_jax.spec import SpecGraph
from lsts_jax.stopping import StopRequest, sigterm_sets
from lsts_jax.validation import require_int_at_least, require_positive_int

__all__ = ["ALGOS", "COMPACT_SEEDS", "PAPER_ROWS", "TABLE_SIZES", "RowInterrupted", "format_ttest",
           "format_ttests", "markdown_table", "run_algorithm", "run_table", "sized_key_applies", "table_configs",
           "ttest", "ttest_continuation", "ttest_interactions", "with_iqm"]

#: The table's shared sizes per ``--quick`` / full run, applied as the first overrides of every row's
#: config: the interaction budget per seed and DiRL's K (learning steps per edge). The full table is a GPU
#: job, so its baselines also get wide env batches: the full-task baselines spend the whole 5e7 budget and
#: fixed-budget DiRL about 3.5e7, which at the presets' 32 envs would be ~1e5 latency-bound iterations (same
#: interactions, counted the same way). QRM keeps its replay ratio (``qrm_batch_overrides``).
TABLE_SIZES: dict[str, dict[str, int]] = {
    "quick": {"budget": 400_000, "edge_interactions": 40_000},
    "paper": {"budget": 50_000_000, "edge_interactions": 2_000_000,
              "scratch.ppo.num_envs": 512, "gsrs.ppo.num_envs": 512, "tscl.ppo.num_envs": 512,
              "qrm.num_envs": 512, "dirl.ppo.num_envs": 128, "dirl_c.ppo.num_envs": 128},
}


#: Presets whose PPO env batch is part of the setting (``reference``: one env, 3000-step rollouts): the table's
#: sizes do not widen their PPO env batches (``*.ppo.num_envs``); an explicit ``--set`` still does.
FIXED_ENV_BATCH_PRESETS = ("reference",)


def qrm_batch_overrides(config: Any, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The QRM fields that keep its replay ratio (sampled per collected transition) when ``qrm.num_envs`` is set
    and ``qrm.batch_size`` / ``updates_per_iteration`` / ``buffer_capacity`` are not: batch = envs, updates
    scaled to the same ratio, a buffer of at least 64 x envs. ``config`` is QRM's config before the change."""
    if "qrm.num_envs" not in overrides:
        return {}
    n = int(float(overrides["qrm.num_envs"]))
    ratio = config.updates_per_iteration * config.batch_size / config.steps_per_iteration
    derived = {"qrm.batch_size": n, "qrm.updates_per_iteration": max(1, round(ratio * config.num_steps)),
               "qrm.buffer_capacity": max(config.buffer_capacity, 64 * n)}
    return {k: v for k, v in derived.items() if k not in overrides}

#: The paper's Table 1 (gridworld, 10 seeds, 5e7 budget): (row name, interactions, success)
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


def curve_of(algo: Algorithm, host: Any, i: int) -> tuple[np.ndarray, np.ndarray]:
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
    order = jnp.asarray(dirl.topological_edge_order(algo.spec))
    est = jax.vmap(lambda sr: dirl.chain_success(sr, algo.arrays, order))(jnp.asarray(succ)) if n else np.zeros(0)
    return x, np.asarray(est)


def seed_extras(host: Any, i: int, spec: SpecGraph | None = None, ev: Any = None) -> dict[str, Any]:
    """Per-seed fields only some algorithms have: ``edge_interactions`` (learning steps per spec edge, like
    ``lsts train``'s summary) where the state counts them (LSTS, LSTS^ct, DiRL, DiRL^c),
    ``completion_passed_at`` (interactions at which a completion-ordered success window first passed the
    test, None if never; the full-task baselines and TSCL, whose test reads start order: lsts_jax.cohorts),
    and where the state has a teacher the route (``results.route_fields`` of ``spec`` and the evaluation
    ``ev``: learned path, learned and discarded edges) and each edge's ``edge_tests``."""
    extras: dict[str, Any] = {}
    if hasattr(host, "edge_interactions"):
        extras["edge_interactions"] = [int(v) for v in np.asarray(host.edge_interactions[i])]
    if hasattr(host, "completion_passed_at"):
        at = int(host.completion_passed_at[i])
        extras["completion_passed_at"] = at if at >= 0 else None
    if spec is not None:
        extras |= route_fields(spec, host, i, ev)
    tests = edge_tests(host, i)
    if tests is not None:
        extras["edge_tests"] = tests
    return extras


def sized_key_applies(key: str, env_name: str, preset: str) -> bool:
    """Whether a ``TABLE_SIZES`` key reaches this env's configs: a key scoped to an algorithm
    (``dirl.ppo.num_envs``) only where that algorithm's config there has the field (DiRL with DDPG + HER
    edges has no PPO env batch); shared keys always (each algorithm that has the field takes it)."""
    head, _, rest = key.partition(".")
    if head not in ALGOS or not rest:
        return True
    try:
        entry(head, env_name)
    except ValueError:  # the algorithm does not run here; its scoped keys are ignored anyway
        return True
    return has_field(derive_config(head, preset_config(preset, env_name), preset, env_name), rest)


def table_configs(algos: Sequence[str], env_name: str = "doorkey", preset: str = "quick", sizes: str = "quick",
                  overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Every row's config: :func:`lsts_jax.config.load_config` with the table's sizes (``TABLE_SIZES``, less the
    PPO env batches under ``FIXED_ENV_BATCH_PRESETS``) as the first overrides, then ``overrides`` (shared keys
    reach every algorithm that has the field; a key that starts with an algorithm's name,
    ``gsrs.shaping_terminal=zero``, sets that algorithm's config only).

    A function of the arguments alone (no env, no run object), so ``--resume`` can compare it cheaply with a
    stored row's config. A bad key or value raises a ValueError naming the field (and the algorithm).
    """
    if sizes not in TABLE_SIZES:
        raise ValueError(f"sizes must be one of {', '.join(TABLE_SIZES)}, got {sizes!r}")
    for a in algos:
        if a not in ALGOS:
            raise ValueError(f"--algos: unknown algorithm {a!r}; allowed: {', '.join(ALGOS)}")
    fixed = preset in FIXED_ENV_BATCH_PRESETS
    sized = {k: v for k, v in TABLE_SIZES[sizes].items()
             if not (fixed and k.endswith(".ppo.num_envs")) and sized_key_applies(k, env_name, preset)}
    merged = {**sized, **dict(overrides or {})}
    if "qrm" in algos:  # QRM's batch fields follow qrm.num_envs from its config without QRM's own keys
        shared = {k: v for k, v in merged.items() if not k.startswith("qrm.")}
        merged |= qrm_batch_overrides(load_config("qrm", env_name, preset, shared), merged)
    check_overrides(merged, env_name, preset)
    return {a: load_config(a, env_name, preset, merged) for a in algos}


def run_algorithm(algo: Algorithm, seeds: list[int], env_name: str = "doorkey", eval_episodes: int = 100,
                  progress: bool = True, compact_seeds: str = "auto", checkpoint_dir: str | None = None,
                  checkpoint_every: float = 300.0, resume: bool = False,
                  stop: StopRequest | None = None, memory_check: bool = True,
                  env_options: Mapping[str, Any] | None = None,
                  precompiled: Precompiled | None = None) -> dict[str, Any]:
    """One row: ``algo`` for every seed through :func:`lsts_jax.driver.train` (``table_row=True``), then
    ``eval_episodes`` evaluation episodes per seed; returns the row's results entry.

    ``compact_seeds`` is the driver's (auto: on CPU backends only; the row's ``batch_sizes`` records the
    sizes used). ``checkpoint_dir``: the row saves its whole state (all seeds, the batch being stepped, its
    timings) there every ``checkpoint_every`` seconds of running and when ``stop`` asks it to stop; it then
    raises :class:`RowInterrupted`. ``resume=True`` continues from the latest checkpoint there if it was
    written for the same algorithm, config and seeds (else the row starts over); the continued row is the
    one an uninterrupted run gives (same chunk function, same batch sizes: tested). A finished row deletes its
    checkpoints, so a row of a long table on a CPU (hours per row) can be run over several calls.
    ``env_options``: the constructor options the env was built with, kept in the row's checkpoint metadata
    (a checkpoint made with other options is not continued). ``precompiled``: the row's programs compiled
    beforehand (:func:`lsts_jax.driver.precompile`, the table's background compile).
    """
    require_positive_int("eval_episodes", eval_episodes)
    name, cfg = algo.name, config_of(algo)
    t_start = time.time()
    summary, host = train(algo, seeds, env_name=env_name, env_options=env_options, resume=resume,
                          eval_episodes=eval_episodes,
                          progress=progress, checkpoint=bool(checkpoint_dir), checkpoint_every=checkpoint_every,
                          stop=stop if stop is not None else (lambda: False), compact_seeds=compact_seeds,
                          checkpoint_dir=checkpoint_dir, table_row=True, memory_check=memory_check,
                          precompiled=precompiled)
    # summary.json's evaluation: the main mode, and greedy where the algorithm has a second mode (LSTS samples
    # its policies; a converged chain should also work deterministically)
    try:
        main_ev, greedy_ev = evaluate_seeds(algo, host, list(seeds), eval_episodes,
                                            compiled=None if precompiled is None else precompiled.evaluation)
    except (TypeError, ValueError):  # the host state's types do not fit the precompiled program
        if precompiled is None or precompiled.evaluation is None:
            raise
        main_ev, greedy_ev = evaluate_seeds(algo, host, list(seeds), eval_episodes)
    success = np.asarray(main_ev.success_rate)
    greedy = np.asarray(greedy_ev.success_rate) if len(set(algo.eval_modes)) > 1 else None
    converged = np.asarray(summary["converged"])
    per_seed = []
    for i, s in enumerate(seeds):
        x, y = curve_of(algo, host, i)
        conv_at = int(host.converged_at[i]) if converged[i] else None
        per_seed.append({
            "seed": int(s),
            "converged": bool(converged[i]),
            "converged_at": conv_at,
            "interactions": int(host.interactions[i]),  # every env step spent (train-on included)
            # what the table's "interactions to converge" reads: the spent steps where it did not converge
            "interactions_to_converge": conv_at if conv_at is not None else int(host.interactions[i]),
            "success_rate": float(success[i]),
            **({"success_greedy": float(greedy[i])} if greedy is not None else {}),
            "eval_episodes": int(eval_episodes),
            "nan": bool(host.nan[i]),
            "curve": {"interactions": [int(v) for v in x], "success": [round(float(v), 4) for v in y]},
            **seed_extras(host, i, algo.spec, main_ev),
        })
    inter = np.array([e["interactions_to_converge"] for e in per_seed], float)
    spent = np.array([e["interactions"] for e in per_seed], float)
    succ = np.array([e["success_rate"] for e in per_seed], float)
    wall_before = summary["wall_seconds_total"] - summary["wall_seconds"]
    return {
        "algo": name,
        "config": to_dict(cfg),
        "device": _device_name(),
        "compile_seconds": summary["compile_seconds_total"],
        "background_compile_seconds": summary["background_compile_seconds"],
        "run_seconds": summary["run_seconds_total"],
        "batch_sizes": summary["batch_sizes"],  # seeds per chunk: more than one size = compacted
        "wall_seconds": wall_before + time.time() - t_start,
        "resumed_chunks": int(summary["resumed_chunks"]),  # chunks run by earlier calls (0: one uninterrupted)
        "wall_seconds_before_resume": float(wall_before),  # the earlier calls' share of wall_seconds
        "seeds": per_seed,
        "aggregate": {
            "interactions_mean": float(inter.mean()),  # to converge (the spent budget where it did not)
            "interactions_std": float(inter.std()),
            "spent_interactions_mean": float(spent.mean()),  # > interactions_mean: it trained on (train_until)
            "success_mean": float(succ.mean()),
            "success_std": float(succ.std()),
            "converged_fraction": float(np.mean([e["converged"] for e in per_seed])),
            **({"success_greedy_mean": float(greedy.mean()), "success_greedy_std": float(greedy.std())}
               if greedy is not None else {}),
            # IQM and 95 % bootstrap interval over seeds (lsts_jax.stats): interactions to converge, success
            **stats.aggregate_fields(inter, succ),
        },
    }


def _seed_values(result: dict[str, Any], field: str) -> np.ndarray:
    # Rows stored before ``interactions_to_converge`` existed stopped at convergence: there it equals
    # ``interactions``.
    fallback = {"interactions_to_converge": "interactions"}
    return np.array([float(s[field] if field in s else s[fallback[field]]) for s in result["seeds"]])


def with_iqm(result: dict[str, Any]) -> dict[str, Any]:
    """``result`` with the IQM fields in its ``aggregate`` (``stats.aggregate_fields``), computed from its seeds
    where it was stored without them (a row written before they existed)."""
    a = result["aggregate"]
    if all(k in a for k in IQM_FIELDS):
        return result
    fields = stats.aggregate_fields(_seed_values(result, "interactions_to_converge"),
                                    _seed_values(result, "success_rate"))
    return {**result, "aggregate": {**a, **fields}}


IQM_FIELDS = ("interactions_iqm", "interactions_ci95", "success_iqm", "success_ci95")


def _unpaired(results: dict[str, dict[str, Any]], field: str, best: str, ours: str = "lsts") -> dict[str, Any]:
    """scipy.stats.ttest_ind of ``ours`` (LSTS) vs ``best`` on the per-seed ``field``."""
    from scipy import stats

    a, b = _seed_values(results[ours], field), _seed_values(results[best], field)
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
        "field": field, "ours": ours, "lsts_mean": float(a.mean()), "baseline": best, "baseline_mean": float(b.mean()),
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


def ttest_continuation(results: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """LSTS^ct vs LSTS on interactions to converge (the paper's LSTS^ct <= LSTS), where both rows ran."""
    if "lsts" not in results or "lsts_ct" not in results:
        return None
    return _unpaired(results, "interactions_to_converge", "lsts", ours="lsts_ct")


def _fmt_e6(mean: float, std: float) -> str:
    return f"({mean / 1e6:.3f} +- {std / 1e6:.3f}) e6"


def markdown_table(results: dict[str, dict[str, Any]], budget: int, with_paper: bool = True,
                   table_wall: float | None = None) -> str:
    """The paper's Table 1 format, our rows beside the paper's, then the IQM [95 % CI] columns (interactions
    to converge, a seed that did not converge counting what it spent; success). ``table_wall``: the
    table's own wall time, named in the footer where its rows overlapped (``rows_at_once``)."""
    head = "| approach | interactions to converge | success of final policy | converged |"
    sep = "|---|---|---|---|"
    # the greedy column where a row evaluated a second mode (LSTS's sampled policies run deterministically)
    greedy = any("success_greedy_mean" in r["aggregate"] for r in results.values())
    if greedy:
        head, sep = head[:-len(" converged |")] + " greedy success | converged |", sep + "---|"
    if with_paper:
        head += " paper: interactions | paper: success |"
        sep += "---|---|"
    head += " interactions IQM [95% CI] e6 | success IQM [95% CI] |"
    sep += "---|---|"
    lines = [head, sep]
    for algo, r in results.items():
        a = with_iqm(r)["aggregate"]
        conv = [s["converged_at"] for s in r["seeds"] if s["converged"]]
        if conv:
            inter = _fmt_e6(float(np.mean(conv)), float(np.std(conv)))
            if a["converged_fraction"] < 1:
                inter += f" ({len(conv)} conv.)"
        else:
            inter = f"{budget:.2g} budget"
        name = PAPER_ROWS.get(algo, (algo,))[0]
        row = f"| {name} | {inter} | {a['success_mean']:.2f} +- {a['success_std']:.2f} |"
        if greedy:
            row += (f" {a['success_greedy_mean']:.2f} +- {a['success_greedy_std']:.2f} |"
                    if "success_greedy_mean" in a else " - |")
        row += f" {a['converged_fraction'] * 100:.0f}% |"
        if with_paper:
            p = PAPER_ROWS.get(algo, (algo, "-", "-"))
            row += f" {p[1]} | {p[2]} |"
        row += (f" {stats.format_iqm(a['interactions_iqm'], a['interactions_ci95'], 1e6, 3)} |"
                f" {stats.format_iqm(a['success_iqm'], a['success_ci95'])} |")
        lines.append(row)
    if greedy:
        lines.append("Greedy success: the same evaluation with every policy run deterministically (argmax); "
                     "-: the row has one policy mode, the one it trains with.")
    return "\n".join(lines + _provenance(results, table_wall))


def _provenance(results: dict[str, dict[str, Any]], table_wall: float | None = None) -> list[str]:
    """Footer: the table's wall time (sum of its rows, or ``table_wall`` where the rows ran at the same
    time) and, per device, the rows run there.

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
    if walls and table_wall is not None and table_wall < 0.95 * sum(walls):  # rows overlapped
        out.append(f"Wall time: {table_wall:.0f} s for the table, its {len(walls)} rows running at the same time "
                   f"(their own wall times, compile + run + evaluation, sum to {sum(walls):.0f} s).")
    elif walls:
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
    if ax.get_legend_handles_labels()[0]:  # an interrupted first row has no curve yet
        ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    atomic_write_bytes(path, figure_png_bytes(fig))


def _device_name() -> str:
    """'platform:kind' of the first device (e.g. 'gpu:NVIDIA H100 80GB HBM3'), as rows and tables record it."""
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')}"


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x))


#: Config fields that choose how a result is computed, not what: a stored row that differs only in these is
#: today's result (``ppo.network.edge_apply``: every mode computes the same forward pass, to float round-off,
#: ``tests/test_edge_apply.py``; bit for bit for the MLP on some CPUs; GPU runs are not bit-reproducible
#: anyway; ``ppo.flat_adam``: the same Adam update on one flat vector per edge, to float round-off,
#: ``tests/test_flat_adam.py``).
RESULT_NEUTRAL_FIELDS = ("network.edge_apply", "ppo.flat_adam")

#: Fields added after results were stored, with the value that reproduces the behaviour from before they
#: existed: a stored row that lacks one matches today's config when today's holds that value.
#: A callable entry gives that value from the row's own flat config and the field's dotted key (``test_start``:
#: under roll-in starts a test episode always began at S0).
ADDED_FIELDS: dict[str, Any] = {
    "keep_tested_params": False, "confirm_learned": False, "sampled_test": False, "confirm_sampled": False,
    "test_start": lambda have, k: "s0" if have.get(_sibling(k, "start"), "rollin") == "rollin" else "start",
    # inert under roll-in starts, so a roll-in row that lacks it matches today's value
    "reset_sampled_s0": lambda have, k: have.get(_sibling(k, "task.start"), "rollin") != "reset",
    # inert without LSTS^ct continuations (its earlier behaviour, True, was to file them)
    "sampled_window_continuations": lambda have, k: bool(have.get(_sibling(k, "task.continue_tasks"), False)),
    # a compute dtype (ddpg.dtype, ppo.network.dtype): float32 before the field existed
    "dtype": "float32",
}


def _sibling(key: str, name: str) -> str:
    """The dotted key ``name`` beside ``key`` (in the same config section)."""
    return key.rsplit(".", 1)[0] + "." + name if "." in key else name


def stale_fields(row: dict[str, Any], config: Any) -> list[str]:
    """Why a stored row cannot be reused: the config fields in which today's ``config`` differs from the row's
    stored one, dotted ([] = reuse). A field one of them lacks counts as different; the
    ``RESULT_NEUTRAL_FIELDS`` do not count, nor an ``ADDED_FIELDS`` entry the row lacks while today's config
    holds its earlier-behaviour value."""
    want = _flat(_jsonable(to_dict(config)))
    have = _flat(row.get("config") or {})

    def added(k: str) -> bool:
        name = k.rsplit(".", 1)[-1]
        if k in have or name not in ADDED_FIELDS:
            return False
        earlier = ADDED_FIELDS[name]
        return want.get(k, _MISSING) == (earlier(have, k) if callable(earlier) else earlier)

    return sorted(k for k in want.keys() | have.keys() if want.get(k, _MISSING) != have.get(k, _MISSING)
                  and not k.endswith(RESULT_NEUTRAL_FIELDS) and not added(k))


_MISSING = object()


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out |= _flat(v, f"{prefix}{k}.")
        else:
            out[prefix + k] = v
    return out


def run_table(env: Any, env_params: Any, env_name: str, spec: SpecGraph, configs: Mapping[str, Any],
              seeds: list[int], out: str | None = None, eval_episodes: int = 100,
              progress: bool = True, resume: bool = False, compact_seeds: str = "auto",
              checkpoint_every: float = 300.0, deadline: float | None = None,
              checkpoint_root: str | None = None, plan: Mapping[str, Any] | None = None,
              overwrite: bool = False, memory_check: bool = True,
              env_options: Mapping[str, Any] | None = None, background_compile: bool = True,
              rows_at_once: int = 1, compile_processes: int | None = 0) -> dict[str, Any]:
    """Every algorithm of ``configs`` (name -> config, :func:`table_configs`) x seeds; writes results.json,
    table.md and curves.png under ``out``. ``plan`` (e.g. the preset, sizes and overrides) is stored as the
    file's ``settings``; ``env_options`` (the constructor options ``env`` was built with, ``--env-set`` and
    the preset's) as its ``env_options``.

    The files are rewritten after every algorithm, so an interrupted table keeps what it finished;
    ``resume=True`` reuses the algorithms already in ``out/results.json`` (same env, env options, spec and
    seeds, or an error) whose stored config equals today's, and runs the missing and changed ones.
    ``compact_seeds`` is :func:`run_algorithm`'s (same statistics; per-seed round-off may differ).

    A row being run checkpoints its state under ``<checkpoint_root>/<algo>`` (default root
    ``out/checkpoints``) every ``checkpoint_every``
    seconds (0: never). At ``deadline`` (a ``time.time()``) or on SIGTERM the row saves and stops between
    two chunks; the table is written as it stands (``complete`` false, ``interrupted`` names the row) and
    ``resume=True`` later continues that row where it stopped instead of starting it over.

    ``out`` is a run directory (:mod:`lsts_jax.rundir`): locked for the whole table; one that already holds
    anything is refused unless ``resume`` or ``overwrite``. table.md and curves.png are written atomically
    before results.json. ``memory_check``: each row's :func:`lsts_jax.memory.check_fits` before it compiles.
    ``background_compile``: while a row runs, the next row's programs compile in a background thread
    (:func:`lsts_jax.driver.precompile`), so only the first row waits for its compile; each row records
    ``background_compile_seconds`` beside the ``compile_seconds`` it waited for.

    ``rows_at_once`` > 1 runs that many rows at a time, each in its own thread on the same devices (each
    compiling when it starts). The rows share the devices and the host's cores, so each runs slower than
    alone (on one H200 the Door-Key table took 394 s with 8 rows at once; bench/RESULTS.md). Each row runs
    the programs and keys it runs alone, so its results are the same; the rows share the devices' memory
    (each row's memory check sees what is free when it starts, not what the rows beside it will still
    allocate). At a deadline or SIGTERM every running row saves and stops, rows not yet started stay missing
    (``--resume`` runs them), and ``interrupted_rows`` lists the stopped rows (``interrupted`` is the first of
    them, in ``configs`` order).

    ``compile_processes``: with rows at once, that many worker processes compile the rows ahead into the
    persistent caches (:mod:`lsts_jax.prewarm`), so the rows' threads do not take turns tracing on one
    interpreter; each such row records ``compiled_ahead_seconds``. 0 (the default): none, each row compiles in
    its own thread; None: one per row at once, at most one per core. It needs XLA's persistent cache (``lsts``
    sets one). Off by default: on one GPU it did not pay, because the rows compiled ahead all start running
    together and slow each other down by about what the compiles saved (bench/RESULTS.md).
    """
    require_positive_int("--rows-at-once", rows_at_once)
    if compile_processes is not None:
        require_int_at_least("--compile-processes", compile_processes, 0)
    if compact_seeds not in COMPACT_SEEDS:
        raise ValueError(f"--compact-seeds must be one of {', '.join(COMPACT_SEEDS)}, got {compact_seeds!r}")
    if not checkpoint_every >= 0:
        raise ValueError(f"--checkpoint-every must be >= 0 seconds, got {checkpoint_every}")
    require_positive_int("eval_episodes", eval_episodes)
    eval_episodes = int(eval_episodes)  # a numpy integer would stop json.dump of results.json
    algos = list(configs)
    for a in algos:
        if a not in ALGOS:
            raise ValueError(f"--algos: unknown algorithm {a!r}; allowed: {', '.join(ALGOS)}")
    budget = max(int(c.budget) for c in configs.values())
    eval_budget = max(int(getattr(c, "train_until", 0)) for c in configs.values()) or None
    with_paper = env_name == "doorkey"  # the paper's Table 1 is the Door-Key gridworld's
    if out:
        with prepare_run_dir(out, resume=resume, overwrite=overwrite) as run_dir:
            return _run_table(env, env_params, env_name, spec, configs, seeds, run_dir, eval_episodes, progress,
                              resume, compact_seeds, checkpoint_every, deadline, checkpoint_root, plan,
                              memory_check, algos, budget, eval_budget, with_paper, env_options,
                              background_compile, rows_at_once, compile_processes)
    return _run_table(env, env_params, env_name, spec, configs, seeds, None, eval_episodes, progress, resume,
                      compact_seeds, checkpoint_every, deadline, checkpoint_root, plan, memory_check, algos,
                      budget, eval_budget, with_paper, env_options, background_compile, rows_at_once,
                      compile_processes)


def _run_table(env: Any, env_params: Any, env_name: str, spec: SpecGraph, configs: Mapping[str, Any],
               seeds: list[int], run_dir: Any, eval_episodes: int, progress: bool, resume: bool,
               compact_seeds: str, checkpoint_every: float, deadline: float | None, checkpoint_root: str | None,
               plan: Mapping[str, Any] | None, memory_check: bool, algos: list[str], budget: int,
               eval_budget: int | None, with_paper: bool,
               env_options: Mapping[str, Any] | None = None, background_compile: bool = True,
               rows_at_once: int = 1, compile_processes: int | None = 0) -> dict[str, Any]:
    """:func:`run_table` with its run directory (None: no ``out``) prepared and locked."""
    out = run_dir.path if run_dir is not None else None
    t0 = time.time()
    load_before = os.getloadavg()
    results: dict[str, dict[str, Any]] = {}
    wall_before = 0.0
    path = os.path.join(out, "results.json") if out else None
    if resume and path and os.path.exists(path):
        try:
            with open(path) as f:
                old = json.load(f)
            old["results"].items()
        except (ValueError, KeyError, AttributeError, TypeError) as e:
            raise ValueError(f"--resume: {path} is not a readable results file ({type(e).__name__}: {e}); "
                             "use --overwrite to start the table over") from None
        env_opts = _jsonable(dict(env_options or {}))
        for k, v in {"env": env_name, "env_options": env_opts, "spec": spec.text, "seeds": seeds}.items():
            if old.get(k, {} if k == "env_options" else None) != v:  # tables written before env_options: {}
                raise ValueError(f"--resume: {path} has a different {k} ({old.get(k)!r} vs {v!r})")
        results = {a: r for a, r in old["results"].items() if a in algos}
        for a in list(results):
            stale = stale_fields(results[a], configs[a])
            if stale:  # run again under today's config rather than mix two configs in one row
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
        ordered = {a: with_iqm(results[a]) for a in algos if a in results}
        wall = wall_before + time.time() - t0  # this call's plus the resumed rows' own
        return {
            "env": env_name,
            "env_options": _jsonable(dict(env_options or {})),
            "env_config": _jsonable(constructor_options(env_name, env_options)),
            "spec": spec.text,
            "settings": _jsonable({**dict(plan or {}), "budget": budget, "eval_budget": eval_budget}),
            "seeds": seeds,
            # the rows' devices (a resumed row keeps its own), so a table re-rendered elsewhere names them
            "device": "; ".join(dict.fromkeys(r.get("device") or _device_name() for r in ordered.values()))
                      or _device_name(),
            "jax_version": jax.__version__,
            "wall_seconds": wall,
            "load_average_before": list(load_before),
            "load_average_after": list(os.getloadavg()),
            "results": ordered,
            "complete": all(a in results for a in algos),
            "interrupted": stopped_rows[0] if stopped_rows else None,  # the first stopped row, in table order
            "interrupted_rows": list(stopped_rows),  # every stopped row (more than one with rows_at_once)
            "ttest": ttest(ordered, eval_budget),
            "ttest_interactions": ttest_interactions(ordered),
            "ttest_continuation": ttest_continuation(ordered),
            "paper_rows": {k: list(v) for k, v in PAPER_ROWS.items()} if with_paper else {},
            "table_markdown": markdown_table(ordered, budget, with_paper=with_paper, table_wall=wall),
        }

    def write(summary: dict[str, Any], plot: bool) -> None:
        if run_dir is None:
            return
        if plot:
            preset = (plan or {}).get("preset", "")
            plot_curves(os.path.join(out, "curves.png"), summary["results"], budget,
                        title=f"{env_name}: {spec.text} ({len(seeds)} seeds{', ' + preset if preset else ''})")
        run_dir.write_outputs({"table.md": summary["table_markdown"] + "\n\n" + format_ttests(summary) + "\n"},
                              summary, summary_name="results.json")

    stopped_rows: list[dict[str, Any]] = []
    stop = StopRequest(deadline)
    root = checkpoint_root or (os.path.join(out, "checkpoints") if out else None)
    checkpointing = bool(root) and checkpoint_every > 0

    message = f"SIGTERM: the row stops after its current chunk{' and saves its state' if checkpointing else ''}"
    todo = [a for a in algos if a not in results]
    built: dict[str, Any] = {}
    ahead: dict[str, Background] = {}  # the next row's programs, compiling while this row runs

    def algo_of(a: str) -> Any:
        if a not in built:
            built[a] = make_algo(a, configs[a], env, env_params, spec)
        return built[a]

    def ckpt_dir_of(a: str) -> str | None:
        return os.path.join(root, a) if checkpointing else None

    def run_row(a: str, pre: Precompiled | None = None) -> dict[str, Any]:
        return run_algorithm(algo_of(a), seeds, env_name, eval_episodes, progress, compact_seeds,
                             checkpoint_dir=ckpt_dir_of(a),
                             checkpoint_every=checkpoint_every, resume=resume and checkpointing, stop=stop,
                             memory_check=memory_check, env_options=env_options, precompiled=pre)

    def stopped(a: str, e: RowInterrupted) -> None:
        stopped_rows.append({"algo": a, "interactions_mean": e.interactions_mean,
                             "checkpoint": ckpt_dir_of(a), "edges": e.edges})
        stopped_rows.sort(key=lambda r: algos.index(r["algo"]))
        if progress:
            print(f"stopped: {e}; rerun with --resume to continue it", file=sys.stderr, flush=True)

    def finished(a: str, row: dict[str, Any]) -> None:
        nonlocal wall_before
        results[a] = row
        wall_before += row.get("wall_seconds_before_resume", 0.0)  # the share of the calls that began it
        write(summarise(), plot=False)

    with sigterm_sets(stop, message):
        if rows_at_once == 1:
            for i, a in enumerate(todo):
                if progress:
                    print(f"== {a}", file=sys.stderr, flush=True)
                try:
                    pre = ahead.pop(a).result() if a in ahead else None
                    if background_compile and i + 1 < len(todo):
                        nxt = todo[i + 1]
                        ahead[nxt] = Background(precompile, algo_of(nxt), seeds, eval_episodes, env_name,
                                                env_options)
                    row = run_row(a, pre)
                except RowInterrupted as e:
                    stopped(a, e)
                    break
                finished(a, row)
        else:
            lock = threading.Lock()
            failures: list[BaseException] = []

            warm = _warm_pool(todo, configs, env_name, env_options, spec, seeds, eval_episodes, rows_at_once,
                              compile_processes, progress)

            def worker(a: str) -> None:
                ahead_s = warm.wait(a) if warm is not None else None  # its programs, compiled in a worker
                with lock:
                    if stopped_rows or failures:  # the table is stopping: leave this row to --resume
                        return
                    if progress:
                        note = f" (compiled ahead in {ahead_s:.0f} s)" if ahead_s is not None else ""
                        print(f"== {a}{note}", file=sys.stderr, flush=True)
                try:
                    row = run_row(a)
                    if ahead_s is not None:
                        row["compiled_ahead_seconds"] = ahead_s
                except RowInterrupted as e:
                    with lock:
                        stopped(a, e)
                    return
                except BaseException as e:  # noqa: BLE001 - raised below, once the other rows have saved
                    with lock:
                        failures.append(e)
                    stop.signalled = True  # the other running rows save and stop
                    return
                with lock:
                    finished(a, row)

            pool = ThreadPoolExecutor(min(rows_at_once, max(len(todo), 1)), thread_name_prefix="row")
            try:
                list(pool.map(worker, todo))
            except BaseException:  # Ctrl-C: every running row saves and stops after its chunk
                stop.signalled = True
                if warm is not None:
                    warm.close(cancel=True)
                pool.shutdown(wait=True, cancel_futures=True)
                write(summarise(), plot=False)
                raise
            pool.shutdown(wait=True)
            if warm is not None:
                warm.close()
            if failures:  # the other rows have saved: the table as it stands, then the error
                write(summarise(), plot=False)
                raise failures[0]
    summary = summarise()
    write(summary, plot=True)
    if run_dir is not None:
        run_dir.commit()
    return summary


def _warm_pool(todo: Sequence[str], configs: Mapping[str, Any], env_name: str,
               env_options: Mapping[str, Any] | None, spec: SpecGraph, seeds: list[int], eval_episodes: int,
               rows_at_once: int, compile_processes: int | None, progress: bool) -> prewarm.WarmPool | None:
    """Worker processes compiling ``todo``'s rows ahead (:mod:`lsts_jax.prewarm`), or None where that cannot
    help: fewer than two rows, ``compile_processes`` 0, or no XLA persistent cache to hand programs over."""
    n = compile_processes if compile_processes is not None else min(rows_at_once, len(todo), os.cpu_count() or 1)
    settings = prewarm.cache_settings()
    if len(todo) < 2 or n == 0 or settings is None:
        return None
    xla_dir, program_dir, min_seconds = settings
    env_opts, environment = _jsonable(dict(env_options or {})), prewarm.worker_environment()
    jobs = [prewarm.WarmJob(algo=a, config=configs[a], env_name=env_name, env_options=env_opts,
                            spec_text=spec.text, seeds=tuple(int(s) for s in seeds), eval_episodes=eval_episodes,
                            xla_cache_dir=xla_dir, program_cache_dir=program_dir, min_compile_seconds=min_seconds,
                            environment=environment)
            for a in todo]
    if progress:
        print(f"compiling {len(jobs)} rows ahead in {min(n, len(jobs))} worker processes", file=sys.stderr,
              flush=True)
    return prewarm.WarmPool(jobs, n)


def format_ttests(summary: dict[str, Any]) -> str:
    """The table's t-test lines (success, then interactions where there is that test), for table.md and the CLI."""
    tests = [summary["ttest"]] + [summary[k] for k in ("ttest_interactions", "ttest_continuation") if summary.get(k)]
    return "\n".join(format_ttest(t) for t in tests)


def format_ttest(t: dict[str, Any] | None) -> str:
    """One line describing a t-test result of :func:`ttest` / :func:`ttest_interactions` (or why there is none)."""
    if t is None:
        return "t-test: needs lsts and at least one baseline"
    on_interactions = t.get("field") in ("interactions", "interactions_to_converge")
    fmt = "{:.3g}" if on_interactions else "{:.3f}"
    ours = PAPER_ROWS.get(t.get("ours", "lsts"), ("LSTS",))[0]
    base = PAPER_ROWS.get(t["baseline"], (t["baseline"],))[0] if t["baseline"] in LSTS_FAMILY else t["baseline"]
    means = f"{ours} {fmt.format(t['lsts_mean'])} vs {base} {fmt.format(t['baseline_mean'])}"
    at = (f"at {t['eval_budget']:.3g} interactions (earlier converged runs trained on)" if t.get("eval_budget")
          else "at the budget")
    what = ("interactions to converge (a seed that did not converge counts its budget)" if on_interactions
            else f"success over eval episodes {at}")
    if not np.isfinite(t["p"]):
        return (f"t-test on {what}: undefined, {means} "
                "with no spread within either sample (in each, every seed scored the same)")
    verdict = "significant" if t["significant_95"] else "not significant"
    return f"t-test (unpaired, {what}): {means}: t = {t['t']:.3f}, p = {t['p']:.3g} ({verdict} at 95 %)"
