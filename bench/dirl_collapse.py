"""Watch DiRL's q0 expansion edge by edge: per-edge windowed success and policy entropy at S0 after every chunk.

Session 17 found DiRL edges that had passed the LSTS test end at 0.00 success after K = 2e6 learning steps
(bench/RESULTS.md). This prints, per chunk, each key edge's learning steps, windowed success (the teacher's
window), the entropy of its policy at the start state and its P(FORWARD) there, and the health of its actor
on the current env batch (fraction of saturated tanh units, weight norm, first-layer |pre-activation|), to
show when and how an edge collapses. ``bench/dirl_collapse_zoom.py`` then zooms into one collapse.
Since session 20 PPO's default has the update rollback on (ppo.rollback_kl = 0.3); the session 17-18
runs had it off: add --set ppo.rollback_kl=none to reproduce them.
Usage: python bench/dirl_collapse.py --seed 1 --dirl-envs 128 [--chunks 32] [--set ppo.ent_coef=0.01]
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

from bench._dirl import build_dirl  # noqa: E402
from lsts_jax import teacher as teacher_lib  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dirl-envs", type=int, default=128)
    ap.add_argument("--chunks", type=int, default=32)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="lsts table --set override to try, e.g. ppo.ent_coef=0.01")
    a = ap.parse_args()
    run, cfg = build_dirl(a.set, a.dirl_envs)
    spec = run.spec
    state = jax.jit(run._init)(jax.random.PRNGKey(a.seed))
    chunk = jax.jit(run._chunk)
    obs0 = state.envs.obs[:16]

    def actor_health(params, obs):
        """Per key edge: fraction of saturated (|h| > 0.99) actor tanh units on the current batch, the
        actor's weight norm and its first layer's mean |pre-activation|."""
        x = obs.astype(jnp.float32).reshape(obs.shape[0], -1)
        p = params["params"]
        sat, norm, pre = [], [], []
        for e in range(2):
            w0, b0 = p["Dense_0"]["kernel"][e], p["Dense_0"]["bias"][e]
            w1, b1 = p["Dense_1"]["kernel"][e], p["Dense_1"]["bias"][e]
            z0 = x @ w0 + b0
            h0 = jnp.tanh(z0)
            h1 = jnp.tanh(h0 @ w1 + b1)
            sat.append(jnp.mean(jnp.abs(jnp.concatenate([h0, h1], -1)) > 0.99))
            kernels = (p[k]["kernel"][e] for k in ("Dense_0", "Dense_1", "Dense_2"))
            norm.append(jnp.sqrt(sum(jnp.sum(jnp.square(w)) for w in kernels)))
            pre.append(jnp.mean(jnp.abs(z0)))
        return jnp.stack(sat), jnp.stack(norm), jnp.stack(pre)

    @jax.jit
    def probe(s):
        sr = teacher_lib.success_rate(s.teacher, cfg.teacher)
        ents, fwd = [], []
        for e in range(spec.num_edges):
            logits, _ = run.learner.apply(s.learner.params, obs0, jnp.full(obs0.shape[0], e, jnp.int32))
            p = jax.nn.softmax(logits)
            ents.append(-(p * jnp.log(p + 1e-12)).sum(-1).mean())
            fwd.append(p[:, 2].mean())  # FORWARD
        return sr, jnp.stack(ents), jnp.stack(fwd), actor_health(s.learner.params, s.envs.obs)

    print("chunk  steps(Key1, Key2)  window success (Key1, Key2)  entropy at S0 (Key1, Key2)  P(FORWARD) at S0  "
          "saturated actor units  actor |W|  first-layer |pre-activation| (batch obs)")
    t0 = time.time()
    for i in range(a.chunks):
        state = chunk(state)
        sr, ent, fwd, (sat, norm, pre) = jax.device_get(probe(state))
        ei = np.asarray(state.edge_interactions)
        print(f"{i:5d}  {ei[0]:9,d} {ei[1]:9,d}   {sr[0]:.2f} {sr[1]:.2f}   {ent[0]:.3f} {ent[1]:.3f}   "
              f"{fwd[0]:.2f} {fwd[1]:.2f}   sat {sat[0]:.2f} {sat[1]:.2f}  |W| {norm[0]:.0f} {norm[1]:.0f}  "
              f"|z0| {pre[0]:.1f} {pre[1]:.1f}   status {np.asarray(state.teacher.status)[:2].tolist()}  "
              f"{time.time() - t0:.0f}s", flush=True)
        if bool(state.finished) or int(state.expanded.sum()) > 1:
            break


if __name__ == "__main__":
    main()
