"""A table row stopped mid-run (deadline, SIGTERM) saves its state and ``--resume`` continues it exactly."""

from __future__ import annotations

import json
import os
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax.registry import make
from lsts_jax import experiment
from lsts_jax.algorithms import ALGOS, make_algo
from lsts_jax.checkpoint import RunCheckpointer
from lsts_jax.config import load_config
from lsts_jax.spec import parse_spec
from tests.test_baselines import STOPS, _configs, _staggered_run

SEEDS = [0, 1, 2, 3, 4, 5]


@pytest.fixture(scope="module")
def doorkey():
    env, params = make("doorkey")
    return env, params, parse_spec(env.default_spec)


class StopAfter(experiment.StopRequest):
    """Asks the row to stop before its chunk number ``n`` (0-based)."""

    def __init__(self, n: int):
        super().__init__()
        self.n, self.asked = n, 0

    def __call__(self) -> bool:
        self.asked += 1
        return self.asked > self.n


def _outcome(row):
    return [(e["seed"], e["interactions"], e["converged_at"], e["success_rate"]) for e in row["seeds"]]


@pytest.mark.parametrize("stop_at", [0, 2, 5, 9])
def test_an_interrupted_row_resumes_to_the_uninterrupted_result(doorkey, staggered, tmp_path, stop_at):
    """Stopped before chunk 0, 2 (6 seeds in the batch), 5 (compacted to 3) or 9 (to 1), the row saves, raises
    RowInterrupted, and resuming gives exactly the uninterrupted row: same seeds' interactions, convergence
    and the seed-specific history, same batch sizes; the finished row removes its checkpoint."""
    env, params, spec = doorkey
    kw = dict(progress=False, compact_seeds="on")
    whole = experiment.run_algorithm(_staggered_run(spec), SEEDS, **kw)
    ckpt = str(tmp_path / "ckpt")
    with pytest.raises(experiment.RowInterrupted, match="stopped at"):
        experiment.run_algorithm(_staggered_run(spec), SEEDS, checkpoint_dir=ckpt,
                                 checkpoint_every=1e9, stop=StopAfter(stop_at), **kw)
    assert RunCheckpointer(ckpt).latest_step() == stop_at
    resumed = experiment.run_algorithm(_staggered_run(spec), SEEDS, checkpoint_dir=ckpt,
                                       resume=True, **kw)
    assert _outcome(resumed) == _outcome(whole)
    assert resumed["batch_sizes"] == whole["batch_sizes"] == [6, 3, 1]
    assert resumed["resumed_chunks"] == stop_at and whole["resumed_chunks"] == 0
    assert not os.path.exists(ckpt)


def test_periodic_checkpoints_and_a_checkpoint_of_another_row_is_not_continued(doorkey, staggered, tmp_path):
    """checkpoint_every=0 saves after every chunk (max_to_keep=1 keeps the latest); a checkpoint written for
    another seed list is ignored on resume (the row starts over), and without resume it is deleted first."""
    env, params, spec = doorkey
    ckpt = str(tmp_path / "ckpt")
    with pytest.raises(experiment.RowInterrupted):
        experiment.run_algorithm(_staggered_run(spec), SEEDS, progress=False, compact_seeds="off",
                                 checkpoint_dir=ckpt, checkpoint_every=0.0, stop=StopAfter(4))
    assert RunCheckpointer(ckpt).latest_step() == 4
    row = experiment.run_algorithm(_staggered_run(spec), SEEDS[:4], progress=False,
                                   compact_seeds="off", checkpoint_dir=ckpt, resume=True)  # another state shape
    assert row["resumed_chunks"] == 0 and [e["interactions"] for e in row["seeds"]] == [100, 200, 300, 400]
    with pytest.raises(experiment.RowInterrupted):
        experiment.run_algorithm(_staggered_run(spec), SEEDS, progress=False, compact_seeds="off",
                                 checkpoint_dir=ckpt, checkpoint_every=0.0, stop=StopAfter(4))
    other = list(reversed(SEEDS))
    row = experiment.run_algorithm(_staggered_run(spec), other, progress=False,
                                   compact_seeds="off", checkpoint_dir=ckpt, resume=True)
    assert row["resumed_chunks"] == 0
    assert [e["interactions"] for e in row["seeds"]] == [100 * STOPS[s] for s in other]
    with pytest.raises(experiment.RowInterrupted):
        experiment.run_algorithm(_staggered_run(spec), SEEDS, progress=False, compact_seeds="off",
                                 checkpoint_dir=ckpt, checkpoint_every=1e9, stop=StopAfter(3))
    row = experiment.run_algorithm(_staggered_run(spec), SEEDS, progress=False,
                                   compact_seeds="off", checkpoint_dir=ckpt, resume=False)
    assert row["resumed_chunks"] == 0


