"""Completion-ordered vs start-ordered success windows on Teacher-Student's Goal task (issue 6's anomaly).

In the H100 table two TSCL seeds passed the Goal test at ~4e5 interactions and then evaluated at 0.20 and
0.26. This runs TSCL with the table's settings (quick preset, 512 envs per seed, 500-step episodes) in small
chunks and, on the same states, applies both convergence tests after every chunk: the teacher's ring in
completion order and ``lsts_jax.cohorts`` in start order. Where the completion test first passes, the
Goal policy is evaluated on 100 fresh episodes; the run goes on until the start test passes (evaluated
too) or the budget ends. Training itself does not depend on the test (only the stop does), so both columns
describe one trajectory.

    python bench/window_bias.py --seeds 0 1 2 3 --budget 8e5 --json bench/cpu_session8/window_bias.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import dump_rows  # noqa: E402
from envs_jax.registry import make  # noqa: E402
from lsts_jax import cohorts, experiment  # noqa: E402
from lsts_jax import teacher as teacher_lib  # noqa: E402
from lsts_jax.curricula import tscl  # noqa: E402
from lsts_jax.spec import parse_spec


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--budget", type=float, default=8e5)
    p.add_argument("--envs", type=int, default=512)
    p.add_argument("--chunk", type=int, default=2, help="PPO iterations between the tests")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.budget < 1 or a.envs < 1 or a.chunk < 1 or len(set(a.seeds)) != len(a.seeds):
        p.error(f"--budget, --envs and --chunk must be >= 1 and --seeds distinct, got budget={a.budget}, "
                f"envs={a.envs}, chunk={a.chunk}, seeds={a.seeds}")
    env_name = "doorkey"
    env, params = make(env_name)
    spec = parse_spec(env.default_spec)
    settings = experiment.Settings("quick", int(a.budget), 40_000, full_task_envs=a.envs)
    cfg = replace(experiment.algo_config("tscl", settings, env_name), chunk_iterations=a.chunk, window_order="start")
    run = tscl.make_run(cfg, env, params, spec)
    target, tc = run.target, cfg.target_config
    keys = jnp.stack([jax.random.PRNGKey(s) for s in a.seeds])
    state = jax.jit(jax.vmap(run._init))(keys)
    chunk = jax.jit(jax.vmap(run._chunk))
    evaluate = jax.jit(jax.vmap(run.make_evaluate(100)))
    tests = jax.jit(jax.vmap(lambda s: (
        teacher_lib.converged(s.teacher, target, tc), teacher_lib.success_rate(s.teacher, tc)[target],
        *[x[target] for x in cohorts.window_rate(s.cohorts, cfg.window)])))
    def evals(st):
        return np.asarray(evaluate(st, jax.random.split(jax.random.PRNGKey(99), len(a.seeds))))

    rows = {s: {"seed": s} for s in a.seeds}
    t0 = time.time()
    while True:
        state = chunk(state)
        comp_conv, comp_rate, start_rate, start_n = map(np.asarray, tests(state))
        inter = np.asarray(state.interactions)
        ev = None
        for i, s in enumerate(a.seeds):
            r = rows[s]
            if comp_conv[i] and "completion" not in r:
                ev = evals(state) if ev is None else ev
                r["completion"] = {"interactions": int(inter[i]), "window_rate": float(comp_rate[i]),
                                   "eval_success": float(ev[i]), "start_window_rate": float(start_rate[i]),
                                   "start_window_episodes": float(start_n[i])}
                print(f"seed {s}: completion test passes at {inter[i]:,} (window {comp_rate[i]:.2f}); eval "
                      f"{ev[i]:.2f}; start window {start_rate[i]:.2f} over {start_n[i]:.0f}", flush=True)
        conv = np.asarray(state.converged_at) >= 0
        for i, s in enumerate(a.seeds):
            if conv[i] and "start" not in rows[s]:
                ev = evals(state) if ev is None else ev
                rows[s]["start"] = {"interactions": int(state.converged_at[i]), "window_rate": float(start_rate[i]),
                                    "eval_success": float(ev[i])}
                print(f"seed {s}: start test passes at {int(state.converged_at[i]):,} (window "
                      f"{start_rate[i]:.2f} over {start_n[i]:.0f}); eval {ev[i]:.2f}", flush=True)
        if (conv | (inter >= a.budget)).all():
            break
    ev = evals(state)
    for i, s in enumerate(a.seeds):
        rows[s]["end"] = {"interactions": int(inter[i]), "eval_success": float(ev[i]),
                          "completion_window_rate": float(comp_rate[i]), "start_window_rate": float(start_rate[i])}
    extra = {"jax": jax.__version__, "envs": a.envs, "budget": int(a.budget), "chunk_iterations": a.chunk,
             "wall_s": round(time.time() - t0, 1)}
    out = list(rows.values())
    print(json.dumps(out, indent=1))
    dump_rows(a.json, "window_bias", out, **extra)
    return {**extra, "rows": out}


if __name__ == "__main__":
    main()
