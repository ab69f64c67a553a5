"""Host-side results of a run: per-seed summaries, summary.json, curves.csv and curves.png.

Everything here runs after the jitted program, on numpy copies of the final state.
"""

from __future__ import annotations

import csv
import io
from typing import Any

import jax
import numpy as np

from lsts_jax import cohorts as cohorts_lib
from lsts_jax import teacher as teacher_lib
from lsts_jax.rundir import atomic_write_bytes, atomic_write_json, atomic_write_text
from lsts_jax.spec import SpecGraph

#: ``cohorts.window_rate`` as one program (the summary reads it per seed; op by op it compiles a dozen tiny
#: programs, about a second of a cold run's end).
_window_rate = jax.jit(cohorts_lib.window_rate, static_argnums=1)


def edge_label(spec: SpecGraph, e: int) -> str:
    """``q<src>->q<dst> <literals>`` label of edge ``e`` (curves.csv and plot titles)."""
    s, d, props = spec.edges[e]
    lits = sorted(props) + [f"!{a}" for a in sorted(spec.edge_neg[e])]
    return f"q{s}->q{d} {'&'.join(lits)}"


def seed_summary(spec: SpecGraph, seed: int, state: Any, ev: Any, index: int) -> dict[str, Any]:
    """One entry of summary.json's ``seeds`` list from the batched final state and eval result."""
    converged = bool(state.teacher.done[index])
    out = {
        "seed": int(seed),
        "converged": converged,
        "interactions": int(state.interactions[index]),
        "converged_at": int(state.converged_at[index]) if converged else None,
        "rollin_interactions": int(state.rollin_interactions[index]),
        "success_rate": float(ev.success_rate[index]),
        "eval_episodes": int(ev.episodes[index]),
        **route_fields(spec, state, index, ev),
        "teacher_steps": int(state.teacher_steps[index]),
        "nan": bool(state.nan[index]),
    }
    return out | edge_counters(state, index)


def route_fields(spec: SpecGraph, state: Any, index: int, ev: Any = None) -> dict[str, Any]:
    """Which route a seed learned: ``path`` (the learned path's labels; [] before convergence) and
    ``path_edges`` (its edge ids) where ``ev`` has a path, ``learned_edges`` and ``discarded_edges`` (the
    teacher's final statuses). Empty for states without a teacher (the full-task baselines). Shared by
    summary.json and the table's rows, so a table says per seed which alternative route was discarded."""
    teacher = getattr(state, "teacher", None)
    if teacher is None or not hasattr(teacher, "status"):
        return {}
    status = np.asarray(teacher.status[index])
    out: dict[str, Any] = {}
    if ev is not None and hasattr(ev, "path"):
        converged = bool(np.asarray(teacher.done[index]))
        path = [int(e) for e in np.asarray(ev.path[index]) if e >= 0] if converged else []
        out["path"] = ["&".join(sorted(spec.edges[e][2])) for e in path]
        out["path_edges"] = path
    out["learned_edges"] = [int(e) for e in np.flatnonzero(status == teacher_lib.LEARNED)]
    out["discarded_edges"] = [int(e) for e in np.flatnonzero(status == teacher_lib.DISCARDED)]
    return out


def outcome_counts(counts: Any) -> list[dict[str, int]]:
    """Per edge, a DDPG + HER run's episode counts ([E, 4], ``lsts_her.OUTCOMES``' columns) by outcome name."""
    from lsts_jax.curricula.lsts_her import OUTCOMES

    return [dict(zip(OUTCOMES, map(int, row), strict=True)) for row in np.asarray(counts)]


def edge_counters(state: Any, index: int) -> dict[str, Any]:
    """The per-seed counters a state has of these: ``rollin_interactions``, ``edge_interactions`` (learning
    steps per edge), ``edge_episodes`` and, with DDPG + HER edges, ``edge_outcomes`` (the teacher's / the
    convergence test's episodes of each edge by outcome). Shared by the LSTS summaries and DiRL's."""
    out: dict[str, Any] = {}
    if hasattr(state, "rollin_interactions"):
        out["rollin_interactions"] = int(state.rollin_interactions[index])
    for name in ("edge_interactions", "edge_episodes"):
        if hasattr(state, name):
            out[name] = [int(x) for x in np.asarray(getattr(state, name)[index])]
    outcomes = getattr(state, "edge_outcomes", None)
    if outcomes is not None:
        out["edge_outcomes"] = outcome_counts(outcomes[index])
    tests = edge_tests(state, index)
    if tests is not None:
        out["edge_tests"] = tests
    return out


def _seed_cohorts(c: Any, index: int) -> Any:
    """Seed ``index``'s cohorts as numpy, or None where there are none or they are the one-bucket stand-in of
    a run that does not read them."""
    if c is None or np.asarray(c.n).shape[-1] <= 1:
        return None
    return jax.tree.map(lambda x: np.asarray(x)[index], c)


def _seed_window(one: Any, window: int, since: Any) -> tuple[np.ndarray, np.ndarray]:
    """(rate, episodes) per edge of one seed's cohorts over its test window (``cohorts.window_rate``)."""
    rate, n = _window_rate(one, int(window), since)
    return np.asarray(rate), np.asarray(n)