def test_table_stops_at_its_deadline_and_resumes_the_row(doorkey, staggered, tmp_path):
    """A deadline already past: the first row saves before its first chunk, the table is written with
    ``complete`` false and ``interrupted`` naming the row; --resume finishes both rows, adding the row's earlier
    wall time to its own and to the table's."""
    env, params, spec = doorkey
    out = str(tmp_path / "t")
    kw = dict(out=out, progress=False, compact_seeds="on")
    s = experiment.run_table(env, params, "doorkey", spec, _configs(["gsrs", "scratch"]), SEEDS, deadline=0.0, **kw)
    assert not s["complete"] and s["results"] == {}
    assert s["interrupted"]["algo"] == "gsrs" and s["interrupted"]["checkpoint"] == os.path.join(out, "checkpoints",
                                                                                                   "gsrs")
    on_disk = json.loads((tmp_path / "t" / "results.json").read_text())
    assert on_disk["interrupted"]["algo"] == "gsrs" and not on_disk["complete"]
    s = experiment.run_table(env, params, "doorkey", spec, _configs(["gsrs", "scratch"]), SEEDS, resume=True, **kw)
    assert s["complete"] and s["interrupted"] is None and list(s["results"]) == ["gsrs", "scratch"]
    assert s["results"]["gsrs"]["resumed_chunks"] == 0  # stopped before its first chunk
    assert _outcome(s["results"]["gsrs"]) == _outcome(s["results"]["scratch"])
    assert not os.path.exists(os.path.join(out, "checkpoints", "gsrs"))
    # a table re-rendered from rows that ran elsewhere names their devices, not the machine that resumed it
    stored = json.loads((tmp_path / "t" / "results.json").read_text())
    stored["results"]["gsrs"]["device"] = "gpu:Card A"
    stored["results"]["scratch"]["device"] = "gpu:Card B"
    (tmp_path / "t" / "results.json").write_text(json.dumps(stored))
    s = experiment.run_table(env, params, "doorkey", spec, _configs(["gsrs", "scratch"]), SEEDS, resume=True, **kw)
    assert s["device"] == "gpu:Card A; gpu:Card B" and "Rows ran on: gpu:Card A (GSRS)" in s["table_markdown"]
    with pytest.raises(ValueError, match="checkpoint-every"):
        experiment.run_table(env, params, "doorkey", spec, _configs(["gsrs"]), SEEDS, checkpoint_every=-1, **kw)


def test_sigterm_stops_the_row_after_its_chunk_and_resume_continues(doorkey, staggered, tmp_path, monkeypatch):
    """SIGTERM (what ``timeout`` sends) during the third chunk: the row finishes that chunk, saves and stops;
    the previous SIGTERM handler is restored; --resume gives the uninterrupted row."""
    env, params, spec = doorkey
    out = str(tmp_path / "t")
    kw = dict(out=out, progress=False, compact_seeds="on")
    whole = experiment.run_table(env, params, "doorkey", spec, _configs(["scratch"]), SEEDS,
                                 out=str(tmp_path / "whole"), progress=False, compact_seeds="on")
    calls = {"n": 0}
    real = jax.block_until_ready

    def block_and_signal(x):
        calls["n"] += 1
        if calls["n"] == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(x)

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(jax, "block_until_ready", block_and_signal)
    s = experiment.run_table(env, params, "doorkey", spec, _configs(["scratch"]), SEEDS, **kw)
    monkeypatch.setattr(jax, "block_until_ready", real)
    assert signal.getsignal(signal.SIGTERM) == before
    assert s["interrupted"]["algo"] == "scratch"
    assert RunCheckpointer(s["interrupted"]["checkpoint"]).latest_step() == 3
    s = experiment.run_table(env, params, "doorkey", spec, _configs(["scratch"]), SEEDS, resume=True, **kw)
    assert _outcome(s["results"]["scratch"]) == _outcome(whole["results"]["scratch"])
    assert s["results"]["scratch"]["resumed_chunks"] == 3


