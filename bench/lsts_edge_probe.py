"""Why does an LSTS edge stay at 0 success for a million steps on some seeds? Watch its policy's entropy.

Runs ``lsts train``'s program (same config, the same vmapped chunk over a seed batch, so the same trajectory)
chunk by chunk and, after every chunk, probes each edge that is ACTIVE: ``--probe-envs`` fresh episodes of the
edge from its start states with the current stochastic policy (``edge_budget`` steps, roll-ins included), and
reports the mean policy entropy over the edge's own steps (nats; uniform over 6 actions = 1.79), the entropy at
the start observations, the probe's success fraction, the teacher's Q and its window success.

Usage: ``python bench/lsts_edge_probe.py --seed 5 --budget 3e6 [--set ppo.ent_coef=0.01 ...] [--every 2]``.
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

from envs_jax.registry import make  # noqa: E402
from lsts_jax import teacher as teacher_lib  # noqa: E402
from lsts_jax.config import apply_overrides, parse_set_args, preset  # noqa: E402
from lsts_jax.curricula.common import reset_batch, rollout  # noqa: E402
from lsts_jax.curricula.lsts import make_run  # noqa: E402
from lsts_jax.results import edge_label  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402
from lsts_jax.tasks import make_context  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--batch-seeds", type=str, default=None,
                    help="seeds vmapped together (default: just --seed), e.g. 0:10 to follow a table row's batch")
    ap.add_argument("--budget", type=float, default=3e6)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--probe-envs", type=int, default=64)
    ap.add_argument("--every", type=int, default=1, help="probe every N chunks")
    args = ap.parse_args()

    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    overrides = parse_set_args(args.set)
    overrides["budget"] = int(args.budget)
    cfg = apply_overrides(preset(args.preset, "doorkey"), overrides)
    run = make_run(cfg, env, params, spec)
    if args.batch_seeds:
        a, b = (int(x) for x in args.batch_seeds.split(":"))
        seeds = list(range(a, b))
    else:
        seeds = [args.seed]
    idx = seeds.index(args.seed)
    state = jax.jit(jax.vmap(run._init))(jnp.stack([jax.random.PRNGKey(s) for s in seeds]))
    chunk = jax.jit(jax.vmap(run._chunk))
    T = cfg.task.edge_budget
    labels = [edge_label(spec, e).split(" ", 1)[-1].replace(" ", "") for e in range(spec.num_edges)]

    @jax.jit
    def probe(s, edge, key):
        ctx = make_context(s.teacher, run.arrays, edge)
        k_reset, k_roll = jax.random.split(key)
        batch = reset_batch(run.task_env, k_reset, ctx, args.probe_envs)
        logits0, _ = run.learner.apply(s.learner.params, batch.obs, batch.state.exec_edge)
        lp0 = jax.nn.log_softmax(logits0)
        ent0 = -jnp.sum(jnp.exp(lp0) * lp0, -1).mean()
        _, traj, infos, _ = rollout(run.learner, run.task_env, s.learner.params, batch, ctx, k_roll, T)
        obs = traj.obs.reshape((-1,) + traj.obs.shape[2:])
        e = traj.edge.reshape(-1)
        logits, _ = run.learner.apply(s.learner.params, obs, e)
        lp = jax.nn.log_softmax(logits)
        ent = -jnp.sum(jnp.exp(lp) * lp, -1)
        w = (traj.learn & (traj.edge == edge)).reshape(-1).astype(jnp.float32)
        pmax = jnp.exp(lp.max(-1))
        # success of the first segment of the edge in each env (the probe runs one edge budget)
        ended = infos.record & (infos.edge == edge)
        succ = jnp.any(ended & infos.success, 0).mean()
        probs = (jnp.exp(lp) * w[:, None]).sum(0) / jnp.maximum(w.sum(), 1)
        return ent0, (ent * w).sum() / jnp.maximum(w.sum(), 1), (pmax * w).sum() / jnp.maximum(w.sum(), 1), succ, probs

    print(f"seed {args.seed} (batch {seeds}), overrides {overrides}", flush=True)
    print("chunk  interactions  teacher_step | per active edge: label ent_start ent_mean pmax "
          "[mean action probs %: left/right/forward/pickup/drop/toggle] probe_succ Q window", flush=True)
    t0, n = time.time(), 0
    key = jax.random.PRNGKey(123)
    while True:
        host = jax.device_get(state)
        done = bool(host.teacher.done[idx]) or int(host.interactions[idx]) >= cfg.budget
        if n % args.every == 0 or done:
            s1 = jax.tree.map(lambda x: x[idx], state)
            t1 = jax.tree.map(lambda x: x[idx], host.teacher)
            parts = []
            win = np.asarray(teacher_lib.success_rate(t1, cfg.teacher))
            for e in range(spec.num_edges):
                if t1.status[e] != teacher_lib.ACTIVE:
                    continue
                key, k = jax.random.split(key)
                ent0, ent, pmax, succ, probs = probe(s1, jnp.int32(e), k)
                ent0, ent, pmax, succ = (float(x) for x in (ent0, ent, pmax, succ))
                pr = "/".join(f"{100 * float(p):.0f}" for p in probs)
                parts.append(f"{labels[e]} {ent0:.3f} {ent:.3f} {pmax:.3f} [{pr}] {succ:.2f} "
                             f"{float(t1.q[e]):+.4f} {float(win[e]):.2f}")
            print(f"{n:4d} {int(host.interactions[idx]):10d} {int(host.teacher.num_updates[idx]):4d} | "
                  + " || ".join(parts), flush=True)
        if done:
            break
        state = chunk(state)
        n += 1
    print(f"done: converged {bool(host.teacher.done[idx])} at {int(host.interactions[idx])} interactions, "
          f"{time.time() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
