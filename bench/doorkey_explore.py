"""How often does a random policy solve the whole Door-Key task (or its first steps) by chance?

The paper reports 0 success at 5e7 interactions for PPO from scratch, GSRS and Teacher-Student on
Door-Key; ours converge on some seeds. Whether a flat learner can bootstrap depends first on how often an
untrained policy sees the sparse full-task reward in one 500-step episode. This script runs ``--episodes``
random-action episodes of the full task from the start state and reports, per horizon, the fraction that
ever carries a key, opens the door, reaches the goal (= the full-task success and the scratch baseline's
only reward), and dies in lava first.

Usage: ``python bench/doorkey_explore.py [--episodes 65536] [--horizons 100 500] [--json PATH]``.
Policies: ``uniform`` (6 actions equally likely) and ``nodrop`` (uniform over all actions but drop: a
dropped key can be picked up again, so this only removes wasted steps).
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from bench._common import dump_rows, random_policy_args  # noqa: E402
from envs_jax.gridworld.doorkey import DoorKey  # noqa: E402

POLICIES = {
    "uniform": (1 / 6,) * 6,
    "nodrop": (0.2, 0.2, 0.2, 0.2, 0.0, 0.2),
}


def events(env: DoorKey, episodes: int, horizon: int, probs: tuple[float, ...], seed: int = 0) -> dict:
    """Fractions of random-action episodes that within ``horizon`` steps carry a key, open the door, reach
    the goal, or end in lava (episodes end on the goal or in lava; no auto-reset is looked past)."""
    params = env.default_params
    names = env.propositions
    ix = {n: names.index(n) for n in ("Key1", "Key2", "Door", "Goal", "Lava")}
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    labels = jax.vmap(env.labels, in_axes=(0, None))
    p = jnp.asarray(probs, jnp.float32)

    @jax.jit
    def run(key: jax.Array) -> jax.Array:
        k0, k1 = jax.random.split(key)
        _, state = reset(jax.random.split(k0, episodes), params)
        seen0 = jnp.zeros((episodes, len(names)), bool)

        def body(carry, k):
            state, seen, alive = carry
            ka, ks = jax.random.split(k)
            action = jax.random.choice(ka, 6, (episodes,), p=p)
            out = step(jax.random.split(ks, episodes), state, action, params)  # 5 or 6 values (gymnax)
            nxt, done = out[1], out[3]
            lab = labels(nxt, params)
            # labels of the state reached by this step (before the auto-reset that ``done`` triggers)
            lab = jnp.where(done[:, None], _terminal_labels(lab, out, ix, len(names)), lab)
            seen = seen | (lab & alive[:, None])
            return (nxt, seen, alive & ~done), None

        (_, seen, _), _ = jax.lax.scan(body, (state, seen0, jnp.ones(episodes, bool)), jax.random.split(k1, horizon))
        key_any = seen[:, ix["Key1"]] | seen[:, ix["Key2"]]
        return jnp.stack([key_any.mean(), seen[:, ix["Key1"]].mean(), seen[:, ix["Key2"]].mean(),
                          seen[:, ix["Door"]].mean(), seen[:, ix["Goal"]].mean(), seen[:, ix["Lava"]].mean()])

    vals = [float(x) for x in run(jax.random.key(seed))]
    keys = ("any_key", "key1", "key2", "door", "goal", "lava")
    return {"horizon": horizon, "episodes": episodes, **dict(zip(keys, vals, strict=True))}


def _terminal_labels(lab: jax.Array, out: tuple, ix: dict, n: int) -> jax.Array:
    """On a terminating step the returned state is already the next episode's start; within the horizon
    the env terminates only on the goal (reward > 0) or in lava (reward 0), which is all this script needs
    of the lost state."""
    reward = out[2]
    goal = jax.nn.one_hot(ix["Goal"], n, dtype=bool)
    lava = jax.nn.one_hot(ix["Lava"], n, dtype=bool)
    # a goal episode also carried a key and opened the door: those were seen on its earlier steps
    return jnp.where((reward > 0)[:, None], goal[None], lava[None])


def main(argv: list[str] | None = None) -> list[dict]:
    args, names = random_policy_args(__doc__, POLICIES, 65536, [100, 500], argv)
    rows = []
    print("| policy | horizon | a key | key 1 | key 2 | door opened | goal (full task) | lava |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name in names:
        for h in args.horizons:
            env = DoorKey(max_steps_in_episode=h + 1)  # no truncation inside the horizon: done = goal or lava
            row = {"policy": name} | events(env, args.episodes, h, POLICIES[name])
            rows.append(row)
            print(f"| {name} | {h} | {row['any_key']:.4f} | {row['key1']:.4f} | {row['key2']:.4f} | "
                  f"{row['door']:.5f} | {row['goal']:.5f} | {row['lava']:.4f} |", flush=True)
    dump_rows(args.json, "doorkey_explore", rows)
    return rows


if __name__ == "__main__":
    main()
