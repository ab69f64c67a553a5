"""How often does an untrained policy get a first success on nav's edges?

Runs ``--episodes`` episodes of random actions from the nav start state (the S -> Key1 / S -> Key2 edges'
start) and reports, per horizon, the fraction that picks up key 1 first, key 2 first, or dies in lava first.
Under reach-avoid an S -> Key2 episode fails as soon as key 1 is picked up, so "key 2 first" is the chance
that an edge episode of S -> Key2 succeeds before PPO has learned anything. The same for the two Goal
edges, from the env's typical state after each key (``reset_to_props``: at the key, carrying it): the
fraction that reaches the goal before lava.

Usage: ``python bench/nav_explore.py [--layout compact|long] [--episodes 8192] [--horizons 100 200 400]
[--json PATH]``.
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
from envs_jax.nav.nav import LAYOUTS, Nav  # noqa: E402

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


def goal_rate(env: Nav, key: int, episodes: int, horizon: int, probs: tuple[float, ...], seed: int = 0) -> float:
    """Fraction of random-action episodes from the state after key ``key`` (1 or 2: at it, carrying it) that
    reach the goal within ``horizon`` steps before entering lava (the Key -> Goal edge's success)."""
    params = env.default_params
    seen = jnp.asarray([key == 1, key == 2, False, False])
    p = jnp.asarray(probs, jnp.float32)
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
    goal, lava = env.propositions.index("Goal"), env.propositions.index("Lava")

    @jax.jit
    def run(k: jax.Array) -> jax.Array:
        k0, k1 = jax.random.split(k)
        _, state = jax.vmap(env.reset_to_props, in_axes=(0, None, None))(jax.random.split(k0, episodes), params, seen)

        def body(carry, k):
            state, first = carry  # 0 none yet, 1 goal, 2 lava
            ka, ks = jax.random.split(k)
            action = jax.random.choice(ka, 6, (episodes,), p=p)
            nxt = step(jax.random.split(ks, episodes), state, action, params)[1]
            lab = jax.vmap(env.labels, in_axes=(0, None))(nxt, params)
            event = jnp.where(lab[:, goal], 1, jnp.where(lab[:, lava], 2, 0))
            return (nxt, jnp.where(first == 0, event, first)), None

        (_, first), _ = jax.lax.scan(body, (state, jnp.zeros(episodes, jnp.int32)), jax.random.split(k1, horizon))
        return (first == 1).mean()

    return float(run(jax.random.key(seed)))


def main(argv: list[str] | None = None) -> list[dict]:
    import argparse

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--layout", default="compact", choices=sorted(LAYOUTS))
    known, rest = pre.parse_known_args(argv)
    args, names = random_policy_args(__doc__, POLICIES, 8192, [100, 200, 400], rest)
    env = Nav(layout=known.layout)
    rows = []
    print(f"layout {known.layout}")
    print("| policy | horizon | key 1 first | key 2 first (S->Key2 success) | lava first | Key2->Goal | Key1->Goal |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in names:
        for h in args.horizons:
            row = {"policy": name, "layout": known.layout} | first_events(env, args.episodes, h, POLICIES[name])
            row |= {f"key{k}_goal": goal_rate(env, k, args.episodes, h, POLICIES[name]) for k in (2, 1)}
            rows.append(row)
            print(f"| {name} | {h} | {row['key1_first']:.4f} | {row['key2_first']:.4f} | {row['lava_first']:.4f} | "
                  f"{row['key2_goal']:.4f} | {row['key1_goal']:.4f} |", flush=True)
    dump_rows(args.json, "nav_explore", rows)
    return rows


if __name__ == "__main__":
    main()
