"""One seed's env batch split over devices (``--env-shards``), measured on 4 forced CPU devices.

Splitting the env axis changes the order of the float32 sums (each device sums its share of a minibatch's
loss and GSPMD all-reduces the partial sums), so the sharded program rounds differently from the
one-device one. Within a chunk the difference stays at rounding level, and the discrete outcomes (episode
ends, successes, the teacher's choices) agree; later, an ulp difference can flip an outcome (an action
sampled from a categorical on the boundary) and the runs become different samples of the same
distribution, which is why only the first chunks are compared, and only up to a tolerance.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

FAST = textwrap.dedent(
    """
    import json, re
    import jax, numpy as np
    from envs_jax import make
    from lsts_jax import distributed as dist, teacher as teacher_lib
    from lsts_jax.agents.networks import NetworkConfig
    from lsts_jax.agents.ppo import PPOConfig
    from lsts_jax.curricula.lsts import LSTSConfig
    from lsts_jax.spec import parse_spec
    from lsts_jax.algorithms import make_algo

    cfg = LSTSConfig(
        ppo=PPOConfig(num_envs=8, num_steps=4, update_epochs=1, num_minibatches=1, network=NetworkConfig(hidden=8)),
        teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8), budget=10_000, chunk_iterations=2)
    env, params = make("doorkey")
    algo = make_algo("lsts", cfg, env, params, parse_spec(env.default_spec))
    keys = np.stack([np.asarray(jax.random.PRNGKey(0))])
    one = jax.jit(jax.vmap(algo.chunk))(jax.jit(jax.vmap(algo.init))(keys))
    mesh = dist.make_mesh(1, 4, 4, 8)
    k = dist.global_array(keys, dist.seed_sharding(mesh))
    sh = dist.state_shardings(jax.eval_shape(jax.vmap(algo.init), k), mesh)
    with dist.env_axis(mesh):
        st = jax.jit(jax.vmap(algo.init), out_shardings=sh)(k)
        step = jax.jit(jax.vmap(algo.chunk), in_shardings=(sh,), out_shardings=sh).lower(st).compile()
    four = step(st)
    diff, same_ints = 0.0, True
    for a, b in zip(jax.tree.leaves(dist.to_host(one)), jax.tree.leaves(dist.to_host(four)), strict=True):
        if np.issubdtype(a.dtype, np.floating):
            diff = max(diff, float(np.max(np.abs(a.astype(np.float64) - b), initial=0.0)))
        else:
            same_ints &= bool(np.array_equal(a, b))
    # per-device shapes of every matmul: with the batch split, none sees all 32 samples of a minibatch
    dots = re.findall(r"f32\\[([0-9,]+)\\]\\{[0-9,]+\\} dot\\(", step.as_text())
    print("RESULT" + json.dumps({"diff": diff, "ints": same_ints, "obs": str(four.envs.obs.sharding.spec),
                                 "all_reduce": "all-reduce" in step.as_text(), "dots": len(dots),
                                 "full_batch_dots": sum("32" in d.split(",") for d in dots)}))
    """
)


def test_env_shards_one_chunk_to_float_tolerance():
    """One seed's 8 envs over 4 devices, two PPO iterations: every integer leaf equal, floats to 1e-5."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    r = subprocess.run([sys.executable, "-c", FAST], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT"))[len("RESULT"):])
    assert "envs" in out["obs"] and out["all_reduce"]
    assert out["dots"] > 0 and out["full_batch_dots"] == 0, out  # the shuffled minibatches stay split
    assert out["ints"] and out["diff"] < 1e-5, out