def test_table_cli_time_limit_exits_3_and_resume_finishes(doorkey, staggered, tmp_path, capsys):
    from lsts_jax.cli import main

    out = str(tmp_path / "t")
    args = ["table", "--quick", "--algos", "scratch", "--seeds", "6", "--out", out, "--no-progress"]
    assert main([*args, "--time-limit", "1e-6"]) == 3
    assert "INCOMPLETE: scratch stopped" in capsys.readouterr().out
    assert os.path.isdir(os.path.join(out, "checkpoints", "scratch"))
    assert main([*args, "--resume"]) == 0
    assert json.loads((tmp_path / "t" / "results.json").read_text())["complete"]
    assert not os.path.exists(os.path.join(out, "checkpoints", "scratch"))
    elsewhere = ["--algos", "gsrs", "--checkpoint-dir", str(tmp_path / "c")]  # checkpoints outside --out
    assert main([*args, *elsewhere, "--time-limit", "1e-6"]) == 2  # --out holds the finished table
    assert "is not empty" in capsys.readouterr().err
    assert main([*args, *elsewhere, "--resume", "--time-limit", "1e-6"]) == 3
    assert os.path.isdir(tmp_path / "c" / "gsrs") and not os.path.exists(os.path.join(out, "checkpoints", "gsrs"))
    assert main([*args, *elsewhere, "--resume"]) == 0 and not os.path.exists(tmp_path / "c" / "gsrs")
    assert main([*args, "--time-limit", "0"]) == 2
    assert "--time-limit" in capsys.readouterr().err
    assert main([*args, "--checkpoint-every", "-5"]) == 2
    assert "--checkpoint-every" in capsys.readouterr().err


def test_table_resume_without_checkpoints_keeps_finished_rows_and_reruns_the_stopped_one(doorkey, staggered,
                                                                                        tmp_path, capsys):
    """``--resume --checkpoint-every 0`` (no row checkpoints): the finished rows are reused and a stopped row
    runs again from its start, instead of the driver's "resume needs checkpoints" error."""
    from lsts_jax.cli import main

    out = str(tmp_path / "t")
    args = ["table", "--quick", "--seeds", "6", "--out", out, "--no-progress", "--checkpoint-every", "0"]
    assert main([*args, "--algos", "scratch"]) == 0
    assert main([*args, "--algos", "scratch,gsrs", "--resume", "--time-limit", "1e-6"]) == 3
    printed = capsys.readouterr().out
    assert "INCOMPLETE: gsrs stopped" in printed and "runs this one again" in printed
    s = json.loads((tmp_path / "t" / "results.json").read_text())
    assert list(s["results"]) == ["scratch"] and s["interrupted"]["checkpoint"] is None
    from envs_jax.registry import constructor_options

    assert s["env_config"] == constructor_options("doorkey") and s["env_config"]["max_steps_in_episode"] == 500
    assert not os.path.exists(os.path.join(out, "checkpoints"))
    assert main([*args, "--algos", "scratch,gsrs", "--resume"]) == 0
    assert json.loads((tmp_path / "t" / "results.json").read_text())["complete"]


TINY = {"budget": 4_000, "ppo.num_envs": "4", "ppo.num_steps": "8", "ppo.num_minibatches": "1",
        "ppo.update_epochs": "1", "chunk_iterations": "2", "qrm.num_envs": "4"}


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algorithms_run_state_survives_a_checkpoint(doorkey, tmp_path, algo):
    """The real run states (learners, teachers, replay buffers, cohort windows, PRNG keys) of every table
    algorithm round-trip through the row checkpoint with their shapes, dtypes and values."""
    env, params, spec = doorkey
    run = make_algo(algo, load_config(algo, "doorkey", "quick", TINY), env, params, spec)
    state = jax.jit(jax.vmap(run.init))(jnp.stack([jax.random.PRNGKey(i) for i in range(2)]))
    ckpt = RunCheckpointer(tmp_path / algo)
    ckpt.save(0, state, {"algo": algo})
    back, meta = ckpt.restore(state)
    ckpt.close()
    assert meta == {"algo": algo}
    assert jax.tree.structure(back) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(back), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_rows_at_once_give_each_row_its_own_result(doorkey, staggered, tmp_path):
    """Two rows at a time, each in its own thread: the same per-seed outcome as one row at a time, results in
    the table's order, both rows written to results.json."""
    env, params, spec = doorkey
    algos = ["gsrs", "scratch", "dirl_c"]
    runs = {n: experiment.run_table(env, params, "doorkey", spec, _configs(algos), SEEDS, out=str(tmp_path / str(n)),
                                    progress=False, compact_seeds="on", rows_at_once=n) for n in (1, 2)}
    assert list(runs[2]["results"]) == algos and runs[2]["complete"] and runs[2]["interrupted_rows"] == []
    for a in algos:
        assert _outcome(runs[2]["results"][a]) == _outcome(runs[1]["results"][a])
    on_disk = json.loads((tmp_path / "2" / "results.json").read_text())
    assert list(on_disk["results"]) == algos
    with pytest.raises(ValueError, match="--rows-at-once must be an integer >= 1"):
        experiment.run_table(env, params, "doorkey", spec, _configs(algos), SEEDS, progress=False, rows_at_once=0)


