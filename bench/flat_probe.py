"""Why does flat PPO (``scratch``) converge on Door-Key here when the paper reports 0 success at 5e7?

Runs the ``scratch`` baseline of ``lsts table`` (PPO on the full task, sparse reward, 500-step episodes)
for several seeds under variants that each move one thing towards the paper's / reference run's setup,
and prints converged fraction, interactions to converge and final success per variant:

* ``ours``: the table's default (one-hot observation with the carried key visible, the preset's PPO);
* ``minigrid_obs``: the reference run's raw MiniGrid integer observation (object, colour, state);
* ``ent_0.01``: the reference run's entropy coefficient (ours: the appendix table's 0.001);
* ``reference_ppo``: the reference run's learner as far as our PPO can express it: raw MiniGrid
  observation, no GAE (lambda = 1: Monte-Carlo returns), entropy 0.01, 15 full-batch epochs every 3000
  steps (4 envs x 750 steps, one minibatch). Our defaults already are the appendix table's lr 1e-3 and
  entropy 0.001.

Usage: ``python bench/flat_probe.py [--seeds 4] [--budget 4e5] [--variants ours,minigrid_obs] [--json P]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import dump_rows  # noqa: E402
from envs_jax.gridworld.doorkey import DoorKey  # noqa: E402
from lsts_jax.experiment import Settings, run_algorithm  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402

#: variant -> (DoorKey constructor kwargs, LSTSConfig overrides)
VARIANTS: dict[str, tuple[dict, dict]] = {
    "ours": ({}, {}),
    "minigrid_obs": ({"obs_mode": "minigrid"}, {}),
    "ent_0.01": ({}, {"ppo.ent_coef": "0.01"}),
    "reference_ppo": ({"obs_mode": "minigrid"}, {"ppo.ent_coef": "0.01", "ppo.gae_lambda": "1.0",
                                                  "ppo.num_envs": "4", "ppo.num_steps": "750",
                                                  "ppo.update_epochs": "15", "ppo.num_minibatches": "1"}),
}


def probe(variant: str, seeds: list[int], settings: Settings) -> dict:
    """One ``scratch`` run of every seed (vmapped) under ``variant``; returns its summary row."""
    env_kw, overrides = VARIANTS[variant]
    env = DoorKey(**env_kw)
    spec = parse_spec(env.default_spec)
    s = replace(settings, overrides=tuple(overrides.items()))
    t = time.time()
    r = run_algorithm("scratch", s, env, env.default_params, spec, seeds, progress=False)
    conv = [e for e in r["seeds"] if e["converged"]]
    at = [e["converged_at"] for e in conv]
    return {
        "variant": variant,
        "env": env_kw,
        "overrides": overrides,
        "seeds": len(seeds),
        "converged": len(conv),
        "median_converged_at": float(np.median(at)) if at else None,
        "success_mean": r["aggregate"]["success_mean"],
        "per_seed_success": [round(e["success_rate"], 3) for e in r["seeds"]],
        "wall_s": round(time.time() - t, 1),
    }


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--budget", type=float, default=4e5)
    ap.add_argument("--preset", default="quick", choices=("quick", "paper"))
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma list of {', '.join(VARIANTS)}")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    names = [v for v in a.variants.split(",") if v]
    bad = [v for v in names if v not in VARIANTS]
    if bad or a.seeds < 1 or a.budget < 1:
        ap.error(f"--variants must be from {', '.join(VARIANTS)} (got {bad}); --seeds and --budget must be >= 1")
    settings = replace(Settings.quick(int(a.budget)), preset=a.preset)
    rows = []
    print(f"scratch on doorkey, {a.seeds} seeds, budget {a.budget:.3g}, preset {a.preset} ({jax.devices()[0]})")
    print("| variant | converged | median interactions to converge | success mean | per seed | wall s |")
    print("|---|---:|---:|---:|---|---:|")
    for v in names:
        row = probe(v, list(range(a.seeds)), settings)
        rows.append(row)
        med = f"{row['median_converged_at']:.3g}" if row["median_converged_at"] is not None else "-"
        print(f"| {v} | {row['converged']}/{row['seeds']} | {med} | {row['success_mean']:.2f} | "
              f"{row['per_seed_success']} | {row['wall_s']} |", flush=True)
        dump_rows(a.json, "flat_probe", rows, budget=a.budget, preset=a.preset)  # after every variant
    return rows


if __name__ == "__main__":
    main()
