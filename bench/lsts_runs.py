"""Time-to-result and sample efficiency of LSTS / LSTS^ct on Door-Key, many seeds vmapped in one run.

For every (algo, start mode, preset) asked for, one `train` call runs all seeds in one compiled program;
prints a table with compile time separately, wall time, env steps/s of training, interactions to converge
(median over seeds) beside the paper's Table 1, and the composed-policy success. Writes JSON after every
row (``--json``, default ``$OUT/lsts_runs.json`` when ``OUT`` is set). ``--seeds`` takes a list (``1,10``):
one row per seed count, for "time to result with 1 and with 10 seeds".

    python -m bench.run lsts --seeds 1,10 --presets quick,paper --algos lsts --starts rollin   # GPU
    python bench/lsts_runs.py --seeds 5 --presets quick --algos lsts,lsts_ct --starts rollin,reset
    python -m bench.run lsts --ci          # CPU smoke: 1 seed, a tiny budget, 8 evaluation episodes
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from bench._common import Report, csv_ints  # noqa: E402
from envs_jax import make  # noqa: E402
from lsts_jax.algorithms import make_algo  # noqa: E402
from lsts_jax.config import load_config  # noqa: E402
from lsts_jax.driver import device_description, train  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402

PAPER = {"lsts": 6.12e6, "lsts_ct": 5.75e6}


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="5", help="seed count, or a list of counts (1,10): one row each")
    ap.add_argument("--algos", default="lsts,lsts_ct")
    ap.add_argument("--starts", default="rollin,reset")
    ap.add_argument("--presets", default="quick")
    ap.add_argument("--set", action="append", default=[], help="override, e.g. ppo.num_envs=512")
    ap.add_argument("--budget", type=float, default=None)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--ci", action="store_true", help="CPU smoke: quick lsts rollin, 1 seed, budget 2048, 8 evals")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.ci:
        args.seeds, args.algos, args.starts, args.presets = "1", "lsts", "rollin", "quick"
        args.budget, args.eval_episodes = 2048, 8
        args.set = args.set + ["ppo.num_envs=16", "ppo.num_steps=16", "chunk_iterations=8"]
    out = args.json or (os.path.join(os.environ["OUT"], "lsts_runs.json") if os.environ.get("OUT") else None)
    report = Report("lsts_runs", out, vars(args))

    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    rows = []
    for n_seeds in csv_ints(args.seeds):
        for pre in args.presets.split(","):
            for algo in args.algos.split(","):
                for start in args.starts.split(","):
                    over = dict(kv.split("=", 1) for kv in args.set) | {"task.start": start}
                    if args.budget:
                        over["budget"] = str(int(args.budget))
                    cfg = load_config(algo, "doorkey", pre, over)
                    t = time.time()
                    s = train(make_algo(algo, cfg, env, params, spec), list(range(n_seeds)), env_name="doorkey",
                              progress=False, eval_episodes=args.eval_episodes)
                    conv = [x for x in s["seeds"] if x["converged"]]
                    inter = np.array([x["interactions"] for x in s["seeds"]], float)
                    total_steps = inter.sum()
                    row = {
                        "preset": pre, "algo": algo, "start": start, "seeds": n_seeds,
                        "converged": len(conv), "median_interactions": float(np.median(inter)),
                        "mean_interactions": float(inter.mean()), "std_interactions": float(inter.std()),
                        "median_rollin": float(np.median([x["rollin_interactions"] for x in s["seeds"]])),
                        "success_mean": float(np.mean([x["success_rate"] for x in s["seeds"]])),
                        "success_greedy_mean": float(np.mean([x["success_rate_greedy"] for x in s["seeds"]])),
                        "discarded_key1_door": sum(2 in x["discarded_edges"] for x in s["seeds"]),
                        "compile_s": s["compile_seconds"], "run_s": s["run_seconds"], "wall_s": time.time() - t,
                        "steps_per_s": total_steps / max(s["run_seconds"], 1e-9),
                        "paths": [" > ".join(x["path"]) for x in s["seeds"]],
                        "overrides": over,
                    }
                    rows.append(row)
                    report.add(row)
    print(f"\ndevice: {device_description()}")
    hdr = ("preset", "algo", "start", "conv", "median inter", "paper", "ratio", "success", "greedy",
           "K1>D disc", "compile s", "run s", "steps/s")
    print(" | ".join(hdr))
    for r in rows:
        paper = PAPER.get(r["algo"], float("nan"))
        print(" | ".join([
            r["preset"], r["algo"], r["start"], f"{r['converged']}/{r['seeds']}", f"{r['median_interactions']:.3g}",
            f"{paper:.3g}", f"{paper / r['median_interactions']:.1f}x" if r["converged"] else "n/a",
            f"{r['success_mean']:.3f}",
            f"{r['success_greedy_mean']:.3f}", f"{r['discarded_key1_door']}/{r['seeds']}",
            f"{r['compile_s']:.1f}", f"{r['run_s']:.1f}", f"{r['steps_per_s']:.3g}",
        ]), flush=True)
    report.set("device", device_description())
    report.finish()
    return rows


if __name__ == "__main__":
    main()
