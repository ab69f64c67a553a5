"""Print the DiRL row's saved state (session 17): per-seed edge windows, action probabilities at S0, stop flags.

Reads the row checkpoint that `lsts table ... --out bench/cpu_session17/table` keeps under
`checkpoints/dirl`; the output of session 17 is `dirl_state_at_stop.txt` beside this file.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs_jax.registry import make
from lsts_jax import experiment
from lsts_jax.checkpoint import RunCheckpointer
from lsts_jax.cli import build_parser, table_plan
from lsts_jax.spec import parse_spec

ARGS = ("table --env doorkey --preset quick --seeds 10 --full-task-envs 512 --algos dirl "
        "--dirl-envs 128").split()


def main() -> None:
    _, seeds, settings = table_plan(build_parser().parse_args(ARGS))
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    run, _ = experiment.build("dirl", settings, env, params, spec)
    state = jax.jit(jax.vmap(run._init))(jnp.stack([jax.random.PRNGKey(s) for s in seeds]))
    state, _ = RunCheckpointer("bench/cpu_session17/table/checkpoints/dirl").restore(state)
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
