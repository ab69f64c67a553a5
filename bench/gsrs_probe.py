"""Why does GSRS fail on Door-Key when PPO from scratch, the same learner without the shaping, converges?

GSRS is ``scratch`` plus the potential-based reward gamma * Phi(q') - Phi(q) on the automaton state
(``lsts_jax/curricula/gsrs.py``). This runs the table's GSRS program under several shaping scales
(``shaping_scale`` 0 is exactly ``scratch``) with the settings of the device table call (512 envs per
seed, the quick network, 500-step episodes), and after every chunk it rolls the current stochastic policy
out on fresh episodes and reports what the episodes do:

* ``success``: reached the goal (the full task); ``lava``: ended by an avoided proposition or the env's
  own termination; ``timeout``: still running at the 500-step limit;
* ``key`` / ``door``: the fraction of episodes whose automaton reached a key node / the door node;
* ``len``: mean episode length; ``entropy``: mean policy entropy (nats) over the steps of those episodes;
* ``shaped``: the mean undiscounted shaping return of an episode (the sum of gamma Phi(q') - Phi(q)).

``--terminals zero`` runs the shaping with Phi = 0 after the episode (``FullTaskConfig.shaping_terminal``).

Usage: ``python bench/gsrs_probe.py [--seeds 2] [--budget 2e6] [--scales 1.0,0.0] [--terminals keep,zero]
[--json P]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import dump_rows, print_table  # noqa: E402
from lsts_jax.algorithms import make_algo  # noqa: E402
from lsts_jax.config import load_config  # noqa: E402
from lsts_jax.curricula import gsrs  # noqa: E402


def make_diagnose(run: gsrs.GSRSRun, episodes: int):
    """``diagnose(params, key) -> dict`` of per-episode statistics of the first episode of ``episodes`` envs."""
    horizon = run.config.episode_budget
    step = jax.vmap(run.task_env.step)
    hops = run.arrays.hops_to_accept

    def diagnose(params: Any, key: jax.Array) -> dict[str, jax.Array]:
        k_reset, k_roll = jax.random.split(key)
        obs, es = run._reset(k_reset, episodes)
        edge = jnp.zeros(episodes, jnp.int32)
        z = jnp.zeros(episodes)
        carry0 = (obs, es, jnp.ones(episodes, bool), jnp.full(episodes, hops[0]), z, z, z, z, z, z)

        def one(carry, k):
            obs, es, alive, closest, length, ent, shaped, succ, lava, timeout = carry
            k_act, k_env = jax.random.split(k)
            logits, _ = run.agent.apply(params, obs, edge)
            logp = jax.nn.log_softmax(logits)
            h = -jnp.sum(jnp.exp(logp) * logp, -1)
            action = jax.random.categorical(k_act, logits).astype(jnp.int32)
            obs2, es2, _, done, info = step(jax.random.split(k_env, episodes), es, action)
            a = alive.astype(jnp.float32)
            f = run.shaping(info["node"], info["next_node"], done)  # the run's own reward term
            closest = jnp.where(alive, jnp.minimum(closest, hops[info["next_node"]]), closest)
            ended = alive & done
            s = info["success"]
            out = (obs2, es2, alive & ~done, closest, length + a, ent + a * h, shaped + a * f,
                   succ + (ended & s), lava + (ended & ~s & (info["t"] < horizon)),
                   timeout + (ended & ~s & (info["t"] >= horizon)))
            return out, None

        (_, _, _, closest, length, ent, shaped, succ, lava, timeout), _ = jax.lax.scan(
            one, carry0, jax.random.split(k_roll, horizon))
        return {
            "success": succ.mean(), "lava": lava.mean(), "timeout": timeout.mean(),
            # closest = the fewest hops to F reached: one hop nearer than q0 has a key, 1 hop the door open
            "key": (closest <= hops[0] - 1).mean(), "door": (closest <= 1).mean(),
            "len": length.mean(), "entropy": ent.sum() / jnp.maximum(length.sum(), 1.0), "shaped": shaped.mean(),
        }

    return diagnose


def probe(scale: float, terminal: str, seeds: list[int], budget: int, chunk_iterations: int,
          episodes: int, envs: int = 512) -> list[dict]:
    """Train GSRS at ``scale`` with ``shaping_terminal=terminal`` on all seeds (vmapped); one row per chunk
    with the diagnostics (seed means)."""
    from envs_jax.gridworld.doorkey import DoorKey
    from lsts_jax.spec import parse_spec

    overrides = {"budget": budget, "ppo.num_envs": envs, "shaping_scale": scale, "shaping_terminal": terminal,
                 "chunk_iterations": chunk_iterations}
    cfg = load_config("gsrs", "doorkey", "quick", overrides)
    env = DoorKey()
    run = make_algo("gsrs", cfg, env, env.default_params, parse_spec(env.default_spec))
    init = jax.jit(jax.vmap(run.init))
    chunk = jax.jit(jax.vmap(run.chunk))
    running = jax.jit(jax.vmap(run.running))
    diag = jax.jit(jax.vmap(make_diagnose(run, episodes)))
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    t0 = time.time()
    s = init(keys)
    rows = []
    while True:
        s = chunk(s)
        k_diag = jax.vmap(jax.random.fold_in, (0, None))(keys, int(s.iteration[0]))
        d = jax.tree.map(np.asarray, diag(s.learner.params, k_diag))
        inter = np.asarray(s.interactions)
        row = {"scale": scale, "terminal": terminal, "interactions": int(inter.mean()),
               "wall_s": round(time.time() - t0, 1), "converged": int(np.asarray(s.done).sum())}
        row.update({k: round(float(v.mean()), 3) for k, v in d.items()})
        row["success_per_seed"] = " ".join(f"{v:.2f}" for v in d["success"])
        print(row, flush=True)
        rows.append(row)
        if not bool(np.asarray(running(s)).any()):  # every seed converged, spent its budget or hit a NaN
            return rows


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--budget", type=float, default=2e6, help="interactions per seed")
    p.add_argument("--scales", default="1.0,0.0", help="comma list of shaping scales (0 = PPO from scratch)")
    p.add_argument("--terminals", default="keep", help="comma list of shaping_terminal values (keep, zero)")
    p.add_argument("--chunk-iterations", type=int, default=8, help="PPO iterations between diagnostics")
    p.add_argument("--episodes", type=int, default=256, help="diagnostic episodes per seed and chunk")
    p.add_argument("--envs", type=int, default=512, help="envs per seed (the device table call's 512)")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    rows = []
    for terminal in a.terminals.split(","):
        for scale in (float(x) for x in a.scales.split(",")):
            rows += probe(scale, terminal, list(range(a.seeds)), int(a.budget), a.chunk_iterations, a.episodes,
                          a.envs)
    cols = ["scale", "terminal", "interactions", "converged", "success", "lava", "timeout", "key", "door", "len",
            "entropy", "shaped", "wall_s"]
    print_table(rows, [(c, c) for c in cols])
    dump_rows(a.json, "gsrs_probe", rows, seeds=a.seeds, budget=int(a.budget), episodes=a.episodes)
    return rows


if __name__ == "__main__":
    main()
