"""How often does an untrained policy get a first success on nav's edges from S0?

Runs ``--episodes`` episodes of random actions from the nav start state (the S -> Key1 / S -> Key2 edges'
start) and reports, per horizon, the fraction that picks up key 1 first, key 2 first, or dies in lava first.
Under reach-avoid an S -> Key2 episode fails as soon as key 1 is picked up, so "key 2 first" is the chance
that an edge episode of S -> Key2 succeeds before PPO has learned anything.

Usage: ``python bench/nav_explore.py [--episodes 8192] [--horizons 100 200 400] [--json PATH]``.
Policies: ``uniform`` (all 6 primitives equally likely) and ``forward`` (40 % forward, 5 % backward,
15 % per turn, 20 % pickup, 5 % drop: a crude "directed gait").
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from bench._common import dump_rows, random_policy_args  # noqa: E402
from envs_jax.nav.nav import Nav  # noqa: E402

POLICIES = {
    "uniform": (1 / 6,) * 6,
    "forward": (0.40, 0.05, 0.15, 0.15, 0.20, 0.05),
}


def first_events(env: Nav, episodes: int, horizon: int, probs: tuple[float, ...], seed: int = 0) -> dict:
    """Fractions of random-action episodes whose first event within ``horizon`` steps is key1 / key2 / lava."""
    params = env.default_params
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    p = jnp.asarray(probs, jnp.float32)

    @jax.jit
    def run(key: jax.Array) -> jax.Array:
        k0, k1 = jax.random.split(key)
        _, state = reset(jax.random.split(k0, episodes), params)

        def body(carry, k):
            state, first = carry  # first: 0 none yet, 1 key1, 2 key2, 3 lava (or the episode ended)
            ka, ks = jax.random.split(k)
            action = jax.random.choice(ka, 6, (episodes,), p=p)
            out = step(jax.random.split(ks, episodes), state, action, params)  # 5 or 6 values (gymnax version)
            nxt, done = out[1], out[3]
            event = jnp.where(nxt.carrying == 1, 1, jnp.where(nxt.carrying == 2, 2, jnp.where(done, 3, 0)))
            first = jnp.where(first == 0, event, first)
            return (nxt, first), None

        (_, first), _ = jax.lax.scan(body, (state, jnp.zeros(episodes, jnp.int32)), jax.random.split(k1, horizon))
        return jnp.stack([(first == i).mean() for i in (1, 2, 3)])

    key1, key2, lava = (float(x) for x in run(jax.random.key(seed)))
    return {"horizon": horizon, "episodes": episodes, "key1_first": key1, "key2_first": key2, "lava_first": lava}


def main(argv: list[str] | None = None) -> list[dict]:
    args, names = random_policy_args(__doc__, POLICIES, 8192, [100, 200, 400], argv)
    env = Nav()
    rows = []
    print("| policy | horizon | key 1 first | key 2 first (S->Key2 success) | lava first |")
    print("|---|---:|---:|---:|---:|")
    for name in names:
        for h in args.horizons:
            row = {"policy": name} | first_events(env, args.episodes, h, POLICIES[name])
            rows.append(row)
            print(f"| {name} | {h} | {row['key1_first']:.4f} | {row['key2_first']:.4f} | {row['lava_first']:.4f} |",
                  flush=True)
    dump_rows(args.json, "nav_explore", rows)
    return rows


if __name__ == "__main__":
    main()
