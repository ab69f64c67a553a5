"""Session 31's ad-hoc check behind bench/RESULTS.md: placed-cube loss against MJX substeps and iterations.

    python bench/cpu_session31/drift_physics.py SUBSTEPS ITERATIONS PUSH_STEP_M   # e.g. 20 4 0.01

32 PandaPush2 resets, the scripted pusher on cube 1 at PUSH_STEP_M per 0.04 s step, then the arm held still
for 10 steps from the first step p1 holds (as bench/placed_cube_drift.py, with the physics knobs).
"""

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs_jax.panda.push2 import PandaPush2
from envs_jax.panda.scripted import scripted_push_action

sub, its, v = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
env = PandaPush2(n_substeps=sub)
env.mj_model.opt.iterations = its
env._m = mjx.put_model(env.mj_model)


def episode(key):
    def body(c, _):
        s, pa, t = c
        a, d = env.edge_goal_from_goals(s.info["achieved_goal"][None], s.info["desired_goal"][None], 0)
        push = scripted_push_action(s.obs[None, :3], a, d, v)[0]
        placed = pa >= 0
        s = env.step(s, jnp.where(placed, jnp.zeros(3), push))
        p1 = env.labels(s)[0]
        pa = jnp.where(~placed & p1, t, pa)
        a, d = env.edge_goal_from_goals(s.info["achieved_goal"][None], s.info["desired_goal"][None], 0)
        return (s, pa, t + 1), (a[0], d[0], p1)

    s = env.reset(key)
    (_, pa, _), out = jax.lax.scan(body, (s, jnp.int32(-1), jnp.int32(0)), None, 60)
    return pa, out


t0 = time.time()
keys = jax.random.split(jax.random.PRNGKey(0), 32)
pa, (a, d, p1) = jax.jit(lambda ks: jax.lax.map(episode, ks))(keys)
pa, a, d, p1 = map(np.asarray, (pa, a, d, p1))
vel = np.linalg.norm(np.diff(a[..., :2], axis=1), axis=-1) / 0.04  # cube xy speed per step [32, 59]
lost, spd, zmax, n = [], [], [], 0
for i in range(32):
    t = pa[i]
    if t < 0 or t >= 50:
        continue
    n += 1
    lost.append(not p1[i, t:t + 11].all())
    spd.append(vel[i, t:t + 10].max())
    zmax.append(a[i, t:t + 11, 2].max())
print(f"substeps {sub} iterations {its} push {v / 0.04:.2f} m/s: placed {n}/32 lost {np.mean(lost):.2f} "
      f"max cube speed after placing (median) {np.median(spd):.2f} m/s, cube z max (median) {np.median(zmax):.3f}; "
      f"max cube speed over all pushing steps (median over eps) {np.median(vel[:, :50].max(1)):.2f}  "
      f"{time.time() - t0:.0f}s", flush=True)
