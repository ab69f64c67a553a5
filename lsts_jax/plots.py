"""Matplotlib figures of a specification and of a run (host side; each function returns a Figure).

``draw_spec`` draws the spec's DAG (networkx layout by topological layers), ``edge_curves`` the per-edge
windowed success over interactions with the teacher's learned / discarded decisions marked, and
``teacher_choices`` which edge the teacher sampled at each teacher step. ``log`` arguments are the
``CurveLog`` of a run state with a leading seed axis, e.g. ``train(..., return_state=True)[1].log``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import networkx as nx
import numpy as np

from lsts_jax import teacher as teacher_lib
from lsts_jax.spec import SpecGraph

__all__ = ["draw_spec", "edge_curves", "edge_text", "teacher_choices"]


def edge_text(spec: SpecGraph, e: int) -> str:
    """Short label of edge ``e``: its literals, e.g. ``Key1`` or ``Fire&!Lava``."""
    _, _, props = spec.edges[e]
    return "&".join(sorted(props) + [f"!{a}" for a in sorted(spec.edge_neg[e])]) or "true"


def _figure(figsize: tuple[float, float], ax: Any = None):
    import matplotlib.pyplot as plt

    if ax is not None:
        return ax.figure, ax
    fig, ax = plt.subplots(figsize=figsize)
    return fig, ax


_STATUS_STYLE = {  # teacher status -> (colour, line style, legend text)
    teacher_lib.INACTIVE: ("#bbbbbb", "solid", "inactive"),
    teacher_lib.ACTIVE: ("#3182bd", "solid", "active"),
    teacher_lib.LEARNED: ("#31a354", "solid", "learned"),
    teacher_lib.DISCARDED: ("#de2d26", "dashed", "discarded"),
}


def draw_spec(spec: SpecGraph, ax: Any = None, title: str | None = None, status: Sequence[int] | None = None):
    """The spec's DAG: q0 left, accepting nodes green, each edge labelled with its literals and id.

    ``status`` (one teacher status per edge, e.g. ``state.teacher.status[seed]``) colours the edges: active
    blue, learned green, discarded red dashed, inactive grey. Parallel edges of a minimised DAG (e.g.
    q1 -c-> q3 and q1 -d-> q3) are drawn as one arrow with one label line per edge.
    """
    g = nx.DiGraph(spec.to_networkx())  # a MultiDiGraph (parallel edges) collapses to one arrow per pair
    for layer, nodes in enumerate(nx.topological_generations(g)):
        for n in nodes:
            g.nodes[n]["layer"] = layer
    pos = nx.multipartite_layout(g, subset_key="layer")
    fig, ax = _figure((1.6 + 1.5 * (1 + max(d["layer"] for _, d in g.nodes(data=True))), 3.2), ax)
    colours = ["#9ecae1" if g.nodes[n]["initial"] else "#a1d99b" if g.nodes[n]["accepting"] else "#f0f0f0"
               for n in g.nodes]
    nx.draw_networkx_nodes(g, pos, ax=ax, node_color=colours, edgecolors="black", node_size=700)
    nx.draw_networkx_labels(g, pos, ax=ax, labels={n: f"q{n}" for n in g.nodes}, font_size=9)
    edgelist = [(s, d) for s, d, _ in spec.edges]
    if status is None:
        nx.draw_networkx_edges(g, pos, ax=ax, edgelist=edgelist, arrowsize=16, node_size=700)
    else:
        st = [int(v) for v in np.asarray(status)]
        if len(st) != spec.num_edges:
            raise ValueError(f"status needs one entry per edge ({spec.num_edges}), got {len(st)}")
        styles = [_STATUS_STYLE[v] for v in st]
        nx.draw_networkx_edges(g, pos, ax=ax, edgelist=edgelist, arrowsize=16, node_size=700, width=2.0,
                               edge_color=[c for c, _, _ in styles], style=[ls for _, ls, _ in styles])
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color=c, ls=ls, lw=2, label=name) for k, (c, ls, name) in _STATUS_STYLE.items()
                   if k in st]
        ax.legend(handles=handles, fontsize=7, loc="lower right", frameon=False)
    labels: dict[tuple[int, int], str] = {}
    for e, (s, d, _) in enumerate(spec.edges):
        line = f"e{e}: {edge_text(spec, e)}"
        labels[(s, d)] = f"{labels[(s, d)]}\n{line}" if (s, d) in labels else line
    nx.draw_networkx_edge_labels(g, pos, ax=ax, edge_labels=labels, font_size=8)
    ax.set_title(spec.text if title is None else title, fontsize=9)
    ax.axis("off")
    fig.tight_layout()
    return fig


def edge_curves(spec: SpecGraph, log: Any, seeds: Sequence[int], title: str = ""):
    """One panel per edge: windowed success vs interactions per seed; o = learned, x = discarded there."""
    import matplotlib.pyplot as plt

    E = spec.num_edges
    cols = min(E, 3)
    rows = (E + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.6 * rows), squeeze=False, sharey=True)
    length = np.asarray(log.length)
    for e in range(E):
        ax = axes[e // cols][e % cols]
        for i, seed in enumerate(seeds):
            n = int(length[i])
            x = np.asarray(log.interactions[i, :n])
            y = np.asarray(log.success[i, :n, e])
            st = np.asarray(log.status[i, :n, e])
            line = ax.plot(x, y, lw=1.2, label=f"seed {seed}")[0]
            for code, marker in ((teacher_lib.LEARNED, "o"), (teacher_lib.DISCARDED, "x")):
                hit = np.flatnonzero(st == code)
                if hit.size:
                    ax.plot(x[hit[0]], y[hit[0]], marker, color=line.get_color(), ms=8, mew=2)
        s, d, _ = spec.edges[e]
        ax.set_title(f"e{e} q{s}->q{d}: {edge_text(spec, e)}", fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("interactions")
        ax.grid(alpha=0.3)
    for k in range(E, rows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].set_ylabel("success (last window)")
    if len(seeds) <= 10:
        axes[0][0].legend(fontsize=7)
    fig.suptitle(title or "per-edge learning curves (o learned, x discarded)", fontsize=10)
    fig.tight_layout()
    return fig


def teacher_choices(spec: SpecGraph, log: Any, seeds: Sequence[int], title: str = ""):
    """The edge the teacher sampled at each teacher step, over interactions, one marker row per seed."""
    import matplotlib.pyplot as plt

    E = spec.num_edges
    fig, ax = plt.subplots(figsize=(7.5, 0.9 + 0.45 * E))
    length = np.asarray(log.length)
    k = len(seeds)
    for i, seed in enumerate(seeds):
        n = int(length[i])
        x = np.asarray(log.interactions[i, :n])
        y = np.asarray(log.edge[i, :n]) + (i - (k - 1) / 2) * 0.12
        ax.plot(x, y, ".", ms=5, label=f"seed {seed}")
    ax.set_yticks(range(E), [f"e{e}: {edge_text(spec, e)}" for e in range(E)], fontsize=8)
    ax.set_ylim(-0.6, E - 0.4)
    ax.set_xlabel("interactions")
    ax.grid(alpha=0.3)
    if k <= 10:
        ax.legend(fontsize=7, loc="upper right")
    ax.set_title(title or "teacher choices: the sampled edge of each teacher step", fontsize=10)
    fig.tight_layout()
    return fig
