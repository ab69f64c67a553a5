"""``lsts train`` over 2 processes (``jax.distributed`` on localhost, gloo CPU collectives) against the
one-process run of the same 4 seeds on the same layout: 4 devices, one seed each (2 forced CPU devices per
process vs 4 in one process).

Each device runs the same per-device program in both runs (GSPMD partitions the same global program over
the same mesh shape), so the per-seed summaries agree; the test compares the fields that cannot depend on
anything else (interactions, edge counts, learned / discarded edges, success rates) and states so. A
``--resume`` of the finished multi-process run restores orbax's multi-process checkpoint into the global
arrays (checksum verified) and must report the same per-seed results again. Only process 0 writes
summary.json; process 1 prints that it is not the writer.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import pytest

TINY = ["--set", "ppo.num_envs=8", "--set", "ppo.num_steps=8", "--set", "ppo.update_epochs=1",
        "--set", "ppo.num_minibatches=2", "--set", "ppo.network.hidden=16", "--set", "teacher.episodes_per_step=8",
        "--set", "teacher.window=8", "--set", "budget=384", "--set", "chunk_iterations=3"]
FIELDS = ("seed", "interactions", "edge_interactions", "learned_edges", "discarded_edges", "success_rate",
          "success_rate_greedy")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lsts(args: list[str], devices_per_process: int) -> subprocess.Popen:
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices_per_process}"}
    return subprocess.Popen([sys.executable, "-m", "lsts_jax.cli", "train", "--seeds", "4", "--devices", "all",
                             "--eval-episodes", "8", "--no-progress", *TINY, *args],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def two_processes(out: str, extra: list[str] = ()) -> None:
    port = free_port()
    procs = [lsts(["--out", out, "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                   "--process-id", str(i), *extra], 2) for i in range(2)]
    for p in procs:
        stdout, stderr = p.communicate(timeout=900)
        assert p.returncode == 0, stderr[-3000:]


def per_seed(path: str) -> list[dict]:
    with open(os.path.join(path, "summary.json")) as f:
        s = json.load(f)
    assert s["devices_used"] == 4
    return [{k: e[k] for k in FIELDS} for e in s["seeds"]], s["processes"]


@pytest.mark.slow
def test_two_processes_equal_one_process(tmp_path):
    one = lsts(["--out", str(tmp_path / "one")], 4)
    _, stderr = one.communicate(timeout=900)
    assert one.returncode == 0, stderr[-3000:]
    two_processes(str(tmp_path / "two"))
    ref, n_ref = per_seed(str(tmp_path / "one"))
    got, n_got = per_seed(str(tmp_path / "two"))
    assert (n_ref, n_got) == (1, 2)
    assert got == ref
    steps = sorted(os.listdir(tmp_path / "two" / "checkpoints"))
    assert steps and all(s.isdigit() for s in steps)
    os.remove(tmp_path / "two" / "summary.json")
    two_processes(str(tmp_path / "two"), ["--resume"])  # restores the 2-process checkpoint, re-evaluates
    again, _ = per_seed(str(tmp_path / "two"))
    assert again == ref


def test_coordinator_flags_are_validated():
    from lsts_jax import distributed

    for args, msg in (((None, 2, 0), "need a coordinator"), (("127.0.0.1:1", None, 0), "needs num_processes"),
                      (("localhost", 2, 0), "HOST:PORT"), (("127.0.0.1:1", 2, 2), "process_id must be in 0..1")):
        with pytest.raises(ValueError, match=msg):
            distributed.initialize(*args)
    assert distributed.initialize() is False and distributed.is_writer()


PROCESS = """
import json, sys
import jax, numpy as np
from lsts_jax import distributed as dist
from lsts_jax.checkpoint import RunCheckpointer

port, pid, ckpt_dir = sys.argv[1], int(sys.argv[2]), sys.argv[3]
assert dist.initialize(f"127.0.0.1:{port}", 2, pid)
mesh = dist.make_mesh(4, "all", 2, 8)
host = np.arange(4 * 8, dtype=np.float32).reshape(4, 8)
x = dist.global_array(host, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("seeds", "envs")))
y = jax.jit(lambda a: a * 2 + a.sum(1, keepdims=True))(x)  # a sum across the env axis: a collective
ckpt = RunCheckpointer(ckpt_dir)
ckpt.save(1, {"y": y}, {"chunks": 1})
back, meta = ckpt.restore({"y": y})
ckpt.close()
print("RESULT" + json.dumps({
    "devices": jax.device_count(), "local": jax.local_device_count(), "mesh": dict(mesh.shape),
    "y": dist.to_host(y).tolist(), "restored": dist.to_host(back["y"]).tolist(), "meta": meta["chunks"],
    "writer": dist.is_writer(), "agree": dist.agree(pid == 1)}))
"""


def test_two_processes_share_one_mesh(tmp_path):
    """2 processes x 1 CPU device: one (seeds, envs) mesh, a cross-process collective, host gathers, an orbax
    checkpoint of a global array saved and restored by both, and agreement on a flag only one process sets."""
    port = free_port()
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    procs = [subprocess.Popen([sys.executable, "-c", PROCESS, str(port), str(i), str(tmp_path / "ckpt")], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stderr[-3000:]
        outs.append(json.loads(next(ln for ln in stdout.splitlines() if ln.startswith("RESULT"))[len("RESULT"):]))
    import numpy as np

    host = np.arange(32, dtype=np.float32).reshape(4, 8)
    expected = (host * 2 + host.sum(1, keepdims=True)).tolist()
    for i, o in enumerate(outs):
        assert (o["devices"], o["local"], o["mesh"]) == (2, 1, {"seeds": 1, "envs": 2})
        assert o["y"] == expected and o["restored"] == expected and o["meta"] == 1
        assert o["writer"] == (i == 0) and o["agree"] is True
