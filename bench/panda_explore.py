"""How often does random exploration touch the cube in PandaPush? (why HER gets no signal early on)

Runs ``--episodes`` panda-gym-length episodes of uniformly random actions (what DDPG+HER's ``random_eps``
part does) and reports the fraction of episodes in which the cube moved by more than 1 cm / 3 cm, and in
which the end effector came within 5 cm of the cube's start. HER relabelling of an episode whose cube never
moved only produces goals the cube already satisfies, so those episodes teach nothing about pushing.

    python bench/panda_explore.py --episodes 96          # CPU: about 2 minutes, most of it compile
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from envs_jax.panda.push import PandaPush  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=96)
    ap.add_argument("--batch", type=int, default=16, help="episodes per jitted call (lax.map on CPU, vmap on GPU)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    env = PandaPush()
    T = env.episode_length

    def episode(key: jax.Array):
        k0, k1 = jax.random.split(key)
        s = env.reset(k0)
        obj0 = s.obs[6:9]

        def body(s, k):
            s2 = env.step(s, jax.random.uniform(k, (3,), minval=-1.0, maxval=1.0))
            return s2, (s2.obs[:3], s2.obs[6:9])

        _, (ee, obj) = jax.lax.scan(body, s, jax.random.split(k1, T))
        moved = jnp.max(jnp.linalg.norm(obj - obj0, axis=-1))
        near = jnp.min(jnp.linalg.norm(ee - obj0, axis=-1))
        return moved, near, jnp.min(ee[:, 2])

    if jax.default_backend() == "cpu":
        batch = jax.jit(lambda k: jax.lax.map(episode, jax.random.split(k, a.batch)))
    else:
        batch = jax.jit(lambda k: jax.vmap(episode)(jax.random.split(k, a.batch)))
    t = time.time()
    out = [tuple(map(np.asarray, batch(jax.random.PRNGKey(i)))) for i in range(max(1, a.episodes // a.batch))]
    moved, near, zmin = (np.concatenate(x) for x in zip(*out, strict=True))
    res = {
        "episodes": int(moved.size),
        "cube_moved_gt_1cm": float((moved > 0.01).mean()),
        "cube_moved_gt_3cm": float((moved > 0.03).mean()),
        "ee_within_5cm_of_cube": float((near < 0.05).mean()),
        "median_min_ee_height_m": float(np.median(zmin)),
        "ee_start": [float(v) for v in np.asarray(env.reset(jax.random.PRNGKey(0)).obs[:3])],
        "seconds": round(time.time() - t, 1),
        "device": str(jax.devices()[0].device_kind),
    }
    print(json.dumps(res, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return res


if __name__ == "__main__":
    main()
