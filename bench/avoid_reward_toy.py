"""Does the HER learner of a second edge learn to spare the placed object? ``avoid_reward`` on vs off, CPU.

Without ``avoid_reward`` a PandaPush2 run had every second edge stuck near 0.4 success from S0: its HER
reward was the moving cube's goal reward only, so pushing straight through the placed cube cost the learner nothing.
This toy isolates that: ``Detour`` has two points on a plane, point 1 already on its target (p1 holds at
reset) and point 2 on the far side of point 1 from its own target, so the straight path to target 2
runs through point 1; point 2 drags point 1 along when it comes within ``contact``. The spec ``p1 ; p2``
(p1 is learned in a few teacher steps) makes q1 -p2-> q2 the edge that must reach p2 *while p1 holds*.
Both settings run the same LSTS + DDPG/HER program (``lsts_jax.driver``), vmapped over seeds; the table
shows, per setting, how the teacher's episodes of q1 -p2-> q2 ended and the composed success from S0.

    python bench/avoid_reward_toy.py               # 2 seeds, 1.5e5 interactions per seed (~1 min, 2 cores)
    python bench/avoid_reward_toy.py --seeds 4 --budget 300000 --json /tmp/avoid.json
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
import time
from dataclasses import replace

import jax
import jax.numpy as jnp

from envs_jax.points import TwoPointGoals
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.ddpg_her import DDPGHERConfig
from lsts_jax.algorithms import make_algo
from lsts_jax.curricula import lsts_her
from lsts_jax.driver import train
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import TaskConfig


class Detour(TwoPointGoals):
    """Two 2-D points, PandaPush2's goal-conditioned interface (2-D goals per object).

    Reset: point 1 on target 1; point 2 at ``gap`` from point 1 on one side and target 2 at ``gap`` on the
    other (random centre and direction). The action moves point 2 by ``speed`` * clip(a); whenever point 2
    ends within ``contact`` of point 1, point 1 moves with it (dragged), so the straight path breaks p1.
    """

    action_size = 2
    speed, contact, gap = 0.1, 0.12, 0.3

    def reset(self, key):
        k_c, k_a = jax.random.split(key)
        centre = jax.random.uniform(k_c, (2,), minval=-0.3, maxval=0.3)
        angle = jax.random.uniform(k_a, (), minval=0.0, maxval=2 * jnp.pi)
        u = jnp.array([jnp.cos(angle), jnp.sin(angle)]) * self.gap
        return self.state(jnp.stack([centre, centre - u]), jnp.stack([centre, centre + u]))

    def step(self, s, a):
        p = s.obs[:4].reshape(2, 2)
        d = self.speed * jnp.clip(a, -1.0, 1.0)
        p2 = p[1] + d
        p1 = jnp.where(jnp.linalg.norm(p2 - p[0]) < self.contact, p[0] + d, p[0])
        return self.state(jnp.stack([p1, p2]), s.obs[8:12])


def config(budget: int) -> lsts_her.LSTSHERConfig:
    """A small LSTS + DDPG/HER run: 16 envs, 2 x 64 MLPs, 10-step episodes, 40-episode teacher steps."""
    return lsts_her.LSTSHERConfig(
        teacher=teacher_lib.TeacherConfig(episodes_per_step=40, window=40, threshold=0.9),
        task=TaskConfig(edge_budget=10),
        ddpg=DDPGHERConfig(hidden=(64, 64), batch_size=256, n_batches=16, num_envs=16, buffer_episodes=4000,
                           env_batch="vmap", target_every=0),
        greedy_fraction=0.25,
        budget=budget,
        chunk_iterations=100,
    )


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--budget", type=int, default=150_000, help="interactions per seed")
    ap.add_argument("--no-edge-context", action="store_true",
                    help="edge policies see their own goal view only (edge_context=False)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    spec = parse_spec("p1 ; p2")
    rows = []
    for avoid in (False, True):
        t = time.time()
        with tempfile.TemporaryDirectory() as out:
            cfg = replace(config(args.budget), avoid_reward=avoid, edge_context=not args.no_edge_context)
            algo = make_algo("lsts", cfg, Detour(), None, spec)
            s = train(algo, seeds=list(range(args.seeds)), out=out, env_name="detour", eval_episodes=200,
                      progress=False, checkpoint=False)
            with open(os.path.join(out, "curves.csv")) as f:  # the teacher's last window of q1 -p2-> q2
                last = {int(r["seed"]): float(r["success_rate"]) for r in csv.DictReader(f) if r["edge"] == "1"}
        for seed in s["seeds"]:
            o = seed["edge_outcomes"][1]  # q1 -p2-> q2
            n = sum(o.values())
            rows.append({"avoid_reward": avoid, "seed": seed["seed"], "converged": seed["converged"],
                         "interactions": seed["interactions"], "composed_success": seed["success_rate"],
                         "e1_window": last.get(seed["seed"], float("nan")),  # nan: no teacher step of it yet
                         "e1_episodes": n, **{f"e1_{k}": v / max(n, 1) for k, v in o.items()}})
        print(f"avoid_reward={avoid}: {time.time() - t:.0f} s (compile {s['compile_seconds']:.0f} s)", flush=True)
    print("\n| avoid_reward | seed | converged | interactions | composed success | q1->q2 last window | "
          "q1->q2 episodes | success | broken | timeout |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['avoid_reward']} | {r['seed']} | {r['converged']} | {r['interactions']:,} | "
              f"{r['composed_success']:.2f} | {r['e1_window']:.2f} | {r['e1_episodes']} | {r['e1_success']:.2f} | "
              f"{r['e1_broken']:.2f} | {r['e1_timeout']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "budget": args.budget, "edge_context": not args.no_edge_context,
                       "device": str(jax.devices()[0])}, f, indent=2)
    return rows


if __name__ == "__main__":
    main()
