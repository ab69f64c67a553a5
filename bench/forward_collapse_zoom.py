"""Iteration by iteration: what an LSTS edge's PPO update does to each action before the edge's first success.

Runs ``lsts train``'s program for one seed (vmapped over a batch of one, as ``lsts train --seeds N:N+1``) one
iteration at a time. For every iteration it replays that iteration's rollout (same keys, context and trainable
edges as ``_iteration``) and prints, for the teacher's current edge: the policy's mean action probabilities on
the edge's own samples, the mean normalised advantage (as the PPO loss sees it) of the samples of each action,
the advantages' raw std and the critic's mean value, the learning segments that ended (successes, failures
before the edge budget, e.g. lava, and time-outs), and the mean advantage of the terminating steps.

Session 21's finding (bench/RESULTS.md): with the value head initialised at gain 1 the critic starts at
V ~ +0.1..+0.5, so every terminating step has advantage ~ -V; on Door-Key only ``forward`` terminates early
(into lava), and ``forward`` falls to 0 % within ~15 updates, after which the edge cannot find its reward.

Usage: ``python bench/forward_collapse_zoom.py --seed 5 --iterations 40 [--set ppo.network.value_init_gain=1.0]``.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from envs_jax.registry import make  # noqa: E402
from lsts_jax import teacher as teacher_lib  # noqa: E402
from lsts_jax.agents.ppo import gae  # noqa: E402
from lsts_jax.config import apply_overrides, parse_set_args, preset  # noqa: E402
from lsts_jax.curricula.common import rollout  # noqa: E402
from lsts_jax.curricula.lsts import make_run  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402
from lsts_jax.tasks import make_context  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    cfg = apply_overrides(preset("quick", "doorkey"), parse_set_args(args.set))
    run = make_run(cfg, env, params, spec)
    pcfg = cfg.ppo
    state = jax.jit(jax.vmap(run._init))(jnp.stack([jax.random.PRNGKey(args.seed)]))
    step = jax.jit(jax.vmap(run._iteration))

    @jax.jit
    def analyse(s):
        _, k_roll, _, _ = jax.random.split(s.key, 4)  # _iteration's split: key, k_roll, k_upd, k_sample
        ctx = make_context(s.teacher, run.arrays, s.cur_edge)
        trainable = s.teacher.status == teacher_lib.ACTIVE
        _, traj, infos, last_value = rollout(run.learner, run.task_env, s.learner.params, s.envs, ctx, k_roll,
                                             pcfg.num_steps, trainable=trainable)
        adv, _ = gae(traj.reward, traj.value, traj.done, last_value, pcfg.gamma, pcfg.gae_lambda)
        w = (traj.learn & (traj.edge == s.cur_edge)).astype(jnp.float32)
        n = jnp.maximum(w.sum(), 1)
        mean = (adv * w).sum() / n
        std = jnp.sqrt((jnp.square(adv - mean) * w).sum() / n)
        nadv = (adv - mean) / jnp.maximum(std, pcfg.adv_std_floor)  # what PPO's loss uses (norm_adv)
        flat_obs = traj.obs.reshape((-1,) + traj.obs.shape[2:])
        logits, _ = run.learner.apply(s.learner.params, flat_obs, traj.edge.reshape(-1))
        probs = (jax.nn.softmax(logits) * w.reshape(-1, 1)).sum(0) / n
        a = traj.action
        per_action = jnp.stack([(nadv * w * (a == i)).sum() / jnp.maximum((w * (a == i)).sum(), 1)
                                for i in range(logits.shape[-1])])
        ends = infos.record & (infos.edge == s.cur_edge)
        short = infos.seg_len < cfg.task.edge_budget
        counts = jnp.stack([(ends & infos.success).sum(), (ends & ~infos.success & short).sum(),
                            (ends & ~infos.success & ~short).sum()])
        term = w * traj.done
        return (probs, per_action, std, (traj.value * w).sum() / n, counts,
                (adv * term).sum() / jnp.maximum(term.sum(), 1))

    print(f"seed {args.seed}, overrides {args.set}; actions L/R/F/P/D/T = left/right/forward/pickup/drop/toggle")
    print("it edge | action probs % | mean normalised advantage per action | raw adv std, mean V | "
          "ended: success / failed early / time-out | mean adv of terminating steps", flush=True)
    for it in range(args.iterations):
        s = jax.tree.map(lambda x: x[0], state)
        probs, pa, std, vm, c, at = jax.device_get(analyse(s))
        print(f"{it:3d} e{int(s.cur_edge)} | {'/'.join(f'{100 * p:.0f}' for p in probs)} | "
              f"{' '.join(f'{x:+.2f}' for x in pa)} | {std:.4f} {vm:+.4f} | {c[0]} {c[1]} {c[2]} | {at:+.4f}",
              flush=True)
        state = step(state)


if __name__ == "__main__":
    main()