def test_rows_at_once_stop_together_and_resume(doorkey, staggered, tmp_path):
    """A deadline already past with two rows at a time: both running rows save before their first chunk and
    are listed in ``interrupted_rows`` (``interrupted`` is the first), the third row is not started; --resume
    finishes all three as an uninterrupted table gives them."""
    env, params, spec = doorkey
    algos = ["gsrs", "scratch", "dirl_c"]
    out = str(tmp_path / "t")
    kw = dict(out=out, progress=False, compact_seeds="on", rows_at_once=2)
    s = experiment.run_table(env, params, "doorkey", spec, _configs(algos), SEEDS, deadline=0.0, **kw)
    assert not s["complete"] and s["results"] == {}
    assert [r["algo"] for r in s["interrupted_rows"]] == ["gsrs", "scratch"]
    assert s["interrupted"] == s["interrupted_rows"][0]
    assert s["interrupted_rows"][1]["checkpoint"] == os.path.join(out, "checkpoints", "scratch")
    s = experiment.run_table(env, params, "doorkey", spec, _configs(algos), SEEDS, resume=True, **kw)
    assert s["complete"] and s["interrupted"] is None and list(s["results"]) == algos
    whole = experiment.run_table(env, params, "doorkey", spec, _configs(algos), SEEDS, out=str(tmp_path / "w"),
                                 progress=False, compact_seeds="on")
    for a in algos:
        assert _outcome(s["results"][a]) == _outcome(whole["results"][a])


def test_rows_at_once_a_failing_row_stops_the_others(doorkey, tmp_path, monkeypatch):
    """One row raising stops the row running beside it (it saves and stops at its next chunk) and the table
    re-raises the error after writing results.json with the stopped row."""
    import threading

    env, params, spec = doorkey
    monkeypatch.setattr(experiment, "plot_curves", lambda *a, **k: None)
    started = threading.Event()

    def fake_run(algo, *args, stop=None, **kwargs):
        if algo.name == "gsrs":
            started.wait(10)
            raise RuntimeError("boom")
        started.set()
        while not stop():  # a row between its chunks
            pass
        raise experiment.RowInterrupted(algo.name, 123.0, kwargs["checkpoint_dir"])

    monkeypatch.setattr(experiment, "run_algorithm", fake_run)
    out = str(tmp_path / "t")
    with pytest.raises(RuntimeError, match="boom"):
        experiment.run_table(env, params, "doorkey", spec, _configs(["gsrs", "scratch"]), SEEDS, out=out,
                             progress=False, rows_at_once=2, compile_processes=0)
    on_disk = json.loads((tmp_path / "t" / "results.json").read_text())
    assert [r["algo"] for r in on_disk["interrupted_rows"]] == ["scratch"] and not on_disk["complete"]


def test_cli_table_rows_at_once_prints_every_stopped_row(staggered, tmp_path, capsys):
    """``lsts table --rows-at-once 2`` past its time limit: both running rows stop, each gets its INCOMPLETE
    lines, the exit status is 3, and the same command with --resume finishes the table."""
    from lsts_jax import cli

    args = ["table", "--quick", "--algos", "gsrs,scratch", "--seeds", "2", "--out", str(tmp_path / "t"),
            "--rows-at-once", "2", "--no-progress"]
    assert cli.main([*args, "--time-limit", "0.001"]) == 3
    out = capsys.readouterr().out
    assert out.count("INCOMPLETE: ") == 2 and "INCOMPLETE: gsrs stopped" in out and "INCOMPLETE: scratch" in out
    assert cli.main([*args, "--resume"]) == 0
    assert "INCOMPLETE" not in capsys.readouterr().out
