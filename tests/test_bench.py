"""The benchmarks still run: every bench script at its CPU smoke size through ``python -m bench.run all --ci``.

One subprocess (the env benchmark sets XLA's host device count at import, which must not leak into this test
session), sharing the test session's persistent compilation cache (tests/conftest.py) so a repeated run
skips most XLA compiles; checks that each script wrote its JSON and that its rows report positive throughput.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# the throughput field of each benchmark's rows
RATE = {"env": "steps_per_s", "train": "steps_per_s", "roofline": "steps_per_s", "lsts": "steps_per_s",
        "panda": "env_steps_per_s", "nav": "steps_per_s"}


#: the benchmarks whose CI size is over ~30 s on a 2-core CPU (MJX): ``test_the_slow_benchmarks_run_at_ci_size``
SLOW_BENCHES = ("panda",)


def _bench_all_ci(tmp_path, names) -> None:
    cache = os.environ.get("LSTS_TEST_JAX_CACHE", os.path.join(tempfile.gettempdir(), "lsts-jax-test-cache"))
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1", JAX_COMPILATION_CACHE_DIR=cache,
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    env.pop("OUT", None)
    proc = subprocess.run([sys.executable, "-m", "bench.run", "all", "--ci", "--out", str(tmp_path),
                           "--only", ",".join(names)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    for name in names:
        key = RATE[name]
        data = json.loads((tmp_path / f"{name}.json").read_text())
        rows = data["rows"] if "rows" in data else data["ours"]
        timed = [r for r in rows if key in r]
        assert timed, f"{name}: no timed rows in {rows}"
        assert all(r[key] > 0 for r in timed), f"{name}: {[r[key] for r in timed]}"


@pytest.mark.slow
def test_the_slow_benchmarks_run_at_ci_size(tmp_path):
    _bench_all_ci(tmp_path, SLOW_BENCHES)


def test_every_benchmark_runs_at_ci_size(tmp_path):
    """Every benchmark but SLOW_BENCHES (``-m slow``) at its CPU smoke size, through ``bench.run all``."""
    names = [n for n in RATE if n not in SLOW_BENCHES]
    _bench_all_ci(tmp_path, names)
    train = json.loads((tmp_path / "train.json").read_text())
    assert {r["learner"] for r in train["rows"]} == {"ours", "anchor"}
    assert all(r["ratio_vs_anchor"] > 0 for r in train["rows"])
    roof = json.loads((tmp_path / "roofline.json").read_text())
    assert roof["limits"]["fp32_default_flops"] > 0 and roof["limits"]["bandwidth_bytes_per_s"] > 0
    assert all(r["flops_per_step"] > 0 and r["bytes_per_step"] > 0 and r["fraction_of_bound"] > 0
               for r in roof["rows"])


def test_panda_bench_push_overrides_are_typed_and_checked():
    sys.path.insert(0, str(ROOT))
    from bench.panda_bench import PUSH, ddpg_overrides

    cfg = ddpg_overrides(PUSH, ["num_envs=38", "batch_size=4864", "gamma=0.9", "hidden=64,64", "env_batch=map"])
    assert (cfg.num_envs, cfg.batch_size, cfg.gamma, cfg.hidden, cfg.env_batch) == (38, 4864, 0.9, (64, 64), "map")
    assert isinstance(cfg.num_envs, int) and isinstance(cfg.gamma, float)
    with pytest.raises(ValueError, match="unknown config field 'n_batch'"):
        ddpg_overrides(PUSH, ["n_batch=40"])
    with pytest.raises(ValueError, match="ddpg.env_batch"):
        ddpg_overrides(PUSH, ["env_batch=pmap"])


def test_push_run_continues_from_its_checkpoint(tmp_path):
    """``panda_bench --push-ckpt``: a push run cut after 2 chunks and continued gives the uninterrupted run's
    curve (a goal-conditioned toy in place of PandaPush: the same trainer, seconds to compile)."""
    from dataclasses import replace

    import jax
    import jax.numpy as jnp

    sys.path.insert(0, str(ROOT))
    from bench import panda_bench as pb
    from lsts_jax.agents.ddpg_her import DDPGHERConfig
    from tests.test_lsts_her import TwoPoints

    class Toy(TwoPoints):  # a single goal: both points on their targets (point 2 starts 0.3 off)
        episode_length, observation_size, goal_size = 5, 12, 4

        def state(self, points, targets):
            s = super().state(points, targets)
            return s.replace(info={"is_success": jnp.all(self.labels(s)).astype(jnp.float32)})

        def reset(self, key):
            g = jax.random.uniform(key, (2, 2), minval=-0.5, maxval=0.5)
            return self.state(jnp.stack([g[0], g[1] + 0.3]), g)

    cfg = DDPGHERConfig(num_envs=4, n_batches=2, batch_size=32, eval_envs=4, eval_every=1, buffer_episodes=64,
                        hidden=(16,))
    full = pb.train_to("push", Toy(), cfg, 2.0, 1e9, max_chunks=4)  # threshold 2: never reached
    ckpt = str(tmp_path / "ckpt")
    first = pb.train_to("push", Toy(), cfg, 2.0, 1e9, ckpt_dir=ckpt, max_chunks=2)
    assert len(first["curve"]) == 2 and "resumed_at_env_steps" not in first
    second = pb.train_to("push", Toy(), cfg, 2.0, 1e9, ckpt_dir=ckpt, max_chunks=2)
    assert second["resumed_at_env_steps"] == first["curve"][-1]["collected_env_steps"] == 40
    assert first["curve"][-1]["env_steps"] == 20  # the evaluated policy learned from the first chunk's episodes
    drop = lambda curve: [{k: v for k, v in row.items() if k != "wall_s"} for row in curve]
    assert drop(second["curve"]) == drop(full["curve"]) and len(full["curve"]) == 4
    assert second["curve"][-1]["wall_s"] >= first["curve"][-1]["wall_s"]  # run time adds up over calls
    with pytest.raises(SystemExit, match="holds another run"):
        pb.train_to("push", Toy(), replace(cfg, n_batches=3), 2.0, 1e9, ckpt_dir=ckpt, max_chunks=1)


def test_panda_bench_learning_rows_are_one_markdown_row():
    sys.path.insert(0, str(ROOT))
    from bench.panda_bench import learning_row

    one = {"stage": "push", "reached": {"env_steps": 1596000, "wall_s": 67.62, "eval_success": 0.94140625},
           "final_eval": 0.94140625, "compile_s": 97.1}
    assert learning_row(one) == "| push | 1,596,000 | 67.62 | 0.941 | 0.941 | 97.1 |"
    two = {"stage": "push", "reached": None, "final_eval": [0.39, 0.52], "compile_s": 80.0}
    assert learning_row(two) == "| push | not reached | - | - | 0.390, 0.520 | 80.0 |"
    med = {"stage": "push", "reached": {"env_steps_median": 1.2e6, "env_steps_max": 1.3e6, "wall_s": 50.0},
           "final_eval": [0.91, 0.95], "compile_s": 80.0}
    assert learning_row(med) == "| push | 1,200,000 | 50.0 | - | 0.910, 0.950 | 80.0 |"


def test_nav_explore_runs_tiny():
    """The nav exploration diagnostic (bench/RESULTS.md, Findings) still runs, and its fractions add up."""
    sys.path.insert(0, str(ROOT))
    from bench import nav_explore

    rows = nav_explore.main(["--episodes", "256", "--horizons", "60", "--policies", "uniform"])
    (row,) = rows
    fractions = [row["key1_first"], row["key2_first"], row["lava_first"]]
    assert all(0.0 <= f <= 1.0 for f in fractions) and sum(fractions) <= 1.0
    assert row["key1_first"] > 0.0  # key 1 is 0.67 m ahead of the start: random walks reach it
    assert row["layout"] == "compact" and 0.0 <= row["key2_goal"] <= 1.0 and 0.0 <= row["key1_goal"] <= 1.0
    with pytest.raises(SystemExit):
        nav_explore.main(["--policies", "greedy"])
    with pytest.raises(SystemExit):
        nav_explore.main(["--layout", "wide"])


def test_nav_compact_map_gives_random_first_successes_on_the_key2_route():
    """Why the compact map is nav's default: within the 100-primitive edge budget, uniformly random primitives
    succeed on both edges of the Key2 route (measured, 2048 episodes, seed 0: S -> Key2 2.0 %, Key2 -> Goal
    7.5 %), never on Key1 -> Goal; on the long map they never pick up key 2 (0 of 8,192)."""
    sys.path.insert(0, str(ROOT))
    from bench.nav_explore import POLICIES, first_events, goal_rate
    from envs_jax.nav.nav import Nav

    uniform, n, t = POLICIES["uniform"], 2048, 100
    compact, long = Nav(layout="compact"), Nav(layout="long")
    assert first_events(compact, n, t, uniform)["key2_first"] >= 0.008  # >= 16 of 2048 episodes
    assert goal_rate(compact, 2, n, t, uniform) >= 0.03
    assert goal_rate(compact, 1, n, t, uniform) <= 0.002  # the Key1 route stays out of random reach
    assert first_events(long, n, t, uniform)["key2_first"] <= 0.001


def test_doorkey_explore_tiny():
    """The Door-Key chance-of-success diagnostic runs, and its fractions nest (goal => door => a key)."""
    sys.path.insert(0, str(ROOT))
    from bench import doorkey_explore

    (row,) = doorkey_explore.main(["--episodes", "512", "--horizons", "300", "--policies", "nodrop"])
    assert 0.0 <= row["goal"] <= row["door"] <= row["any_key"] <= 1.0
    assert row["any_key"] > 0.0 and row["lava"] > 0.0  # both lie within a few steps of random walks
    with pytest.raises(SystemExit):
        doorkey_explore.main(["--policies", "greedy"])


def test_sr_explore_tiny():
    """The Search-and-Rescue edge diagnostic runs on every DAG edge: the default map's start room has no lava
    (Key never fails first), and the good order's Fire edge is found by random walks, the bad order's not."""
    sys.path.insert(0, str(ROOT))
    from bench import sr_explore

    rows = sr_explore.main(["--episodes", "1024", "--horizons", "100"])
    by_edge = {r["edge"]: r for r in rows}
    assert sorted(by_edge) == list(range(8))
    assert all(0.0 <= r["success"] + r["failure"] <= 1.0 for r in rows)
    assert by_edge[0]["failure"] == 0.0 and by_edge[0]["success"] > 0.0  # S0 -Key->: no lava on the way
    assert by_edge[5]["success"] > by_edge[6]["success"]  # q4 -Fire-> (rescued first) vs q5 -Fire->
    with pytest.raises(SystemExit):
        sr_explore.main(["--layout", "x"])

@pytest.mark.slow
def test_gsrs_probe_tiny():
    """The GSRS diagnostic runs both shaping variants and reports episode fractions that add up."""
    sys.path.insert(0, str(ROOT))
    from bench import gsrs_probe

    rows = gsrs_probe.main(["--seeds", "1", "--budget", "2e3", "--envs", "8", "--episodes", "4",
                            "--chunk-iterations", "1", "--terminals", "keep,zero", "--scales", "1.0"])
    assert {r["terminal"] for r in rows} == {"keep", "zero"}
    for r in rows:
        assert r["success"] + r["lava"] + r["timeout"] == pytest.approx(1.0)  # every first episode ends
        assert 0.0 <= r["door"] <= r["key"] <= 1.0 and r["len"] > 0


def test_sb3_push_anchor_table_and_clear_errors(tmp_path):
    """``bench/sb3_push_anchor.py``: time to 0.9 = steps / rate per side, the ratio, and a clear error where the
    SB3 side cannot run (this test's Python has no torch / sb3; a missing interpreter is named)."""
    sys.path.insert(0, str(ROOT))
    from bench import sb3_push_anchor as anchor

    rows = [{"side": "sb3", "env_steps_per_s": 2.0, "updates_per_env_step": 1.0, "steps_to_0.9": 1e6},
            {"side": "ours", "env_steps_per_s": 200.0, "updates_per_env_step": 0.042, "steps_to_0.9": 7.6e5}]
    text = anchor.table(rows)
    assert rows[0]["time_to_0.9_s"] == 5e5 and rows[1]["time_to_0.9_s"] == 3800.0
    assert "| sb3 | 2.0 | 1.000 | 1e+06 | 500,000 s (138.9 h) |" in text
    assert "132x less for ours" in text
    with pytest.raises(SystemExit, match="cannot run it"):
        anchor.main(["--sb3-python", str(tmp_path / "no-python")])
    if importlib.util.find_spec("sb3_contrib") is None:  # where SB3 is installed this would train it instead
        with pytest.raises(SystemExit, match="the SB3 side failed"):
            anchor.main(["--sb3-python", sys.executable, "--sb3-steps", "1", "--learning-starts", "2"])
    with pytest.raises(SystemExit):
        anchor.main(["--cycles", "0"])


@pytest.mark.slow  # ~65 s of CPU: two driver programs compile (init, chunk, evaluation)
def test_panda_bench_push2_stage_runs_lsts_and_dirl_c(capsys):
    """The push2 stage at its CPU smoke sizes (``PUSH2_TINY``, quick preset) on a toy with PandaPush2's
    interface: both algorithms through the training driver, every interaction accounted, one markdown row
    each. (``--ci --stages push2`` runs the same on MJX PandaPush2: minutes of CPU compile.)"""
    sys.path.insert(0, str(ROOT))
    from bench import panda_bench as pb
    from tests.test_lsts_her import SPEC, TwoPoints

    class Toy(TwoPoints):
        default_spec = SPEC

    got = pb.push2(["lsts", "dirl_c"], [0], 1e9, {}, {**pb.PUSH2_TINY, "task.edge_budget": "5"}, preset="quick",
                   eval_episodes=4, env=Toy())
    assert set(got) == {"lsts", "dirl_c"}
    for name, r in got.items():
        assert r["finished"] and r["calls"] == 1 and len(r["converged"]) == 1
        assert 0 < r["interactions_to_converge"][0] and r["rollin_interactions"][0] >= 0
        assert r["n_substeps"] is None and r["physics_dt_ms"] is None  # the toy has no physics step
        assert pb.push2_row(name, r).startswith(f"| {name} | None | ")
    assert "push2 dirl_c: converged" in capsys.readouterr().out


def test_train_bench_ablations_are_valid_overrides_and_unknown_ones_are_refused(capsys):
    from bench import train_throughput as tt

    for name, over in tt.ABLATIONS.items():
        cfg = tt.lsts_config("mlp", 16, 16, 2, over)
        assert cfg != tt.lsts_config("mlp", 16, 16, 2, {}), name  # each switches something
    assert tt.lsts_config("mlp", 16, 16, 2, tt.ABLATIONS["lean"]).ppo.rollback_kl is None
    with pytest.raises(SystemExit):
        tt.main(["--ci", "--ablate", "no_such_piece"])
    assert "--ablate: unknown ['no_such_piece']" in capsys.readouterr().err


def test_placed_cube_drift_scores_the_second_push_as_the_held_edge():
    """``placed_cube_drift --after push2`` scores cube 2's scripted push by its first decisive event, as the
    second edge's test does with the hold: p1 lost before (or with) p2 is broken, p2 with p1 still placed is a
    success, neither a time-out."""
    import numpy as np

    from bench.placed_cube_drift import second_outcome

    T, F = True, False
    assert second_outcome(np.array([T, T, T]), np.array([F, T, F])) == "success"
    assert second_outcome(np.array([T, F, F]), np.array([F, F, T])) == "broken"
    assert second_outcome(np.array([T, F]), np.array([F, T])) == "broken"
    assert second_outcome(np.array([F, T]), np.array([T, T])) == "broken"  # p2 with p1 lost: no success
    assert second_outcome(np.array([T, T]), np.array([F, F])) == "timeout"


def test_panda_bench_push_variants_run_after_the_push_run_with_their_own_rows(monkeypatch, capsys):
    """``--push-variant``: each variant is one more push run with its overrides on top of --push-set, run in
    the given order, with its own row (num_envs, n_batches); a bad field fails before any stage runs."""
    sys.path.insert(0, str(ROOT))
    from bench import panda_bench as pb

    ran = []

    def fake_train_to(name, env, cfg, threshold, cap_s, **kw):
        ran.append((name, cfg.num_envs, cfg.n_batches, cfg.gamma))
        return {"config": {"num_envs": cfg.num_envs, "n_batches": cfg.n_batches}, "reached": None,
                "compile_s": 1.0, "final_eval": 0.5, "curve": []}

    monkeypatch.setattr(pb, "train_to", fake_train_to)
    monkeypatch.setattr(pb, "PandaPush", lambda **kw: None)
    for name in ("PUSH", "REACH", "RESULTS", "JSON_PATH", "T0"):  # main() rebinds them: restored afterwards
        monkeypatch.setattr(pb, name, getattr(pb, name))
    rows = pb.main(["--stages", "push", "--push-set", "gamma=0.9", "--push-variant", "num_envs=1216,n_batches=1280",
                    "--push-variant", "num_envs=1216"])
    assert ran == [("push", 304, 640, 0.9), ("push[num_envs=1216,n_batches=1280]", 1216, 1280, 0.9),
                   ("push[num_envs=1216]", 1216, 640, 0.9)]
    assert [(r["stage"], r["num_envs"], r["n_batches"]) for r in rows] == [
        ("push", 304, 640), ("push[num_envs=1216,n_batches=1280]", 1216, 1280), ("push[num_envs=1216]", 1216, 640)]
    assert "| push[num_envs=1216] | not reached |" in capsys.readouterr().out
    ran.clear()
    with pytest.raises(SystemExit):
        pb.main(["--stages", "push", "--push-variant", "num_env=8"])
    assert ran == [] and "unknown config field 'num_env'" in capsys.readouterr().err


def test_panda_bench_updates_stage_times_the_gradient_steps_of_each_config(tmp_path, capsys):
    """The updates stage at the CPU smoke size: the push config and a variant, each compiled and timed on its
    own over a full replay of random episodes (no physics), two seeds vmapped; one markdown row each."""
    sys.path.insert(0, str(ROOT))
    from bench import panda_bench as pb

    out = tmp_path / "panda.json"
    pb.main(["--tiny", "--stages", "updates", "--push-variant", "n_batches=3", "--push-seeds", "2",
             "--json", str(out)])
    got = json.loads(out.read_text())["updates"]
    assert list(got) == ["push", "push[n_batches=3]"]
    assert [got[k]["n_batches"] for k in got] == [2, 3]
    assert all(r["seeds"] == 2 and r["ms_per_step"] > 0 and len(r["runs_s"]) == 3 for r in got.values())
    assert "| push[n_batches=3] | 2 | 32 |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        pb.main(["--tiny", "--stages", "updates", "--profile-calls", "-1"])


def test_executed_ops_counts_loop_bodies_per_iteration_and_the_larger_branch():
    """The profile's op count: a scan of 7 steps counts its body 7 times, a conditional its larger branch,
    so a program with one more op per step counts 7 more."""
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, str(ROOT))
    from bench.profile_train import executed_ops

    def program(extra: bool):
        def body(c, _):
            c = jnp.sin(c) * 2 + 1
            c = jnp.cos(jnp.sort(c)) if extra else c  # a sort is never fused: one more op per step
            return c, None
        return jax.jit(lambda x: jax.lax.scan(body, x, None, length=7)[0]).lower(jnp.ones(3)).compile().as_text()

    base, more = executed_ops(program(False)), executed_ops(program(True))
    assert base["loops"][0]["trip_count"] == 7
    assert base["loops"][0]["writes_per_iteration"] == 0  # the carry only: no stacked outputs

    def stacking(n_out: int):
        body = lambda c, _: (c + 1, tuple(jnp.sort(c * k) for k in range(n_out)))  # noqa: E731
        return jax.jit(lambda x: jax.lax.scan(body, x, None, length=7)).lower(jnp.ones(3)).compile().as_text()

    assert executed_ops(stacking(3))["loops"][0]["writes_per_iteration"] >= 1
    assert more["ops_per_call"] - base["ops_per_call"] >= 7
    small = lambda x: x + 1  # noqa: E731
    big = lambda x: jnp.cos(jnp.sort(jnp.sin(jnp.sort(x))))  # noqa: E731
    cond = jax.jit(lambda p, x: jax.lax.cond(p, big, small, x)).lower(True, jnp.ones(3)).compile().as_text()
    both_small = jax.jit(lambda p, x: jax.lax.cond(p, small, small, x)).lower(True, jnp.ones(3)).compile().as_text()
    assert executed_ops(cond)["ops_per_call"] > executed_ops(both_small)["ops_per_call"]
    with pytest.raises(ValueError, match="ENTRY"):
        executed_ops("HloModule m\n")
