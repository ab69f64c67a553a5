"""Env steps/s of the Nav (TurtleBot-style) environment: jit(vmap(step)) inside lax.scan, random actions.

Usage: ``python -m bench.run nav [--quick | --ci] [--obs-mode camera|state] [--batch 1 64 1024 ...] [--json PATH]``.
Counts env steps only (auto-reset included, no policy); the first call (compile) is timed separately.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from bench._common import dump_rows  # noqa: E402
from envs_jax.nav.nav import OBS_MODES, Nav  # noqa: E402


def make_rollout(env: Nav, n: int, steps: int):
    """jit: key -> checksum of a ``steps`` x ``n`` random-action rollout (so nothing is optimised away)."""
    params = env.default_params.replace(random_heading=True)
    reset = jax.vmap(env.reset, in_axes=(0, None))
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    @jax.jit
    def rollout(key: jax.Array) -> jax.Array:
        k0, k1 = jax.random.split(key)
        _, state = reset(jax.random.split(k0, n), params)

        def body(carry, k):
            state, acc = carry
            ka, ks = jax.random.split(k)
            action = jax.random.randint(ka, (n,), 0, env.num_actions)
            obs, state, reward, *_ = vstep(jax.random.split(ks, n), state, action, params)
            return (state, acc + reward.sum() + obs[:, 0].sum()), None

        (_, acc), _ = jax.lax.scan(body, (state, jnp.float32(0.0)), jax.random.split(k1, steps))
        return acc

    return rollout


def bench(batch: int, steps: int, repeats: int, obs_mode: str) -> dict:
    env = Nav(obs_mode=obs_mode)
    rollout = make_rollout(env, batch, steps)
    t0 = time.perf_counter()
    rollout(jax.random.key(0)).block_until_ready()
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        rollout(jax.random.key(r + 1)).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return {
        "obs_mode": obs_mode,
        "batch": batch,
        "steps": steps,
        "compile_s": round(compile_s, 2),
        "run_s": round(best, 4),
        "steps_per_s": round(batch * steps / best),
    }


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, < 30 s on a 2-core CPU")
    ap.add_argument("--ci", action="store_true", help="smoke size (batches 4 and 64, 20 steps), a few seconds")
    ap.add_argument("--obs-mode", default="camera", choices=OBS_MODES)
    ap.add_argument("--batch", type=int, nargs="+", default=None, help="batch sizes (default by mode)")
    ap.add_argument("--steps", type=int, default=None, help="scan length per rollout")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    small = [4, 64] if args.ci else [1, 64, 1024]
    batches = args.batch or (small if args.quick or args.ci else [1, 64, 1024, 4096, 16384])
    steps = args.steps or (20 if args.ci else 100 if args.quick else 500)
    repeats = 1 if args.quick or args.ci else args.repeats
    if min(batches) < 1 or steps < 1 or repeats < 1:
        raise SystemExit("--batch, --steps and --repeats must be positive")
    device = jax.devices()[0]
    print(f"# device: {device.platform} {device.device_kind}, jax {jax.__version__}")
    rows = []
    for b in batches:
        row = bench(b, steps, repeats, args.obs_mode) | {"device": device.device_kind}
        print(json.dumps(row), flush=True)
        rows.append(row)
        dump_rows(args.json, "nav_throughput", rows)
    return rows


if __name__ == "__main__":
    main()
