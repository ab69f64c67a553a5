"""Print the DiRL row's saved state (session 17): per-seed edge windows, action probabilities at S0, stop flags.

Reads the row checkpoint that `lsts table ... --out bench/cpu_session17/table` keeps under
`checkpoints/dirl`; the output of session 17 is `dirl_state_at_stop.txt` beside this file.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._dirl import build_dirl, restore_row  # noqa: E402
from envs_jax.registry import make  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402


def main() -> None:
    seeds = list(range(10))
    spec = parse_spec(make("doorkey")[0].default_spec)
    run, _ = build_dirl([], dirl_envs=128)
    state = restore_row(run, seeds, "bench/cpu_session17/table/checkpoints/dirl")
    print("edges", spec.edges)
    print("per seed: windowed success per edge, then (entropy, action probabilities) at S0 for edges 0-2")
    for s in range(len(seeds)):
        p = jax.tree.map(lambda x, s=s: x[s], state.learner.params)
        o = state.envs.obs[s][:16]
        out = []
        for e in range(spec.num_edges):
            logits, _ = run.learner.apply(p, o, jnp.full(o.shape[0], e, jnp.int32))
            pr = jax.nn.softmax(logits)
            ent = float(-(pr * jnp.log(pr + 1e-12)).sum(-1).mean())
            out.append((round(ent, 3), np.asarray(pr[0]).round(2).tolist()))
        print(s, np.asarray(state.teacher.hist[s].mean(-1)).round(2).tolist(), out[:3])
    print("stuck", np.asarray(state.stuck).tolist(), "done", np.asarray(state.teacher.done).tolist(),
          "conv_at", np.asarray(state.converged_at).tolist())
    print("interactions", np.asarray(state.interactions).tolist())
    print("edge_interactions", np.asarray(state.edge_interactions).tolist())
    print("dist", np.asarray(state.dist).round(2).tolist())


if __name__ == "__main__":
    main()