SCRIPT = textwrap.dedent(
    """
    import json
    import jax, numpy as np
    from envs_jax import make
    from lsts_jax import distributed as dist, teacher as teacher_lib
    from lsts_jax.agents.networks import NetworkConfig
    from lsts_jax.agents.ppo import PPOConfig
    from lsts_jax.curricula.lsts import LSTSConfig
    from lsts_jax.spec import parse_spec
    from lsts_jax.algorithms import make_algo
    from lsts_jax.driver import train

    assert jax.device_count() == 4, jax.devices()
    cfg = LSTSConfig(
        ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
        teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8), budget=8 * 8 * 6, chunk_iterations=3)
    env, params = make("doorkey")
    algo = make_algo("lsts", cfg, env, params, parse_spec(env.default_spec))
    out = {}
    for name, devices, shards in (("one", 1, 1), ("envs4", 4, 4), ("seeds2_envs2", 4, 2)):
        s, st = train(algo, seeds=[0, 1], eval_episodes=8, progress=False, devices=devices, env_shards=shards,
                      max_chunks=1, return_state=True, checkpoint=False)
        leaves = {jax.tree_util.keystr(p): np.asarray(x, np.float64).ravel().tolist()
                  for p, x in jax.tree_util.tree_flatten_with_path(st)[0] if np.issubdtype(x.dtype, np.floating)}
        ints = {jax.tree_util.keystr(p): np.asarray(x).astype(np.int64).ravel().tolist()
                for p, x in jax.tree_util.tree_flatten_with_path(st)[0] if not np.issubdtype(x.dtype, np.floating)}
        out[name] = {"used": s["devices_used"], "shards": s["env_shards"], "floats": leaves, "ints": ints}
    # the compiled chunk of the envs4 layout: env leaves split, gradient partial sums all-reduced
    mesh = dist.make_mesh(2, 4, 4, 8)
    keys = dist.global_array(np.stack([jax.random.PRNGKey(s) for s in (0, 1)]), dist.seed_sharding(mesh))
    sh = dist.state_shardings(jax.eval_shape(jax.vmap(algo.init), keys), mesh)
    out["obs_spec"] = [str(a) for a in sh.envs.obs.spec]
    with dist.env_axis(mesh):
        st = jax.jit(jax.vmap(algo.init), out_shardings=sh)(keys)
        hlo = jax.jit(jax.vmap(algo.chunk), in_shardings=(sh,), out_shardings=sh).lower(st).compile().as_text()
    out["all_reduce"] = "all-reduce" in hlo
    errors = []
    for devices, shards in ((4, 3), (2, 4)):
        try:
            dist.make_mesh(2, devices, shards, 8)
        except ValueError as e:
            errors.append(str(e))
    try:
        dist.make_mesh(2, 4, 4, 6)
    except ValueError as e:
        errors.append(str(e))
    out["errors"] = errors
    print("RESULT" + json.dumps(out))
    """
)


@pytest.mark.slow
def test_env_sharding_matches_one_device_for_a_chunk():
    """Through ``train``: 2 seeds, one chunk, env shards 4 and seeds 2 x env shards 2 against one device."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT"))[len("RESULT"):])
    assert (out["envs4"]["used"], out["envs4"]["shards"]) == (4, 4)
    assert (out["seeds2_envs2"]["used"], out["seeds2_envs2"]["shards"]) == (4, 2)
    assert out["obs_spec"][:2] == ["seeds", "envs"] and out["all_reduce"]
    ref = out["one"]
    for name in ("envs4", "seeds2_envs2"):
        # integers (interactions, edge counts, episode counters, the log's edges, env states) agree exactly
        assert out[name]["ints"] == ref["ints"], name
        for path, a in ref["floats"].items():  # the learning curve and parameters to float32 tolerance
            b = out[name]["floats"][path]
            assert max((abs(x - y) for x, y in zip(a, b, strict=True)), default=0.0) < 1e-4, (name, path)
    assert "env_shards must be a positive divisor of devices=4" in out["errors"][0]
    assert "env_shards must be a positive divisor of devices=2" in out["errors"][1]
    assert "num_envs=6 cannot be split evenly over env_shards=4" in out["errors"][2]
