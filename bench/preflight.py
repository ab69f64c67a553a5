"""Trace the device calls' programs on the CPU before spending device time on them.

Device time is scarce (30 minutes a session, often less once failed starts are paid for), and a config
error found on the GPU costs a whole call. This builds every program that `bench/device.sh g` and `k`
run, with their exact settings, and traces its init and one chunk with `jax.eval_shape` (no XLA compile,
no FLOPs), so a bad override, a shape error or a tracing error shows here. It also prints the size of
each run state (all seeds), i.e. the device memory the carried state needs.

    python bench/preflight.py                       # the prepared calls (table rows, Push, PandaPush2)
    python bench/preflight.py --parts push,push2 --push-envs 304 --push2-envs 152 --push2-seeds 2
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import csv_strs, dump_rows, print_table  # noqa: E402

PARTS = ("table", "push", "push2")


def state_bytes(tree: Any) -> int:
    """Bytes of a pytree of ShapeDtypeStructs (or arrays)."""
    return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def trace(name: str, init: Callable, chunk: Callable, keys: jax.Array) -> dict[str, Any]:
    """eval_shape of init(keys) and chunk(state); prints and returns a row with the state size and trace time."""
    t = time.time()
    try:
        state = jax.eval_shape(init, keys)
        jax.eval_shape(chunk, state)
        row = {"program": name, "ok": True, "state_MiB": round(state_bytes(state) / 2**20, 1)}
    except Exception as e:  # noqa: BLE001 - reported as the row's result
        row = {"program": name, "ok": False, "error": f"{type(e).__name__}: {e}"[:300]}
    row["trace_s"] = round(time.time() - t, 1)
    print(row, flush=True)
    return row


def trace_seeds(name: str, run: Any, seeds: int) -> dict[str, Any]:
    """``trace`` of a run object's seed-vmapped ``_init`` and ``_chunk``, as ``lsts train`` / ``table`` jit them."""
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(seeds)])
    return trace(name, jax.vmap(run._init), jax.vmap(run._chunk), keys)


def baselines_updates(num_envs: int) -> int:
    """Updates per cycle at ``num_envs`` envs with baselines' ratio (38 envs, 40 updates): device.sh k's rule."""
    return num_envs * 40 // 38


def table_plan(algos: str, seeds: int, full_envs: int, dirl_envs: int) -> tuple[list[str], list[int], Any]:
    """What `lsts table --env doorkey --preset quick --seeds N --full-task-envs F --dirl-envs D --algos A` runs
    (device.sh g), built and validated by the table command's own ``cli.table_plan``."""
    from lsts_jax.cli import build_parser
    from lsts_jax.cli import table_plan as cli_table_plan

    args = build_parser().parse_args(["table", "--env", "doorkey", "--preset", "quick", "--seeds", str(seeds),
                                      "--full-task-envs", str(full_envs), "--dirl-envs", str(dirl_envs),
                                      "--algos", algos])
    return cli_table_plan(args)


def table_rows(algos: list[str], seeds: list[int], settings: Any) -> list[dict[str, Any]]:
    """A trace of every table row's seed-vmapped program."""
    from envs_jax.registry import make
    from lsts_jax.experiment import build
    from lsts_jax.spec import parse_spec

    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    return [trace_seeds(f"table:{algo}", build(algo, settings, env, params, spec)[0], len(seeds)) for algo in algos]


def push_row(num_envs: int) -> dict[str, Any]:
    """`bench/panda_bench.py --stages push` at `device.sh k`'s batch (n_batches = n * 40 / 38, batch 4864)."""
    from bench.panda_bench import PUSH, ddpg_overrides
    from envs_jax.panda.push import PandaPush
    from lsts_jax.agents.ddpg_her import make_trainer

    cfg = ddpg_overrides(PUSH, [f"num_envs={num_envs}", f"n_batches={baselines_updates(num_envs)}",
                                "batch_size=4864"])
    tr = make_trainer(PandaPush(), cfg)
    return trace(f"push:{num_envs}", tr.init, lambda c: tr.run(c, cfg.eval_every), jax.random.PRNGKey(0))


def push2_row(num_envs: int, seeds: int) -> dict[str, Any]:
    """`lsts train --env panda_push2 --algo lsts --preset paper` at `device.sh k`'s batch."""
    from envs_jax.registry import make
    from lsts_jax.config import apply_overrides, parse_set_args, preset
    from lsts_jax.curricula import lsts_her
    from lsts_jax.spec import parse_spec

    env, params = make("panda_push2")
    spec = parse_spec(env.default_spec)
    spec.validate(env.propositions)
    sets = [f"ddpg.num_envs={num_envs}", f"ddpg.n_batches={baselines_updates(num_envs)}"]
    cfg = apply_overrides(preset("paper", "panda_push2"), parse_set_args(sets))
    return trace_seeds(f"push2:{num_envs}x{seeds}", lsts_her.make_run(cfg, env, params, spec), seeds)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {', '.join(PARTS)}")
    p.add_argument("--algos", default="lsts,lsts_ct,scratch,qrm,dirl_c,dirl,tscl,gsrs")
    p.add_argument("--seeds", type=int, default=10, help="table seeds")
    p.add_argument("--full-task-envs", type=int, default=512)
    p.add_argument("--dirl-envs", type=int, default=128)
    p.add_argument("--push-envs", type=int, default=304)
    p.add_argument("--push2-envs", type=int, default=152)
    p.add_argument("--push2-seeds", type=int, default=2)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    parts = csv_strs(a.parts)
    bad = [x for x in parts if x not in PARTS]
    if bad:
        p.error(f"--parts: unknown {', '.join(bad)}; allowed: {', '.join(PARTS)}")
    from lsts_jax.cli import CLIError

    try:
        plan = table_plan(a.algos, a.seeds, a.full_task_envs, a.dirl_envs)
    except CLIError as e:
        p.error(str(e))
    for name in ("push_envs", "push2_envs", "push2_seeds"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    rows: list[dict[str, Any]] = []
    if "table" in parts:
        rows += table_rows(*plan)
    if "push" in parts:
        rows.append(push_row(a.push_envs))
    if "push2" in parts:
        rows.append(push2_row(a.push2_envs, a.push2_seeds))
    print_table(rows, [("program", "program"), ("ok", "traced"), ("state_MiB", "state MiB"), ("trace_s", "trace s")])
    for r in rows:
        if not r["ok"]:
            print(f"{r['program']}: {r['error']}")
    dump_rows(a.json, "preflight", rows, config=vars(a))
    return rows


if __name__ == "__main__":
    rows = main()
    sys.exit(0 if all(r["ok"] for r in rows) else 1)
