"""Session 19: print a DiRL row's checkpointed state (window success per edge, stuck flags, interactions).

Usage: python bench/cpu_session19/dirl_diag.py OUT_DIR SEEDS, e.g. bench/cpu_session19/table_dirl_rb_s0-4 0:5;
the row must have run with --set ppo.rollback_kl=0.3 (its config rebuilds the state to restore into).
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._dirl import build_dirl, restore_row  # noqa: E402
from lsts_jax.cli import _parse_seeds  # noqa: E402


def main() -> None:
    out_dir, seeds = sys.argv[1], _parse_seeds(sys.argv[2])
    run, _ = build_dirl(["ppo.rollback_kl=0.3"], dirl_envs=128)
    state = restore_row(run, seeds, f"{out_dir}/checkpoints/dirl")
    print("seeds", seeds)
    print("window success per edge", np.asarray(state.teacher.hist.mean(-1)).round(2).tolist())
    print("stuck", np.asarray(state.stuck).tolist(), "done", np.asarray(state.teacher.done).tolist(),
          "conv_at", np.asarray(state.converged_at).tolist())
    print("interactions", np.asarray(state.interactions).tolist())
    print("edge_interactions", np.asarray(state.edge_interactions).tolist())
    for i, seed in enumerate(seeds):  # (entropy, action probabilities) of Key1 and Key2 at env 0's observation
        p = jax.tree.map(lambda x, i=i: x[i], state.learner.params)
        o = state.envs.obs[i][:16]
        policies = []
        for e in range(2):
            pr = jax.nn.softmax(run.learner.apply(p, o, jnp.full(o.shape[0], e, jnp.int32))[0])
            ent = float(-(pr * jnp.log(pr + 1e-12)).sum(-1).mean())
            policies.append((round(ent, 3), np.asarray(pr[0]).round(2).tolist()))
        print(seed, policies)


if __name__ == "__main__":
    main()
