"""Seeds sharded over a device mesh give the same results as the single-device run (4 forced CPU devices)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    from envs_jax import make
    from lsts_jax import teacher as teacher_lib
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
    spec = parse_spec(env.default_spec)
    out = {}
    for devices in (1, 4):
        s = train(make_algo("lsts", cfg, env, params, spec), seeds=[0, 1, 2, 3], env_name="doorkey",
                  eval_episodes=8, progress=False, devices=devices)
        out[devices] = {"seeds": s["seeds"], "used": s["devices_used"]}
    try:
        train(make_algo("lsts", cfg, env, params, spec), seeds=[0, 1, 2], devices=4, progress=False)
    except ValueError as e:
        out["error"] = str(e)
    print("RESULT" + json.dumps(out))
    """
)


def test_sharded_seeds_equal_single_device():
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT"))
    out = json.loads(line[len("RESULT"):])
    assert out["1"]["used"] == 1 and out["4"]["used"] == 4
    for a, b in zip(out["1"]["seeds"], out["4"]["seeds"], strict=True):
        assert a["interactions"] == b["interactions"]
        assert a["edge_interactions"] == b["edge_interactions"]
        assert a["learned_edges"] == b["learned_edges"] and a["discarded_edges"] == b["discarded_edges"]
        assert abs(a["success_rate"] - b["success_rate"]) < 1e-6
    assert "cannot be split evenly over 4 devices" in out["error"]
