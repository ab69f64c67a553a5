"""How much one PPO iteration of a seed depends on the other seeds vmapped beside it (round-off only).

`lsts table --compact-seeds` steps a subset of the seeds once half have stopped. Every seed's computation
is independent, but XLA may choose other kernels for another batch size; this prints the largest
difference between a subset's state after one `scratch` iteration and the same seeds inside the full batch.

    python bench/batch_roundoff.py --seeds 10 --subset 2,5,7,9 --envs 512
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from envs_jax.registry import make
from lsts_jax import experiment
from lsts_jax.spec import parse_spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--subset", default="2,5,7,9")
    ap.add_argument("--envs", type=int, default=512, help="env batch per seed (lsts table --full-task-envs)")
    args = ap.parse_args()
    idx = np.array([int(i) for i in args.subset.split(",")])
    if idx.min() < 0 or idx.max() >= args.seeds:
        raise SystemExit(f"--subset must index 0..{args.seeds - 1}, got {args.subset}")
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    settings = replace(experiment.Settings.paper(), preset="quick", full_task_envs=args.envs,
                       overrides=(("chunk_iterations", "1"),))
    run, _ = experiment.build("scratch", settings, env, params, spec)
    state = jax.jit(jax.vmap(run._init))(jnp.stack([jax.random.PRNGKey(i) for i in range(args.seeds)]))
    step = jax.jit(jax.vmap(run._chunk))
    full, sub = experiment._take(step(state), idx), step(experiment._take(state, idx))
    diffs = [float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float)))) if np.size(a) else 0.0
             for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(sub), strict=True)]
    print(f"{jax.devices()[0].device_kind}: {args.seeds} seeds x {args.envs} envs, subset {args.subset}: "
          f"max |diff| {max(diffs):.3g}, {sum(d > 0 for d in diffs)} of {len(diffs)} state leaves differ")


if __name__ == "__main__":
    main()
