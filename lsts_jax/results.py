"""Host-side results of a run: per-seed summaries, summary.json, curves.csv and curves.png.

Everything here runs after the jitted program, on numpy copies of the final state.
"""

from __future__ import annotations

import csv
import json
import os
from typing import Any

import numpy as np

from lsts_jax import teacher as teacher_lib
from lsts_jax.spec import SpecGraph


def edge_label(spec: SpecGraph, e: int) -> str:
    """``q<src>->q<dst> <literals>`` label of edge ``e`` (curves.csv and plot titles)."""
    s, d, props = spec.edges[e]
    lits = sorted(props) + [f"!{a}" for a in sorted(spec.edge_neg[e])]
    return f"q{s}->q{d} {'&'.join(lits)}"


def seed_summary(spec: SpecGraph, seed: int, state: Any, ev: Any, index: int) -> dict[str, Any]:
    """One entry of summary.json's ``seeds`` list from the batched final state and eval result."""
    status = np.asarray(state.teacher.status[index])
    path = [int(e) for e in np.asarray(ev.path[index]) if e >= 0]
    converged = bool(state.teacher.done[index])
    return {
        "seed": int(seed),
        "converged": converged,
        "interactions": int(state.interactions[index]),
        "converged_at": int(state.converged_at[index]) if converged else None,
        "rollin_interactions": int(state.rollin_interactions[index]),
        "success_rate": float(ev.success_rate[index]),
        "eval_episodes": int(ev.episodes[index]),
        "path": ["&".join(sorted(spec.edges[e][2])) for e in path] if converged else [],
        "path_edges": path if converged else [],
        "learned_edges": [int(e) for e in np.flatnonzero(status == teacher_lib.LEARNED)],
        "discarded_edges": [int(e) for e in np.flatnonzero(status == teacher_lib.DISCARDED)],
        "edge_interactions": [int(x) for x in np.asarray(state.edge_interactions[index])],
        "edge_episodes": [int(x) for x in np.asarray(state.edge_episodes[index])],
        "teacher_steps": int(state.teacher_steps[index]),
        "nan": bool(state.nan[index]),
    }


def aggregate(seeds: list[dict[str, Any]]) -> dict[str, Any]:
    """Means, standard deviations and the converged fraction over seeds."""
    inter = np.array([s["interactions"] for s in seeds], float)
    succ = np.array([s["success_rate"] for s in seeds], float)
    greedy = np.array([s.get("success_rate_greedy", np.nan) for s in seeds], float)
    conv = np.array([s["converged"] for s in seeds], bool)
    conv_inter = inter[conv]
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
    """Write summary.json atomically (temporary file, then rename)."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=2)
    os.replace(tmp, path)


def write_curves_csv(path: str, spec: SpecGraph, seeds: list[int], log: Any) -> None:
    """Long format: one row per (seed, teacher step, edge) with that edge's windowed success rate."""
    length = np.asarray(log.length)
    with open(path, "w", newline="") as f:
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


def plot_curves(path: str, spec: SpecGraph, seeds: list[int], log: Any, title: str = "") -> None:
    """Per-edge windowed success vs interactions, one panel per edge, one line per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    E = spec.num_edges
    cols = min(E, 3)
    rows = (E + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False, sharey=True)
    length = np.asarray(log.length)
    for e in range(E):
        ax = axes[e // cols][e % cols]
        for i, seed in enumerate(seeds):
            n = int(length[i])
            x = np.asarray(log.interactions[i, :n])
            y = np.asarray(log.success[i, :n, e])
            st = np.asarray(log.status[i, :n, e])
            ax.plot(x, y, lw=1.2, label=f"seed {seed}")
            gone = np.flatnonzero(st == teacher_lib.DISCARDED)
            if gone.size:
                ax.axvline(x[gone[0]], color="grey", ls=":", lw=0.8)
        ax.set_title(edge_label(spec, e), fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("interactions")
        ax.grid(alpha=0.3)
    for k in range(E, rows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].set_ylabel("success (last window)")
    if len(seeds) <= 10:
        axes[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
