"""How often does an untrained policy succeed on each Search-and-Rescue edge within one edge episode?

For every edge (q, p) of the env's default spec DAG, ``--episodes`` episodes of uniformly random actions
start in q's hand-built start (``reset_to_props``, the propositions seen on the way to q) and run for at
most ``--horizons`` steps under the edge-task semantics LSTS trains with (``lsts_jax.tasks.step_outcome``:
success when p holds, failure in lava or on another out-edge of q, the reach-avoid test). The fraction that
succeeds is the chance that PPO sees a first sparse reward on that edge before it has learned anything.

Usage: ``python bench/sr_explore.py [--episodes 16384] [--horizons 100 200] [--layout compact] [--json PATH]``.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import networkx as nx  # noqa: E402

from bench._common import dump_rows, random_policy_args  # noqa: E402
from envs_jax.gridworld.search_rescue import LAYOUTS, SearchRescue  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402
from lsts_jax.tasks import step_outcome  # noqa: E402

POLICIES = {"uniform": (1 / 8,) * 8}


def node_seen(graph) -> dict[int, tuple[str, ...]]:
    """Propositions seen on the way from q0 to each node (the DAG's nodes are reached by one prefix each)."""
    g = graph.to_networkx()
    seen = {0: ()}
    for n in nx.topological_sort(g):
        for _, dst, data in g.out_edges(n, data=True):
            seen.setdefault(dst, seen[n] + tuple(sorted(data["props"])))
    return seen


def edge_success_fn(env: SearchRescue, graph, episodes: int, horizon: int, probs):
    """A jitted ``(key, edge, seen) -> (success, failure)``: shares of random-action episodes from the start of
    the node reached after ``seen`` (bool[P]) that satisfy ``edge`` within ``horizon`` steps, and that fail it
    first (lava, or another out-edge of the node); one compile serves every edge."""
    arrays = graph.arrays_for(env.propositions)  # laid out in the env's label order
    params = env.default_params
    p = jnp.asarray(probs, jnp.float32)

    @jax.jit
    def run(key: jax.Array, edge: jax.Array, seen: jax.Array) -> tuple[jax.Array, jax.Array]:
        outcome = jax.vmap(lambda lab: step_outcome(arrays, None, edge, lab))
        k0, k1 = jax.random.split(key)
        _, state = jax.vmap(env.reset_to_props, in_axes=(0, None, None))(jax.random.split(k0, episodes), params, seen)

        def body(carry, k):
            state, ok, bad, alive = carry
            ka, ks = jax.random.split(k)
            action = jax.random.choice(ka, p.shape[0], (episodes,), p=p)
            _, nxt, _, term, _ = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))(
                jax.random.split(ks, episodes), state, action, params)
            succ, fail = outcome(jax.vmap(env.labels, in_axes=(0, None))(nxt, params))
            fail = fail | (term & ~succ)
            ok = ok | (succ & alive)
            bad = bad | (fail & alive)
            return (nxt, ok, bad, alive & ~succ & ~fail), None

        none = jnp.zeros(episodes, bool)
        init = (state, none, none, jnp.ones(episodes, bool))
        (_, ok, bad, _), _ = jax.lax.scan(body, init, jax.random.split(k1, horizon))
        return ok.mean(), bad.mean()

    return run


def main(argv: list[str] | None = None) -> list[dict]:
    argv = list(sys.argv[1:] if argv is None else argv)
    layout = "compact"
    if "--layout" in argv:
        i = argv.index("--layout")
        layout = argv[i + 1]
        del argv[i:i + 2]
    if layout not in LAYOUTS:
        raise SystemExit(f"--layout must be one of {sorted(LAYOUTS)}, got {layout!r}")
    args, names = random_policy_args(__doc__, POLICIES, 16384, [100, 200], argv)
    env = SearchRescue(layout=layout)
    graph = parse_spec(env.default_spec)
    seen = node_seen(graph)
    rows = []
    print(f"layout {layout}\n| edge | horizon | random success | failure first (lava, other edge) |")
    print("|---|---:|---:|---:|")
    for name in names:
        for h in args.horizons:
            run = edge_success_fn(env, graph, args.episodes, h, POLICIES[name])
            for e, (src, dst, props) in enumerate(graph.edges):
                label = f"e{e} q{src} -{'&'.join(sorted(props))}-> q{dst}"
                seen_e = jnp.asarray([q in seen[src] for q in env.propositions])
                rate, fail = (float(x) for x in run(jax.random.key(e), jnp.int32(e), seen_e))
                rows.append({"policy": name, "layout": layout, "edge": e, "label": label, "horizon": h,
                             "success": rate, "failure": fail})
                print(f"| {label} | {h} | {100 * rate:.2f} % | {100 * fail:.2f} % |", flush=True)
    dump_rows(args.json, "sr_explore", rows)
    return rows


if __name__ == "__main__":
    main()
