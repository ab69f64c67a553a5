"""``bench/device.sh`` builds the commands that the scarce GPU calls run: check them with a fake python3.

``LOCAL_DRY_RUN=1`` skips the wheel install and the GPU checks; a ``python3`` on PATH that only prints its
arguments stands in for every program, so these tests take a second and need no JAX.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _dry_run(tmp_path: Path, part: str, **env: str) -> list[str]:
    """The argument lines the fake python3 printed, one per program the part ran."""
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "python3").write_text('#!/bin/sh\necho "ARGS: $*"\necho "MEM: $XLA_PYTHON_CLIENT_MEM_FRACTION"\n')
    (fake / "python3").chmod(0o755)
    out, work = tmp_path / "out", tmp_path / "work"
    out.mkdir()
    run_env = dict(os.environ, PATH=f"{fake}:{os.environ['PATH']}", LOCAL_DRY_RUN="1", OUT=str(out), W=str(work),
                   **env)
    proc = subprocess.run(["bash", "bench/device.sh", part], cwd=ROOT, env=run_env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (out / "s.tgz").is_file()  # the logs come back even from a part whose steps ran side by side
    return sorted(line[6:] for log in work.glob("*.log") for line in log.read_text().splitlines()
                  if line.startswith("ARGS: "))


def test_part_m2_runs_each_config_in_its_own_resumable_dir(tmp_path):
    runs = tmp_path / "runs"
    (runs / "push2_held20" / "checkpoints").mkdir(parents=True)  # an earlier call's run: resumed
    for run in ("push2_held20", "push2_free"):  # what lsts train leaves in a run directory
        (runs / run).mkdir(exist_ok=True)
        for f in ("summary.json", "curves.csv", "curves.png", "policies.msgpack"):
            (runs / run / f).write_text(f)
    lines = _dry_run(tmp_path, "m2", PUSH2_LIMIT="300", PUSH2_DIR=str(runs), PUSH2_RUNS=(
        "free:--set hold_reached=false;held20:--set rollin_failures_count=false --env-set n_substeps=20"))
    assert len(lines) == 2
    free, held = sorted(lines, key=lambda x: "held20" in x)
    common = ("-m lsts_jax.cli train --env panda_push2 --algo lsts --preset paper --seeds 2 "
              "--set ddpg.num_envs=304 --set ddpg.n_batches=320 --time-limit 300 --checkpoint-every 120")
    assert free == f"{common} --out {runs}/push2_free --set hold_reached=false"
    assert held == (f"{common} --out {runs}/push2_held20 --resume --set rollin_failures_count=false "
                    "--env-set n_substeps=20")
    back = tmp_path / "out" / "held20"  # each run comes back as a run directory (lsts eval / render)
    assert (back / "summary.json").read_text() == "summary.json" and (back / "policies.msgpack").is_file()
    assert len([p for p in (tmp_path / "out").rglob("*") if p.is_file()]) <= 8  # the device tool's limit


def test_part_n_passes_the_env_options_field(tmp_path):
    (line,) = _dry_run(tmp_path, "n", PUSH_RUNS="d20:150:1:num_envs=304,target_every=10:n_substeps=20")
    assert line.startswith("bench/panda_bench.py --stages push --push-cap 150 --deadline 280 --push-seeds 1 ")
    assert "--push-set num_envs=304 --push-set target_every=10 --env-set n_substeps=20" in line
    assert "--push-ckpt /tmp/push_d20 " in line  # resumable: the same call again on a warm machine goes on


def test_part_ph_times_each_physics_step(tmp_path):
    lines = _dry_run(tmp_path, "ph", PH_SUBSTEPS="5,20")
    assert [x.split("--env-set ")[1].split()[0] for x in lines] == ["n_substeps=20", "n_substeps=5"]


def test_part_n_runs_side_by_side_with_a_memory_share_each(tmp_path):
    lines = _dry_run(tmp_path, "n", PUSH_PARALLEL="1",
                     PUSH_RUNS="t10:300:1:target_every=10;t1:300:1:target_every=1;s20:300:1:x=1:n_substeps=20")
    assert sorted(x.split("--push-ckpt ")[1].split()[0] for x in lines) == [
        "/tmp/push_s20", "/tmp/push_t1", "/tmp/push_t10"]
    mems = {line for log in (tmp_path / "work").glob("push_*.log") for line in log.read_text().splitlines()
            if line.startswith("MEM: ")}
    assert mems == {"MEM: 0.300"}  # three processes share the card's memory
    (tmp_path / "margin").mkdir()
    (line,) = _dry_run(tmp_path / "margin", "n", PUSH_MARGIN="200", PUSH_RUNS="t1:300:1:target_every=1")
    assert "--push-cap 300 --deadline 495 " in line  # room for compiles that share the host
