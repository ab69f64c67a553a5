"""Session 19: print a DiRL row's checkpointed state (window success per edge, stuck flags, interactions).

Usage: python bench/cpu_session19/dirl_diag.py OUT_DIR SEEDS, e.g. bench/cpu_session19/table_dirl_rb_s0-4 0:5;
the row must have run with --set ppo.rollback_kl=0.3 (its config rebuilds the state to restore into).
"""
import sys

import jax
import jax.numpy as jnp
import numpy as np

from envs_jax.registry import make
from lsts_jax import experiment
from lsts_jax.checkpoint import RunCheckpointer
from lsts_jax.cli import build_parser, table_plan
from lsts_jax.spec import parse_spec

out, seeds_arg = sys.argv[1], sys.argv[2]
ARGS = (f"table --env doorkey --preset quick --seeds {seeds_arg} --full-task-envs 512 --algos dirl "
        "--dirl-envs 128 --set ppo.rollback_kl=0.3").split()
_, seeds, settings = table_plan(build_parser().parse_args(ARGS))
env, params = make("doorkey")
spec = parse_spec(env.default_spec)
run, _ = experiment.build("dirl", settings, env, params, spec)
state = jax.jit(jax.vmap(run._init))(jnp.stack([jax.random.PRNGKey(s) for s in seeds]))
state, _ = RunCheckpointer(f"{out}/checkpoints/dirl").restore(state)
print("seeds", seeds)
print("window success per edge", np.asarray(state.teacher.hist.mean(-1)).round(2).tolist())
print("stuck", np.asarray(state.stuck).tolist(), "done", np.asarray(state.teacher.done).tolist(),
      "conv_at", np.asarray(state.converged_at).tolist())
print("interactions", np.asarray(state.interactions).tolist())
print("edge_interactions", np.asarray(state.edge_interactions).tolist())
for s in range(len(seeds)):
    p = jax.tree.map(lambda x, s=s: x[s], state.learner.params)
    o = state.envs.obs[s][:16]
    out = []
    for e in range(2):
        logits, _ = run.learner.apply(p, o, jnp.full(o.shape[0], e, jnp.int32))
        pr = jax.nn.softmax(logits)
        ent = float(-(pr * jnp.log(pr + 1e-12)).sum(-1).mean())
        out.append((round(ent, 3), np.asarray(pr[0]).round(2).tolist()))
    print(seeds[s], out)
