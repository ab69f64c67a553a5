"""Panda (MJX) benchmark: DDPG + HER to a success threshold on PandaReach / PandaPush, and env steps/s.

Stages (``--stages``, in order): ``reach``, ``push`` (train until the deterministic evaluation success
reaches the threshold or the time cap), ``physics`` (PandaPush env steps/s, random actions, at each of
``--sizes`` envs), ``learner`` (steps/s of whole DDPG+HER cycles with ``num_envs`` = each size). Compile
time is measured separately from run time everywhere. A global ``--deadline`` (seconds) skips stages that
would not fit. Prints a table; writes JSON to ``$OUT/panda_bench.json`` when ``OUT`` is set.

    python bench/panda_bench.py --stages reach,push,physics,learner --deadline 300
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

from envs_jax.panda.push import PandaPush  # noqa: E402
from envs_jax.panda.reach import PandaReach  # noqa: E402
from lsts_jax.agents.ddpg_her import DDPGHERConfig, make_trainer  # noqa: E402

T0 = time.time()
RESULTS: dict = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__}

REACH = DDPGHERConfig(num_envs=64, n_batches=50, batch_size=256, eval_envs=256, eval_every=2)
PUSH = DDPGHERConfig(num_envs=64, n_batches=200, batch_size=512, eval_envs=256, eval_every=5)


def save() -> None:
    out = os.environ.get("OUT")
    if out:
        with open(os.path.join(out, "panda_bench.json"), "w") as f:
            json.dump(RESULTS, f, indent=1)


def left(deadline: float) -> float:
    return deadline - (time.time() - T0)


def block(x):
    return jax.block_until_ready(x)


def train_to(name: str, env, cfg: DDPGHERConfig, threshold: float, cap_s: float, seed: int = 0) -> dict:
    """Run chunks of ``eval_every`` cycles until eval success >= threshold or ``cap_s`` of run time."""
    tr = make_trainer(env, cfg)
    t = time.time()
    carry = block(tr.init(jax.random.PRNGKey(seed)))
    chunk = cfg.eval_every
    carry2, m = tr.run(carry, chunk)  # compile (+ one chunk, discarded for timing)
    block(m)
    compile_s = time.time() - t
    carry = block(tr.init(jax.random.PRNGKey(seed)))
    curve, reached, run_s = [], None, 0.0
    while run_s < cap_s:
        t = time.time()
        carry, m = tr.run(carry, chunk)
        m = jax.tree.map(np.asarray, block(m))
        run_s += time.time() - t
        ev = float(m["eval_success"][-1])
        steps = int(m["env_steps"][-1])
        curve.append(
            {
                "env_steps": steps,
                "eval_success": ev,
                "train_success": float(m["train_success"].mean()),
                "wall_s": round(run_s, 2),
                "q_mean": float(m["q_mean"][-1]),
            }
        )
        print(
            f"  {name}: steps {steps:>8d}  eval {ev:.3f}  train {curve[-1]['train_success']:.3f}  "
            f"t {run_s:6.1f}s",
            flush=True,
        )
        if ev >= threshold and reached is None:
            reached = {"env_steps": steps, "wall_s": round(run_s, 2), "eval_success": ev}
            break
    res = {
        "config": {
            k: getattr(cfg, k)
            for k in (
                "num_envs",
                "n_batches",
                "batch_size",
                "eval_envs",
                "eval_every",
                "buffer_episodes",
                "hidden",
            )
        },
        "threshold": threshold,
        "compile_s": round(compile_s, 1),
        "reached": reached,
        "curve": curve,
        "final_eval": curve[-1]["eval_success"] if curve else None,
    }
    return res


def physics(sizes: list[int], steps: int, deadline: float) -> dict:
    """PandaPush env steps/s with random actions; the sizes are compiled in parallel threads (AOT)."""
    from concurrent.futures import ThreadPoolExecutor

    env = PandaPush()
    out = {}

    def make(n):
        def run(key):
            states = jax.vmap(env.reset)(jax.random.split(key, n))

            def body(s, k):
                a = jax.random.uniform(k, (n, 3), minval=-1.0, maxval=1.0)
                return jax.vmap(env.step)(s, a), None

            s, _ = jax.lax.scan(body, states, jax.random.split(key, steps))
            return s.obs

        t = time.time()
        compiled = jax.jit(run).lower(jax.random.PRNGKey(0)).compile()
        return compiled, time.time() - t

    t = time.time()
    with ThreadPoolExecutor(len(sizes)) as pool:
        built = list(pool.map(make, sizes))
    wall_compile = time.time() - t
    for n, (f, c) in zip(sizes, built, strict=True):
        block(f(jax.random.PRNGKey(0)))  # warm-up
        t = time.time()
        block(f(jax.random.PRNGKey(1)))
        r = time.time() - t
        out[str(n)] = {
            "compile_s": round(c, 1),
            "run_s": round(r, 3),
            "env_steps_per_s": round(n * steps / r),
            "physics_steps_per_s": round(n * steps * env.n_substeps / r),
        }
        print(f"  physics {n:>6d} envs: {n * steps / r:12.0f} env steps/s  (compile {c:.1f}s)", flush=True)
        RESULTS["physics"] = out
        RESULTS["physics_parallel_compile_wall_s"] = round(wall_compile, 1)
        save()
    return out


def learner(sizes: list[int], cycles: int, deadline: float) -> dict:
    env = PandaPush()
    out = {}
    for n in sizes:
        if left(deadline) < 60:
            out[str(n)] = "skipped (deadline)"
            continue
        cfg = DDPGHERConfig(
            num_envs=n, n_batches=50, batch_size=512, eval_envs=0, buffer_episodes=max(2 * n, 4096)
        )
        tr = make_trainer(env, cfg)
        t = time.time()
        carry = block(tr.init(jax.random.PRNGKey(0)))
        carry, m = tr.run(carry, cycles)
        block(m)
        c = time.time() - t
        t = time.time()
        carry, m = tr.run(carry, cycles)
        block(m)
        r = time.time() - t
        sps = n * env.episode_length * cycles / r
        out[str(n)] = {
            "compile_s": round(c, 1),
            "run_s": round(r, 3),
            "env_steps_per_s": round(sps),
            "n_batches": 50,
            "batch_size": 512,
        }
        print(
            f"  learner {n:>6d} envs: {sps:12.0f} env steps/s incl. 50 updates/cycle (compile {c:.1f}s)",
            flush=True,
        )
        RESULTS["learner"] = out
        save()
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--stages", default="reach,push,physics,learner")
    p.add_argument("--deadline", type=float, default=300.0)
    p.add_argument("--sizes", default="1024,4096,16384")
    p.add_argument("--reach-cap", type=float, default=40.0)
    p.add_argument("--push-cap", type=float, default=150.0)
    p.add_argument("--tiny", action="store_true", help="CPU smoke run of this script (tiny configs)")
    a = p.parse_args()
    global REACH, PUSH
    if a.tiny:
        tiny = dict(
            num_envs=4,
            n_batches=2,
            batch_size=32,
            eval_envs=4,
            eval_every=1,
            buffer_episodes=64,
            hidden=(32,),
        )
        REACH, PUSH = DDPGHERConfig(**tiny), DDPGHERConfig(**tiny)
    sizes = [int(s) for s in a.sizes.split(",")]
    stages = a.stages.split(",")
    print(f"device {RESULTS['device']}, jax {jax.__version__}", flush=True)
    if "reach" in stages:
        RESULTS["reach"] = train_to(
            "reach", PandaReach(), REACH, 0.95, min(a.reach_cap, left(a.deadline) - 60)
        )
        save()
    if "push" in stages:
        cap = min(a.push_cap, left(a.deadline) - 60)
        RESULTS["push"] = train_to("push", PandaPush(), PUSH, 0.9, cap) if cap > 20 else "skipped (deadline)"
        save()
    if "physics" in stages:
        physics(sizes, 50, a.deadline)
    if "learner" in stages:
        learner(sizes, 2, a.deadline)
    RESULTS["total_s"] = round(time.time() - T0, 1)
    save()
    print("\n| stage | result |\n| --- | --- |")
    for k in ("reach", "push"):
        if isinstance(RESULTS.get(k), dict):
            r = RESULTS[k]
            print(f"| {k} | reached {r['reached']} compile {r['compile_s']}s final eval {r['final_eval']} |")
    for k in ("physics", "learner"):
        for n, v in RESULTS.get(k, {}).items():
            print(f"| {k} {n} | {v} |")


if __name__ == "__main__":
    main()
