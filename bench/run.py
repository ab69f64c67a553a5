"""The maintained benchmarks: ``python -m bench.run <name> [args]`` (``lsts bench <name>`` from a checkout).

Benchmarks (each prints a markdown table, writes JSON with ``--json PATH``, rewritten after every row, and
returns its rows; ``<name> --help`` lists its flags; ``--ci`` is a CPU smoke size):

  env       Door-Key / Search-and-Rescue env steps/s against navix, gymnax and MiniGrid (env_throughput.py)
  train     PPO training env steps/s: the LSTS edge learner against a PureJaxRL-style PPO (train_throughput.py)
  profile   where a training call spends its device time: kernels, their count and time, ours vs the anchor
            under jax.profiler (profile_train.py; not part of ``all``)
  roofline  FLOPs and bytes per training env step against the device's measured limits (roofline.py)
  lsts      time to result: LSTS / LSTS^ct interactions, success and seconds over vmapped seeds (lsts_runs.py)
  panda     MJX Panda physics and DDPG + HER rates, Push learning curves, PyBullet anchor (panda_bench.py)
  nav       env steps/s of the continuous navigation env (nav_throughput.py)
  sb3       time to PandaPush 0.9 on this machine: SB3's tuned TQC on panda-gym against our push config
            (sb3_push_anchor.py; needs a Python with torch and SB3 in --sb3-python; not part of ``all``)
  scaling   LSTS training env steps/s per device as the seeds or one seed's envs split over devices (scaling.py)
  stale     which published results in bench/results/ no longer match today's defaults (stale.py)
  all       every benchmark but sb3 and stale, each writing OUT/<name>.json

    python -m bench.run train --nets mlp --num-envs 1024,4096 --json out/train.json
    python -m bench.run all --ci --out /tmp/bench     # every benchmark at CPU smoke size
    python -m bench.run all --out $OUT                # every benchmark at its default size

Published numbers and the command of each are in bench/RESULTS.md, their raw JSON in bench/results/.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import os
import sys
import time
import traceback
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

MODULES = {
    "env": "bench.env_throughput",
    "train": "bench.train_throughput",
    "roofline": "bench.roofline",
    "profile": "bench.profile_train",  # jax.profiler trace of ours vs the anchor; not part of ``all``
    "lsts": "bench.lsts_runs",
    "panda": "bench.panda_bench",
    "nav": "bench.nav_throughput",
    "scaling": "bench.scaling",  # env steps/s per device over 1, 2, 4, ... devices (seeds or envs split)
    "stale": "bench.stale",  # which bench/results/ files no longer match today's defaults (no device time)
    "sb3": "bench.sb3_push_anchor",  # needs a Python with torch + SB3 (--sb3-python); not part of ``all``
}
ORDER = ("env", "train", "roofline", "lsts", "panda", "nav")


def _env_ci_args(mod: Any) -> list[str]:
    """The env benchmark's own CI flag where it has one, else a tiny explicit configuration."""
    if '"--ci"' in inspect.getsource(mod):
        return ["--ci"]
    return ["--batch-sizes", "64", "--total-steps", "12800", "--minigrid-steps", "1000"]


def ci_args(name: str, mod: Any) -> list[str]:
    return _env_ci_args(mod) if name == "env" else ["--ci"]


def rows_of(result: Any) -> list[dict]:
    """Normalise a script's return value to its list of rows."""
    if isinstance(result, dict):
        for k in ("rows", "ours"):
            if isinstance(result.get(k), list):
                return result[k]
        return [result]
    return list(result or [])


def run_one(name: str, argv: list[str]) -> list[dict]:
    mod = importlib.import_module(MODULES[name])
    return rows_of(mod.main(argv))


def run_all(ci: bool, out: str | None, names: list[str], extra: dict[str, list[str]] | None = None) -> dict:
    """Every benchmark in ``names`` (in ORDER), each writing ``out/<name>.json``; failures are collected."""
    results, failures, times = {}, {}, {}
    for name in [n for n in ORDER if n in names]:
        mod = importlib.import_module(MODULES[name])
        argv = ci_args(name, mod) if ci else []
        if out:
            argv += ["--json", os.path.join(out, f"{name}.json")]
            if name == "roofline" and "train" in results:
                argv += ["--train-json", os.path.join(out, "train.json")]
        argv += (extra or {}).get(name, [])
        print(f"\n=== bench {name} {' '.join(argv)}", flush=True)
        t = time.perf_counter()
        try:
            results[name] = rows_of(mod.main(argv))
        except Exception:  # noqa: BLE001  (keep going; report every failure at the end)
            failures[name] = traceback.format_exc()
            print(failures[name], file=sys.stderr, flush=True)
        times[name] = time.perf_counter() - t
        print(f"=== bench {name}: {times[name]:.1f} s", flush=True)
    print("\n" + "  ".join(f"{k} {v:.0f}s" for k, v in times.items()), flush=True)
    if failures:
        raise RuntimeError(f"benchmarks failed: {', '.join(failures)}\n" + "\n".join(failures.values()))
    return {"rows": results, "seconds": times}


def main(argv: list[str] | None = None) -> Any:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return None
    name, rest = argv[0], argv[1:]
    if name == "all":
        ap = argparse.ArgumentParser(prog="python -m bench.run all")
        ap.add_argument("--ci", action="store_true", help="every benchmark at its CPU smoke size")
        ap.add_argument("--out", default=None, help="folder for <name>.json")
        ap.add_argument("--only", default=",".join(ORDER), help="subset, e.g. train,roofline")
        a = ap.parse_args(rest)
        return run_all(a.ci, a.out, [s.strip() for s in a.only.split(",")])
    if name not in MODULES:
        raise SystemExit(f"unknown benchmark {name!r}; one of {', '.join(MODULES)}, all")
    return run_one(name, rest)


if __name__ == "__main__":
    main()
