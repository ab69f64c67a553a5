"""What ``--devices N`` guarantees, measured on 4 forced CPU devices.

Per-seed results are a function of the compiled program, not only of the seed: XLA compiles a different
program for each batch of seeds per device and for each sharding, and those programs round float32
arithmetic differently. What holds, and is tested here:

* the initial state of every seed is bit-identical whatever the seed batch or the device count;
* after one chunk the float leaves of the sharded and the single-device run differ at rounding level only
  (the quick Door-Key preset, 64 PPO iterations: at most 1.3e-5 in any leaf, 4 seeds; the tiny PPO below,
  16 iterations: 6e-8);
* a run with the same seeds and the same device count is bit-identical when repeated in a new process.

What does not hold: equality with the single-device run beyond the first chunks. The rounding differences
flip discrete outcomes (an episode's success, a teacher's choice) within two chunks of the quick preset, and
from there the runs are different samples of the same distribution; at 2e5 interactions per seed (4 seeds,
quick preset) every one of batch 4 on one device, 4 single-seed runs, 2 seeds on each of 2 devices and 1 on
each of 4 ended with other interaction counts, and even the tiny PPO's final states differ after 4 chunks.
Changing the seed list on one device (``--seeds 4`` vs ``--seeds 2`` vs ``--seeds 1``) changes per-seed
results in the same way. (The 384-interaction run of ``test_sharding.py`` agrees in its summary fields
because no rounding difference has flipped an outcome yet.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import hashlib, json, sys
    import jax, jax.numpy as jnp, numpy as np
    from envs_jax import make
    from lsts_jax.config import apply_overrides, preset
    from lsts_jax.curricula.lsts import make_run
    from lsts_jax.spec import parse_spec
    from lsts_jax.driver import seed_sharding

    assert jax.device_count() == 4, jax.devices()
    overrides, chunks, full = json.loads(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "full"
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    cfg = apply_overrides(preset("quick", "doorkey"), overrides)
    run = make_run(cfg, env, params, spec)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(4)])

    def trajectory(devices, chunks):
        sh = seed_sharding(4, devices)
        if sh is None:
            init, chunk, k = jax.jit(jax.vmap(run.init)), jax.jit(jax.vmap(run.chunk)), keys
        else:
            init = jax.jit(jax.vmap(run.init), in_shardings=sh, out_shardings=sh)
            chunk = jax.jit(jax.vmap(run.chunk), in_shardings=sh, out_shardings=sh)
            k = jax.device_put(keys, sh)
        states = [init(k)]
        for _ in range(chunks):
            states.append(chunk(states[-1]))
        return [jax.device_get(s) for s in states]

    def digest(state):
        h = hashlib.sha256()
        for leaf in jax.tree.leaves(state):
            h.update(np.ascontiguousarray(leaf).tobytes())
        return h.hexdigest()

    def float_gap(a, b):
        return max((float(np.max(np.abs(x.astype(np.float64) - y))) for x, y in
                    zip(jax.tree.leaves(a), jax.tree.leaves(b)) if np.issubdtype(x.dtype, np.floating)
                    and np.all(np.isfinite(x)) and np.all(np.isfinite(y))), default=0.0)

    # without "full" the single-device run is only initialised (compiling its chunk too doubles the time)
    one, four = trajectory(1, chunks if full else 0), trajectory(4, chunks)
    out = {"init_equal": digest(one[0]) == digest(four[0]), "digests": [digest(four[-1])]}
    if full:
        out |= {"chunk1_gap": float_gap(one[1], four[1]), "final_equal": digest(one[-1]) == digest(four[-1]),
                "digests": [digest(one[-1]), digest(four[-1])]}
    print("RESULT" + json.dumps(out))
    """
)


def run_script(cache: str, *args: str) -> dict:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
           "JAX_COMPILATION_CACHE_DIR": cache, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    r = subprocess.run([sys.executable, "-c", SCRIPT, *args], capture_output=True, text=True, timeout=1800, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT"))
    return json.loads(line[len("RESULT"):])


def check_claim(tmp_path, overrides: dict, chunks: int, full: bool = True) -> dict:
    args = (json.dumps(overrides), str(chunks), "full" if full else "sharded")
    first = run_script(str(tmp_path / "cache"), *args)
    assert first["init_equal"]
    if full:
        assert first["chunk1_gap"] < 1e-3, first["chunk1_gap"]
    again = run_script(str(tmp_path / "cache"), *args)  # a new process (compiled programs from the cache)
    assert again["digests"] == first["digests"], "a repeated run with the same --devices must be bit-identical"
    return first


#: the sharding test's tiny PPO (8 envs x 8 steps, 16 hidden units): compiles in seconds
TINY = {"ppo.num_envs": 8, "ppo.num_steps": 8, "ppo.update_epochs": 1, "ppo.num_minibatches": 2,
        "ppo.network.hidden": 16, "teacher.episodes_per_step": 8, "teacher.window": 8}


@pytest.mark.slow
def test_sharding_claim_tiny(tmp_path):
    """Tiny PPO, 4 chunks of 16 iterations, sharded over 4 devices; the single-device side is only
    initialised (over a minute on a 2-core CPU, so outside CI: ``test_sharding.py`` and
    ``test_env_sharding.py`` check sharded runs there)."""
    check_claim(tmp_path, {**TINY, "budget": 8 * 8 * 64, "chunk_iterations": 16}, 4, full=False)


@pytest.mark.slow
def test_sharding_claim_tiny_vs_one_device(tmp_path):
    """As above with the single-device run's chunks too (about 2 minutes). At this size the final states
    already differ (measured: 4 chunks of 16 iterations) while the first chunk agrees to 6e-8."""
    out = check_claim(tmp_path, {**TINY, "budget": 8 * 8 * 64, "chunk_iterations": 16}, 4)
    assert out["chunk1_gap"] < 1e-5


@pytest.mark.slow
def test_sharding_claim_quick_preset_short(tmp_path):
    """The quick preset's networks and env batch, 3 chunks of 2 iterations (about 2 minutes)."""
    check_claim(tmp_path, {"budget": 40_000, "chunk_iterations": 2}, 3)


@pytest.mark.slow
def test_sharding_claim_main_job_scale(tmp_path):
    """The README main job's setting with 4 seeds: quick preset, 64-iteration chunks, budget 1e6 per seed."""
    check_claim(tmp_path, {"budget": 1_000_000}, 16)
