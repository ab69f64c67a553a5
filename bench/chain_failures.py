"""Where does LSTS's composed policy fail on Door-Key? (Why its success stops near 0.95.)

Trains LSTS (``lsts train``'s quick preset, optionally with ``--set`` overrides) for the given seeds, then
runs ``--episodes`` evaluation episodes of each seed's learned policy chain from S0 (sampled policy, as
the table's success column) with :func:`lsts_jax.evaluate.chain_episode`, and sorts every failed episode
by the edge that was acting when it ended and by how it ended: in lava (the ``ensuring !Lava`` guard) or
out of time (the edge used its whole ``task.edge_budget``).

Usage: ``python bench/chain_failures.py --seeds 8 [--episodes 1000] [--set teacher.threshold=0.95]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from envs_jax import make  # noqa: E402
from lsts_jax import teacher as teacher_lib  # noqa: E402
from lsts_jax.config import apply_overrides, preset  # noqa: E402
from lsts_jax.curricula.lsts import make_run  # noqa: E402
from lsts_jax.evaluate import chain_episode  # noqa: E402
from lsts_jax.results import edge_label  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402
from lsts_jax.train import train  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="8", help="comma-separated seeds")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    cfg = apply_overrides(preset("quick"), dict(kv.split("=", 1) for kv in args.set))
    t0 = time.time()
    summary, state = train(env, params, "doorkey", spec, cfg, seeds=seeds, progress=False, return_state=True,
                           checkpoint=False)
    print(f"trained {seeds} in {time.time() - t0:.0f} s ({', '.join(args.set) or 'preset quick'})")
    run = make_run(cfg, env, params, spec)
    arrays = spec.arrays_for(env.propositions)
    lava = env.propositions.index("Lava")

    def one(p, t, key):
        ep = chain_episode(env, params, arrays, cfg.task, run.learner, p, t, key)
        last = jnp.maximum(ep.length - 1, 0)
        final_state = jax.tree.map(lambda x: x[last], ep.states)
        in_lava = env.labels(final_state, params)[lava]
        edge = ep.edge[last]
        steps_on_edge = jnp.sum((ep.edge == edge) & (jnp.arange(ep.edge.shape[0]) <= last))
        return ep.accepted, edge, in_lava, steps_on_edge

    classify = jax.jit(jax.vmap(one, in_axes=(None, None, 0)))  # one compile for every seed
    for i, seed in enumerate(seeds):
        p, t = jax.tree.map(lambda x, i=i: x[i], (state.learner.params, state.teacher))
        learned = np.asarray(teacher_lib.learned_path(jax.tree.map(jnp.asarray, t), arrays))
        path = " -> ".join(edge_label(spec, int(e)) for e in learned if e >= 0)
        keys = jax.random.split(jax.random.PRNGKey(10_000 + seed), args.episodes)
        acc, edge, in_lava, steps = (np.asarray(x) for x in classify(p, t, keys))
        s = summary["seeds"][i]
        print(f"\nseed {seed}: converged {s['converged']} at {s['interactions']:,} interactions, table success "
              f"{s['success_rate']:.2f}; path {path}; {args.episodes} more episodes: success {acc.mean():.3f}")
        fail = ~acc
        print("| edge acting at the end | failed episodes | in lava | out of time | other |")
        print("|---|---:|---:|---:|---:|")
        for e in sorted(set(edge[fail].tolist())):
            m = fail & (edge == e)
            timeout = m & ~in_lava & (steps >= cfg.task.edge_budget)
            print(f"| {e} {edge_label(spec, int(e))} | {m.sum()} | {(m & in_lava).sum()} | {timeout.sum()} | "
                  f"{(m & ~in_lava & ~timeout).sum()} |")


if __name__ == "__main__":
    main()
