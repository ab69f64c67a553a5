"""Watch DiRL's q0 expansion edge by edge: per-edge windowed success and policy entropy at S0 after every chunk.

Session 17 found DiRL edges that had passed the LSTS test end at 0.00 success after K = 2e6 learning steps
(bench/RESULTS.md). This prints, per chunk, each key edge's learning steps, windowed success (the teacher's
window) and the entropy of its policy at the start state, to show when and how an edge collapses.
Usage: python bench/dirl_collapse.py --seed 1 --dirl-envs 128 [--chunks 32] [--set ppo.ent_coef=0.01]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs_jax.registry import make
from lsts_jax import experiment
from lsts_jax import teacher as teacher_lib
from lsts_jax.cli import build_parser, table_plan
from lsts_jax.spec import parse_spec


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dirl-envs", type=int, default=128)
    ap.add_argument("--chunks", type=int, default=32)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="lsts table --set override to try, e.g. ppo.ent_coef=0.01")
    a = ap.parse_args()
    targs = build_parser().parse_args(["table", "--env", "doorkey", "--preset", "quick", "--algos", "dirl",
                                       "--dirl-envs", str(a.dirl_envs), *(f"--set={kv}" for kv in a.set)])
    _, _, settings = table_plan(targs)
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    run, cfg = experiment.build("dirl", settings, env, params, spec)
    state = jax.jit(run._init)(jax.random.PRNGKey(a.seed))
    chunk = jax.jit(run._chunk)
    obs0 = state.envs.obs[:16]

    @jax.jit
    def probe(s):
        sr = teacher_lib.success_rate(s.teacher, cfg.teacher)
        ents, fwd = [], []
        for e in range(spec.num_edges):
            logits, _ = run.learner.apply(s.learner.params, obs0, jnp.full(obs0.shape[0], e, jnp.int32))
            p = jax.nn.softmax(logits)
            ents.append(-(p * jnp.log(p + 1e-12)).sum(-1).mean())
            fwd.append(p[:, 2].mean())  # FORWARD
        return sr, jnp.stack(ents), jnp.stack(fwd)

    print("chunk  steps(Key1, Key2)  window success (Key1, Key2)  entropy at S0 (Key1, Key2)  P(FORWARD) at S0")
    t0 = time.time()
    for i in range(a.chunks):
        state = chunk(state)
        sr, ent, fwd = jax.device_get(probe(state))
        ei = np.asarray(state.edge_interactions)
        print(f"{i:5d}  {ei[0]:9,d} {ei[1]:9,d}   {sr[0]:.2f} {sr[1]:.2f}   {ent[0]:.3f} {ent[1]:.3f}   "
              f"{fwd[0]:.2f} {fwd[1]:.2f}   status {np.asarray(state.teacher.status)[:2].tolist()}  "
              f"{time.time() - t0:.0f}s", flush=True)
        if bool(state.finished) or int(state.expanded.sum()) > 1:
            break


if __name__ == "__main__":
    main()
