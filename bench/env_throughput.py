"""Door-Key environment throughput: our pure-JAX env vs gymnasium MiniGrid, on this machine.

Ours: random actions, the default one-hot observation computed every step (and consumed, so XLA cannot
drop it), gymnax's auto-reset ``step``, ``lax.scan`` over time inside one ``jit``, ``vmap`` over B envs.
MiniGrid: ``MiniGrid-DoorKey-8x8-v0`` (its default 7x7 partial observation), one env stepped in a Python
loop with random actions and reset on episode end. Reported: median steps/s of >= 3 timed runs, compile
time of our scan separately, and the ratio ours / MiniGrid.

    python bench/env_throughput.py --batch-sizes 1 64 1024 4096 --json bench/env_throughput.json
    python bench/env_throughput.py --quick      # < 60 s
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

# One XLA CPU device per core, so the env batch is split over all cores (set before jax is imported).
os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs_jax.gridworld.doorkey import DoorKey  # noqa: E402


def cpu_name() -> str:
    """lscpu's model name (falls back to platform.processor())."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or "unknown"


def make_rollout(env: DoorKey, batch: int, steps: int):
    """jit(scan of `steps` auto-reset steps of `batch` envs), batch sharded over the host's CPU devices.

    Every step's observation is written into the scan carry (the last one is returned), so it is really
    computed and materialised each step; a checksum of rewards/terminations keeps the rest live.
    """
    params = env.default_params
    n_act = env.num_actions
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("b",))
    shard = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("b"))

    def rollout(env_keys, key):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(env_keys, params)

        def body(carry, k):
            state, acc, _ = carry
            ka, ks = jax.random.split(k)
            actions = jax.random.randint(ka, (batch,), 0, n_act)
            step_keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(env_keys, ks[0])
            obs, state, reward, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                step_keys, state, actions, params
            )
            acc = acc + jnp.sum(reward) + jnp.sum(term)
            return (state, acc, obs), None

        (state, acc, obs), _ = jax.lax.scan(body, (state, jnp.float32(0), obs), jax.random.split(key, steps))
        return acc, obs

    def make_keys(seed: int):
        keys = jax.random.split(jax.random.PRNGKey(seed), batch)
        return jax.device_put(keys, shard) if batch % len(jax.devices()) == 0 else keys

    return jax.jit(rollout), make_keys


def bench_ours(batch: int, steps: int, runs: int) -> dict:
    env = DoorKey()
    fn, make_keys = make_rollout(env, batch, steps)
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    compiled = fn.lower(make_keys(0), key).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(make_keys(0), key))  # warm-up
    rates = []
    for i in range(runs):
        keys, k = make_keys(i + 1), jax.random.PRNGKey(i + 1)
        jax.block_until_ready(keys)
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(keys, k))
        rates.append(batch * steps / (time.perf_counter() - t0))
    return {"batch": batch, "steps_per_run": batch * steps, "compile_s": compile_s,
            "steps_per_s": statistics.median(rates), "runs": rates}


def bench_minigrid(steps: int, runs: int) -> dict:
    import gymnasium as gym
    import minigrid  # noqa: F401  (registers the MiniGrid-* ids)

    env = gym.make("MiniGrid-DoorKey-8x8-v0")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    n_act = env.action_space.n
    rates = []
    for _ in range(runs):
        actions = rng.integers(0, n_act, steps)
        t0 = time.perf_counter()
        for a in actions:
            _, _, term, trunc, _ = env.step(int(a))
            if term or trunc:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    return {"env": "MiniGrid-DoorKey-8x8-v0", "version": getattr(minigrid, "__version__", "?"),
            "steps_per_run": steps, "steps_per_s": statistics.median(rates), "runs": rates}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--runs", type=int, default=3, help="timed runs per setting (median reported, >= 3)")
    ap.add_argument("--total-steps", type=int, default=2_000_000,
                    help="env steps per timed run of ours (scan length = total / batch, in [200, 50000])")
    ap.add_argument("--minigrid-steps", type=int, default=20_000, help="steps per timed MiniGrid run")
    ap.add_argument("--quick", action="store_true", help="small runs, finishes in < 60 s")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    if args.runs < 3:
        ap.error("--runs must be >= 3 (the median of at least three runs is reported)")
    if any(b < 1 for b in args.batch_sizes):
        ap.error("--batch-sizes must be positive")
    if args.quick:
        args.total_steps, args.minigrid_steps = 200_000, 3_000

    try:
        mg = bench_minigrid(args.minigrid_steps, args.runs)
    except ImportError:  # e.g. the GPU machine (no network, minigrid not carried): ours alone
        mg = {"env": "MiniGrid-DoorKey-8x8-v0", "version": "not installed", "steps_per_s": float("nan")}
    rows = []
    for b in args.batch_sizes:
        lo, hi = (50, 10_000) if args.quick else (200, 50_000)
        steps = min(hi, max(lo, args.total_steps // b))
        r = bench_ours(b, steps, args.runs)
        r["ratio_vs_minigrid"] = r["steps_per_s"] / mg["steps_per_s"]
        rows.append(r)

    result = {
        "machine": {"cpu": cpu_name(), "cores": os.cpu_count(), "platform": platform.platform()},
        "date": datetime.date.today().isoformat(),
        "jax": jax.__version__, "backend": jax.default_backend(), "devices": len(jax.devices()),
        "minigrid": mg, "ours": rows, "quick": args.quick,
    }
    print(f"{result['machine']['cpu']}, {result['machine']['cores']} cores, jax {jax.__version__} "
          f"({jax.default_backend()}), {result['date']}")
    print(f"MiniGrid-DoorKey-8x8-v0 (minigrid {mg['version']}, 1 env, Python loop): "
          f"{mg['steps_per_s']:,.0f} steps/s")
    print(f"{'batch':>6} | {'ours steps/s':>14} | {'compile s':>9} | {'ours / MiniGrid':>15}")
    print(f"{'-' * 6}-+-{'-' * 14}-+-{'-' * 9}-+-{'-' * 15}")
    for r in rows:
        print(f"{r['batch']:>6} | {r['steps_per_s']:>14,.0f} | {r['compile_s']:>9.2f} | "
              f"{r['ratio_vs_minigrid']:>14,.1f}x")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