def edge_tests(state: Any, index: int) -> list[dict[str, Any]] | None:
    """Per edge, what its convergence test saw at the end of the run, so a seed that never converges says
    why: ``status``, the teacher ring's success over its last episodes (``ring_rate`` of ``ring_count``
    recorded ever, in completion order) and, with start-ordered windows, the window the test reads
    (``start_rate`` over ``start_count`` episodes of complete start buckets) and ``open_buckets``, how many
    iterations back the edge's oldest still-running episode started (0: none running); under
    ``confirm_learned`` the window is the one the test reads (from the edge's ``since`` bucket), ``held``
    says the edge is held now and ``holds`` how often it was (every hold but a learned edge's last was
    released); under ``sampled_test`` ``sampled_rate`` over ``sampled_count`` is the sampling envs' window,
    the second test. None for states without a teacher."""
    teacher = getattr(state, "teacher", None)
    if teacher is None or not hasattr(teacher, "hist"):
        return None
    hist = np.asarray(teacher.hist[index])
    count = np.asarray(teacher.hist_count[index])
    status = np.asarray(teacher.status[index])
    h = hist.shape[1]
    since = getattr(state, "since", None)
    since = None if since is None else np.asarray(since)[index]
    one = _seed_cohorts(getattr(state, "cohorts", None), index)
    start = None
    if one is not None:
        rate, n = _seed_window(one, h, since)
        it = int(np.asarray(state.iteration[index])) if hasattr(state, "iteration") else None
        start = rate, n, np.asarray(one.oldest), it
    sampled_one = _seed_cohorts(getattr(state, "sampled_cohorts", None), index)
    sampled = None if sampled_one is None else _seed_window(sampled_one, h, None)
    holds = getattr(state, "holds", None)
    if holds is not None:
        held, holds = np.asarray(state.held)[index], np.asarray(holds)[index]
    rows = []
    for e in range(hist.shape[0]):
        k = int(min(count[e], h))
        idx = (count[e] - 1 - np.arange(k)) % h
        row = {"status": teacher_lib.STATUS_NAMES.get(int(status[e]), str(int(status[e]))),
               "ring_rate": round(float(hist[e, idx].mean()), 4) if k else None, "ring_count": int(count[e])}
        if start is not None:
            rate, n, oldest, it = start
            row["start_rate"] = round(float(rate[e]), 4) if n[e] else None
            row["start_count"] = int(n[e])
            running = int(oldest[e]) != int(cohorts_lib.NO_RUNNING) and it is not None
            row["open_buckets"] = it - int(oldest[e]) if running else 0
        if sampled is not None:
            row["sampled_rate"] = round(float(sampled[0][e]), 4) if sampled[1][e] else None
            row["sampled_count"] = int(sampled[1][e])
        if holds is not None:
            row["held"], row["holds"] = bool(held[e]), int(holds[e])
        rows.append(row)
    return rows


def aggregate(seeds: list[dict[str, Any]]) -> dict[str, Any]:
    """Means, standard deviations and the converged fraction over seeds."""
    inter = np.array([s["interactions"] for s in seeds], float)
    succ = np.array([s["success_rate"] for s in seeds], float)
    greedy = np.array([s.get("success_rate_greedy", np.nan) for s in seeds], float)
    conv = np.array([s["converged"] for s in seeds], bool)
    # interactions when the spec was learned (a run with ``train_until`` spends more: ``interactions``)
    conv_inter = np.array([s["converged_at"] for s in seeds if s["converged"]], float)
    return {
        "num_seeds": len(seeds),
        "converged_fraction": float(conv.mean()) if len(seeds) else 0.0,
        "interactions_mean": float(inter.mean()) if len(seeds) else None,
        "interactions_std": float(inter.std()) if len(seeds) else None,
        "interactions_median": float(np.median(inter)) if len(seeds) else None,
        "converged_interactions_median": float(np.median(conv_inter)) if conv_inter.size else None,
        "success_mean": float(succ.mean()) if len(seeds) else None,
        "success_std": float(succ.std()) if len(seeds) else None,
        "success_greedy_mean": float(greedy.mean()) if len(seeds) else None,
    }


def write_summary(path: str, summary: dict[str, Any]) -> None:
    """Write summary.json atomically (temporary file, fsync, rename: :func:`lsts_jax.rundir.atomic_open`)."""
    atomic_write_json(path, summary)


def write_curves_csv(path: str, spec: SpecGraph, seeds: list[int], log: Any) -> None:
    """Write :func:`curves_csv_text` to ``path`` atomically."""
    atomic_write_text(path, curves_csv_text(spec, seeds, log))


def curves_csv_text(spec: SpecGraph, seeds: list[int], log: Any) -> str:
    """curves.csv, long format: one row per (seed, teacher step, edge) with that edge's windowed success."""
    length = np.asarray(log.length)
    with io.StringIO(newline="") as f:
        w = csv.writer(f)
        w.writerow(["seed", "teacher_step", "interactions", "sampled_edge", "edge", "edge_label",
                    "success_rate", "status"])
        for i, seed in enumerate(seeds):
            for t in range(int(length[i])):
                for e in range(spec.num_edges):
                    w.writerow([
                        seed, t, int(log.interactions[i, t]), int(log.edge[i, t]), e, edge_label(spec, e),
                        f"{float(log.success[i, t, e]):.4f}", int(log.status[i, t, e]),
                    ])
        return f.getvalue()


def plot_curves(path: str, spec: SpecGraph, seeds: list[int], log: Any, title: str = "") -> None:
    """Write :func:`curves_png_bytes` to ``path`` atomically."""
    atomic_write_bytes(path, curves_png_bytes(spec, seeds, log, title))


def figure_png_bytes(fig: Any) -> bytes:
    """A matplotlib figure as PNG bytes (closed afterwards), for an atomic write."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=110)
    finally:
        plt.close(fig)
    return buf.getvalue()


def curves_png_bytes(spec: SpecGraph, seeds: list[int], log: Any, title: str = "") -> bytes:
    """``plots.edge_curves`` (per-edge windowed success, one line per seed) as PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    from lsts_jax.plots import edge_curves

    return figure_png_bytes(edge_curves(spec, log, seeds, title=title))
