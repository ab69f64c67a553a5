"""Scaling over devices: LSTS training env steps/s per device on Door-Key, seeds or env batch split.

Two sweeps over ``--devices`` (a list, e.g. 1,2,4), each with the real ``jit(vmap(chunk))`` that
``lsts train`` compiles, laid out by ``lsts_jax.distributed``:

* ``seeds``: ``--seeds-per-device`` seeds on each device (``lsts train --devices N``), weak scaling;
* ``envs``: one seed, its ``--num-envs`` environments split over the N devices (``--devices N
  --env-shards N``), strong scaling.

env steps/s = seeds * num_envs * num_steps * chunk_iterations / seconds, the median of ``--runs`` timed
chunks after a warm-up chunk; the compile is timed separately. Forced CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``) share the host's cores, so on CPU this measures
the overhead of the layout, not a speed-up.

    XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu python bench/scaling.py --devices 1,2,4
    python bench/scaling.py --devices 1,2,4,8 --num-envs 4096 --seeds-per-device 4     # a multi-GPU host
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import csv_ints, median  # noqa: E402
from envs_jax import make  # noqa: E402
from lsts_jax import distributed as dist  # noqa: E402
from lsts_jax.compile_cache import compiler_options  # noqa: E402
from lsts_jax.config import apply_overrides, preset  # noqa: E402
from lsts_jax.curricula.lsts import make_run  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402


def measure(run, cfg, seeds: int, devices: int, env_shards: int, runs: int) -> dict:
    """Compile and time one layout; returns its row."""
    mesh = dist.make_mesh(seeds, devices, env_shards, cfg.ppo.num_envs)
    keys = np.stack([np.asarray(jax.random.PRNGKey(s)) for s in range(seeds)])
    if mesh is None:
        init, chunk = jax.jit(jax.vmap(run.init)), jax.jit(jax.vmap(run.chunk))
    else:
        keys = dist.global_array(keys, dist.seed_sharding(mesh))
        sh = dist.state_shardings(jax.eval_shape(jax.vmap(run.init), keys), mesh)
        init = jax.jit(jax.vmap(run.init), in_shardings=dist.seed_sharding(mesh), out_shardings=sh)
        chunk = jax.jit(jax.vmap(run.chunk), in_shardings=(sh,), out_shardings=sh)
    t0 = time.time()
    with dist.env_axis(mesh):
        state = init(keys)
        step = chunk.lower(state).compile(compiler_options())
    compile_s = time.time() - t0
    state = jax.block_until_ready(step(state))  # warm-up
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        state = jax.block_until_ready(step(state))
        times.append(time.perf_counter() - t)
    sec = median(times)
    steps = seeds * cfg.ppo.num_envs * cfg.ppo.num_steps * cfg.chunk_iterations
    return {"devices": devices, "seeds": seeds, "env_shards": env_shards, "compile_s": round(compile_s, 1),
            "chunk_s": [round(t, 3) for t in times], "steps_per_s": steps / sec,
            "steps_per_s_per_device": steps / sec / devices}


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", type=csv_ints, default=[1, 2, 4])
    ap.add_argument("--sweeps", default="seeds,envs")
    ap.add_argument("--seeds-per-device", type=int, default=1)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--num-steps", type=int, default=16)
    ap.add_argument("--iters", type=int, default=4, help="PPO iterations per chunk")
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    env, params = make("doorkey")
    cfg = apply_overrides(preset("quick", "doorkey"), {
        "ppo.num_envs": a.num_envs, "ppo.num_steps": a.num_steps, "ppo.network.hidden": a.hidden,
        "chunk_iterations": a.iters, "budget": 2_000_000_000})
    run = make_run(cfg, env, params, parse_spec(env.default_spec))
    rows = []
    for sweep in a.sweeps.split(","):
        for n in a.devices:
            seeds, shards = (n * a.seeds_per_device, 1) if sweep == "seeds" else (1, n)
            row = {"sweep": sweep, **measure(run, cfg, seeds, n, shards, a.runs)}
            rows.append(row)
            print(f"{sweep:5s} devices {n} seeds {seeds} env_shards {shards}: compile {row['compile_s']:.1f} s, "
                  f"{row['steps_per_s']:,.0f} env steps/s, {row['steps_per_s_per_device']:,.0f} per device "
                  f"(chunks {row['chunk_s']} s)", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"device": str(jax.devices()[0]), "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
