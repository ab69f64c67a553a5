"""Time-to-result and sample efficiency of LSTS / LSTS^ct on Door-Key, many seeds vmapped in one run.

For every (algo, start mode, preset) asked for, one `train` call runs all seeds in one compiled program;
prints a table with compile time separately, wall time, env steps/s of training, interactions to converge
(median over seeds) beside the paper's Table 1, and the composed-policy success. Writes JSON.

    python bench/lsts_runs.py --seeds 10 --presets paper --algos lsts --starts rollin
    python bench/lsts_runs.py --seeds 5 --presets quick --algos lsts,lsts_ct --starts rollin,reset
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from envs_jax import make  # noqa: E402
from lsts_jax.config import apply_overrides, preset  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402
from lsts_jax.train import device_description, train  # noqa: E402

PAPER = {"lsts": 6.12e6, "lsts_ct": 5.75e6}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--algos", default="lsts,lsts_ct")
    ap.add_argument("--starts", default="rollin,reset")
    ap.add_argument("--presets", default="quick")
    ap.add_argument("--set", action="append", default=[], help="override, e.g. ppo.num_envs=512")
    ap.add_argument("--budget", type=float, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    rows = []
    for pre in args.presets.split(","):
        for algo in args.algos.split(","):
            for start in args.starts.split(","):
                over = dict(kv.split("=", 1) for kv in args.set) | {"task.start": start}
                if args.budget:
                    over["budget"] = str(int(args.budget))
                cfg = apply_overrides(preset(pre), over)
                t = time.time()
                s = train(env, params, "doorkey", spec, cfg, algo=algo, seeds=list(range(args.seeds)),
                          out=None, progress=False)
                conv = [x for x in s["seeds"] if x["converged"]]
                inter = np.array([x["interactions"] for x in s["seeds"]], float)
                total_steps = inter.sum()
                row = {
                    "preset": pre, "algo": algo, "start": start, "seeds": args.seeds,
                    "converged": len(conv), "median_interactions": float(np.median(inter)),
                    "mean_interactions": float(inter.mean()), "std_interactions": float(inter.std()),
                    "median_rollin": float(np.median([x["rollin_interactions"] for x in s["seeds"]])),
                    "success_mean": float(np.mean([x["success_rate"] for x in s["seeds"]])),
                    "success_greedy_mean": float(np.mean([x["success_rate_greedy"] for x in s["seeds"]])),
                    "discarded_key1_door": sum(2 in x["discarded_edges"] for x in s["seeds"]),
                    "compile_s": s["compile_seconds"], "run_s": s["run_seconds"], "wall_s": time.time() - t,
                    "steps_per_s": total_steps / max(s["run_seconds"], 1e-9),
                    "paths": [" > ".join(x["path"]) for x in s["seeds"]],
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
    print(f"\ndevice: {device_description()}")
    hdr = ("preset", "algo", "start", "conv", "median inter", "paper", "ratio", "success", "greedy",
           "K1>D disc", "compile s", "run s", "steps/s")
    print(" | ".join(hdr))
    for r in rows:
        paper = PAPER.get(r["algo"], float("nan"))
        print(" | ".join([
            r["preset"], r["algo"], r["start"], f"{r['converged']}/{r['seeds']}", f"{r['median_interactions']:.3g}",
            f"{paper:.3g}", f"{paper / r['median_interactions']:.1f}x", f"{r['success_mean']:.3f}",
            f"{r['success_greedy_mean']:.3f}", f"{r['discarded_key1_door']}/{r['seeds']}",
            f"{r['compile_s']:.1f}", f"{r['run_s']:.1f}", f"{r['steps_per_s']:.3g}",
        ]))
    out = args.json or (os.path.join(os.environ["OUT"], "lsts_runs.json") if os.environ.get("OUT") else None)
    if out:
        with open(out, "w") as f:
            json.dump({"device": device_description(), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
