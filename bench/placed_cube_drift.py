"""Does a cube that has just reached its target stay there by itself? (PandaPush2, CPU is enough.)

A first edge's segment ends at the first step its cube is within 0.05 m of its target, often while the cube
is still sliding. The second edge's reach-avoid test (and, with ``avoid_reward``, its HER reward) counts
the episode as broken as soon as that placed cube leaves the ball, so drift after the hand-over is a
failure no second-edge policy can prevent. This script pushes cube 1 with the env tests' scripted pusher
(``envs_jax.panda.scripted``) from random PandaPush2 resets, at two pushing speeds. From the first step p1
holds it either holds the arm still (zero action) or lifts it straight up, and it reports how often p1 is
lost in the next ``--hold`` steps. ``--after push2`` instead pushes cube 2 with the same controller (it
rises before it flies) for ``--hold`` steps and scores that segment as the second edge's test does
(``tasks.step_outcome`` with the hold: success = p2 while p1 still holds, broken = p1 lost first,
time-out): whether the held second push is feasible for a policy that leaves the placed cube alone.

    python bench/placed_cube_drift.py --episodes 64 --json placed_cube_drift.json
    python bench/placed_cube_drift.py --episodes 32 --after still --substeps 5,10,20   # against the timestep
    python bench/placed_cube_drift.py --episodes 32 --after push2 --hold 50 --substeps 20 --push-steps 0.03
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs_jax.panda.base import CTRL_DT
from envs_jax.panda.push2 import PandaPush2
from envs_jax.panda.scripted import scripted_push_action  # the controller the env tests check

SUCCESS_DISTANCE = 0.05


def run(episodes: int, hold: int, after: str, seed: int, push_step: float, substeps: int = 5,
        iterations: int | None = None) -> dict:
    env = PandaPush2(n_substeps=substeps, solver_iterations=iterations)
    lift = jnp.array([0.0, 0.0, 1.0]) if after == "lift" else jnp.zeros(3)

    def episode(key: jax.Array):
        def body(carry, _):
            s, placed_at, t = carry
            a, d = env.edge_goal_from_goals(s.info["achieved_goal"][None], s.info["desired_goal"][None], 0)
            push = scripted_push_action(s.obs[None, :3], a, d, push_step)[0]
            a2, d2 = env.edge_goal_from_goals(s.info["achieved_goal"][None], s.info["desired_goal"][None], 1)
            push2 = scripted_push_action(s.obs[None, :3], a2, d2, push_step)[0]
            placed = placed_at >= 0
            s = env.step(s, jnp.where(placed, push2 if after == "push2" else lift, push))
            labels = env.labels(s)
            p1 = labels[0]
            placed_at = jnp.where(~placed & p1, t, placed_at)
            a, d = env.edge_goal_from_goals(s.info["achieved_goal"][None], s.info["desired_goal"][None], 0)
            dist = jnp.linalg.norm(a[0] - d[0])
            return (s, placed_at, t + 1), (p1, labels[1], dist, a[0, :2])

        s = env.reset(key)
        (_, placed_at, _), (p1, p2, dist, xy) = jax.lax.scan(body, (s, jnp.int32(-1), jnp.int32(0)), None,
                                                             env.episode_length + hold)
        return placed_at, p1, p2, dist, xy

    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    t0 = time.time()
    out = jax.jit(lambda ks: jax.lax.map(episode, ks))(keys)  # lax.map: CPU-fast MJX
    placed_at, p1, p2, dist, xy = (np.asarray(x) for x in out)
    speed = np.linalg.norm(np.diff(xy, axis=1), axis=-1) / CTRL_DT  # cube 1's xy speed, m/s [episodes, T - 1]
    seconds = time.time() - t0
    rows = []
    for i in np.flatnonzero((placed_at >= 0) & (placed_at < env.episode_length)):
        t = placed_at[i]
        window = slice(t, t + hold + 1)  # the step p1 first held, then `hold` steps of the chosen action
        rows.append({"placed_at": int(t), "lost": bool(not p1[i, window].all()),
                     "dist_at_placing": float(dist[i, t]), "max_dist_after": float(dist[i, window].max()),
                     "final_dist": float(dist[i, t + hold]), "peak_speed_after": float(speed[i, t:t + hold].max()),
                     "second": second_outcome(p1[i, t + 1:t + hold + 1], p2[i, t + 1:t + hold + 1])})
    lost = [r["lost"] for r in rows]
    seconds_ = [r["second"] for r in rows]
    return {
        "after": after, "push_step": push_step, "episodes": episodes, "hold_steps": hold, "seed": seed,
        "placed": len(rows), "placed_fraction": len(rows) / episodes,
        "lost_fraction_of_placed": float(np.mean(lost)) if rows else None,
        "dist_at_placing_median": float(np.median([r["dist_at_placing"] for r in rows])) if rows else None,
        "max_dist_after_median": float(np.median([r["max_dist_after"] for r in rows])) if rows else None,
        "peak_speed_after_median": float(np.median([r["peak_speed_after"] for r in rows])) if rows else None,
        # every episode's fastest cube step before the hold can start (the pushing phase)
        "peak_speed_pushing_median": float(np.median(speed[:, :env.episode_length].max(1))),
        "second_edge": ({k: seconds_.count(k) / len(rows) for k in ("success", "broken", "timeout")}
                        if after == "push2" and rows else None),
        "substeps": substeps, "solver_iterations": iterations,
        "seconds_incl_compile": seconds, "rows": rows,
    }


def second_outcome(p1: np.ndarray, p2: np.ndarray) -> str:
    """The held second edge's outcome over its steps (bool[T] each, from the step after the hand-over): the
    first decisive event, as ``tasks.step_outcome`` with ``hold_reached``: "success" where p2 holds while p1
    still does, "broken" where p1 is lost first (or with p2), else "timeout"."""
    for a, b in zip(p1, p2, strict=True):
        if not a:
            return "broken"
        if b:
            return "success"
    return "timeout"


def _ints(text: str, name: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"{name} takes a comma list of integers, got {text!r}") from None
    if min(vals) < 1:
        raise SystemExit(f"{name} values must be >= 1, got {text!r}")
    return vals


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--hold", type=int, default=10, help="steps after p1 first holds")
    ap.add_argument("--after", default="still,lift",
                    help="comma list of still (zero action), lift (+z), push2 (push cube 2, scored as the held edge)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--push-steps", default="0.03,0.01", help="comma list: pusher speed, m per 0.04 s step")
    ap.add_argument("--substeps", default="5", help="physics steps per 0.04 s, comma list (5 = 8 ms; 20 = 2 ms)")
    ap.add_argument("--iterations", default=None, help="comma list: solver iterations (default: the MJCF's 4)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    modes = args.after.split(",")
    bad = [m for m in modes if m not in ("still", "lift", "push2")]
    if bad or args.episodes < 1 or args.hold < 1:
        ap.error(f"--after takes still, lift, push2 (got {bad}); --episodes and --hold must be >= 1")
    steps = [float(x) for x in args.push_steps.split(",")]
    subs = _ints(args.substeps, "--substeps")
    iters = [None] if args.iterations is None else _ints(args.iterations, "--iterations")
    out = [run(args.episodes, args.hold, m, args.seed, v, n, it)
           for n in subs for it in iters for v in steps for m in modes]
    print("| physics (timestep, iterations) | push speed | after p1 | episodes | p1 reached | lost within hold "
          "| dist at placing (median) | peak cube speed after placing (median) | peak cube speed pushing (median) |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for r in out:
        its = "4 (MJCF)" if r["solver_iterations"] is None else str(r["solver_iterations"])
        cells = [f"{CTRL_DT / r['substeps'] * 1000:g} ms, {its}", f"{r['push_step'] / CTRL_DT:.2f} m/s",
                 f"{r['after']} ({r['hold_steps']} steps)", str(r["episodes"]), f"{r['placed_fraction']:.2f}"]
        for k, fmt in (("lost_fraction_of_placed", ".2f"), ("dist_at_placing_median", ".3f"),
                       ("peak_speed_after_median", ".2f"), ("peak_speed_pushing_median", ".2f")):
            cells.append("-" if r[k] is None else format(r[k], fmt))
        print("| " + " | ".join(cells) + " |")
    for r in out:
        if r["second_edge"] is not None:
            print(f"scripted push of cube 2 after p1, {CTRL_DT / r['substeps'] * 1000:g} ms, {r['placed']} placed "
                  f"episodes, {r['hold_steps']} steps, scored as the held edge: "
                  + ", ".join(f"{k} {v:.2f}" for k, v in r["second_edge"].items()))
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            json.dump({"jax": jax.__version__, "device": str(jax.devices()[0]), "runs": out}, f, indent=1)


if __name__ == "__main__":
    main()
