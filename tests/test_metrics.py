"""Learner metrics per chunk: metrics.csv after a tiny ``lsts train``, the TensorBoard backend, resume
trimming, and ``lsts train --env module:attr`` end to end."""

from __future__ import annotations

import csv
import glob
import math
import os
import textwrap
from types import SimpleNamespace

import numpy as np
import pytest

from lsts_jax import cli
from lsts_jax import metrics as metrics_lib
from lsts_jax.agents import chunk_metrics

TINY_SET = ["ppo.num_envs=8", "ppo.num_steps=8", "ppo.update_epochs=1", "ppo.num_minibatches=2",
            "ppo.network.hidden=16", "teacher.episodes_per_step=8", "teacher.window=8", "budget=768",
            "chunk_iterations=3"]


def _train_cli(out, *extra):
    args = ["train", "--seeds", "2", "--out", str(out), "--eval-episodes", "4", "--no-progress", "--no-checkpoint"]
    for item in TINY_SET:
        args += ["--set", item]
    return cli.main(args + list(extra))


def _rows(path):
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return reader.fieldnames, list(reader)


def test_lsts_train_writes_plausible_ppo_metrics(tmp_path):
    assert _train_cli(tmp_path / "run") == 0
    columns, rows = _rows(tmp_path / "run" / "metrics.csv")
    assert columns == [*metrics_lib.KEY_COLUMNS, *chunk_metrics.PPO_METRICS]
    assert rows, "no metrics rows"
    chunks = sorted({int(r["chunk"]) for r in rows})
    assert chunks[0] == 1 and chunks == list(range(1, chunks[-1] + 1))  # budget 768 = 12 iterations = 4 chunks
    assert {int(r["seed"]) for r in rows} == {0, 1}
    for r in rows:
        values = {k: float(r[k]) for k in chunk_metrics.PPO_METRICS}
        assert all(math.isfinite(v) for v in values.values()), r
        assert values["entropy"] > 0 and values["approx_kl"] >= 0 and 0 <= values["clip_fraction"] <= 1
        assert 1 <= int(r["updates"]) <= 3 and 0 <= int(r["edge"]) < 5 and int(r["interactions"]) > 0
    # the first chunk's update starts from the rollout policy: the entropy of a fresh 6-action policy is near log 6
    first = [float(r["entropy"]) for r in rows if r["chunk"] == "1"]
    assert max(first) <= math.log(6) + 1e-5 and min(first) > 0.5 * math.log(6)
    # one row per (chunk, seed, edge)
    keys = [(r["chunk"], r["seed"], r["edge"]) for r in rows]
    assert len(keys) == len(set(keys))


def _fake_state(seeds=2, edges=3):
    """A seed-stacked state with ``stats`` as a chunk leaves them: edge 1 of seed 0 trained twice."""
    m = chunk_metrics.init(chunk_metrics.DDPG_METRICS, edges)
    m = chunk_metrics.add(m, {"actor_loss": np.array([0, 2.0, 0]), "critic_loss": np.array([np.nan, 1.0, 0]),
                              "q_mean": np.array([0, -3.0, 0])}, np.array([False, True, False]))
    m = chunk_metrics.add(m, {"actor_loss": np.array([0, 4.0, 0]), "critic_loss": np.array([0, 3.0, 0]),
                              "q_mean": np.array([0, -5.0, 0])}, np.array([False, True, False]))
    empty = chunk_metrics.init(chunk_metrics.DDPG_METRICS, edges)
    stacked = type(m)(sums={k: np.stack([np.asarray(m.sums[k]), np.asarray(empty.sums[k])]) for k in m.sums},
                      count=np.stack([np.asarray(m.count), np.asarray(empty.count)]))
    return SimpleNamespace(stats=stacked, interactions=np.array([640, 320]))


def test_chunk_rows_are_the_means_of_the_trained_edges():
    rows = metrics_lib.chunk_rows(7, [3, 9], _fake_state())
    assert rows == [{"chunk": 7, "seed": 3, "interactions": 640, "edge": 1, "updates": 2,
                     "actor_loss": 3.0, "critic_loss": 2.0, "q_mean": -4.0}]
    assert metrics_lib.chunk_rows(7, [3, 9], _fake_state(), batch=[1]) == []
    assert metrics_lib.chunk_rows(1, [0], SimpleNamespace(interactions=np.zeros(1))) == []


def test_tensorboard_backend_writes_an_event_file(tmp_path):
    pytest.importorskip("tensorboardX")
    log = metrics_lib.open_logger("tensorboard", str(tmp_path), start_chunk=0)
    log.log_chunk(1, [3, 9], _fake_state())
    log.close()
    events = glob.glob(str(tmp_path / "tb" / "events.out.tfevents.*"))
    assert len(events) == 1 and os.path.getsize(events[0]) > 0
    _, rows = _rows(tmp_path / "metrics.csv")
    assert len(rows) == 1 and float(rows[0]["q_mean"]) == -4.0
    with pytest.raises(ValueError, match="logger must be one of csv, tensorboard, none"):
        metrics_lib.open_logger("wandb", str(tmp_path))


def test_resumed_run_keeps_rows_up_to_its_checkpoint(tmp_path):
    log = metrics_lib.open_logger("csv", str(tmp_path))
    for chunk in (1, 2, 3):
        log.log_chunk(chunk, [3, 9], _fake_state())
    assert [r["chunk"] for r in _rows(tmp_path / "metrics.csv")[1]] == ["1", "2", "3"]
    log = metrics_lib.open_logger("csv", str(tmp_path), start_chunk=2)  # resumed from the checkpoint of chunk 2
    log.log_chunk(3, [3, 9], _fake_state())
    assert [r["chunk"] for r in _rows(tmp_path / "metrics.csv")[1]] == ["1", "2", "3"]
    metrics_lib.open_logger("csv", str(tmp_path))  # a fresh run into the same directory starts a new file
    assert not os.path.exists(tmp_path / "metrics.csv")


USER_MODULE = '''
import gymnax
import jax.numpy as jnp

import envs_jax


def make_car(steps: int = 200):
    base, params = gymnax.make("MountainCar-v0")
    env = envs_jax.labelled(base, ("left", "right"), lambda s, p: jnp.stack([s.position < -0.9, s.position > 0.2]),
                            default_spec="left ; right")
    return env, params.replace(max_steps_in_episode=steps)
'''


def test_train_env_module_attr_end_to_end(tmp_path, monkeypatch, capsys):
    (tmp_path / "lsts_user_envs.py").write_text(textwrap.dedent(USER_MODULE))
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "run"
    assert _train_cli(out, "--env", "lsts_user_envs:make_car", "--env-set", "steps=50", "--logger", "none") == 0
    assert not os.path.exists(out / "metrics.csv")
    import lsts_jax as L

    saved = L.load_run(str(out))  # rebuilt through the same module:attr and options
    assert saved.summary["env"] == "lsts_user_envs:make_car" and saved.summary["env_options"] == {"steps": 50}
    assert saved.env_params.max_steps_in_episode == 50 and saved.spec.text == "left ; right"
    env, params = L.make_env("lsts_user_envs:make_car", steps=30)
    assert env.propositions == ("left", "right") and params.max_steps_in_episode == 30
    capsys.readouterr()
    assert cli.main(["train", "--env", "lsts_user_envs:nope"]) == 2
    assert "--env: environment 'lsts_user_envs:nope': lsts_user_envs has no attribute 'nope'" in capsys.readouterr().err
    assert cli.main(["train", "--env", "dorkey"]) == 2
    assert "--env: unknown environment 'dorkey'" in capsys.readouterr().err


def test_train_help_lists_registry_envs_and_module_attr(capsys):
    assert cli.main(["train", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text for name in cli.ENV_NAMES) and "or module:attr" in text
    assert "--logger {csv,tensorboard,none}" in text


@pytest.mark.parametrize("algo", ["scratch", "dirl", "tscl", "qrm"])
def test_every_learner_curriculum_carries_its_chunk_metrics(algo):
    """The baselines' chunks fill ``stats`` too: PPO's metrics (DiRL per edge, the one-policy runs on edge 0)
    and QRM's TD loss, finite, with one count per update of the chunk."""
    import jax

    import lsts_jax as L

    env, params = L.make_env("doorkey")
    tiny = {"ppo.num_envs": 8, "ppo.num_steps": 8, "ppo.update_epochs": 1, "ppo.num_minibatches": 2,
            "ppo.network.hidden": 16, "chunk_iterations": 2, "qrm.num_envs": 8, "qrm.batch_size": 8,
            "qrm.learning_starts": 8, "qrm.hidden": 16}
    run = L.make_algo(algo, L.load_config(algo, "doorkey", "quick", tiny), env, params,
                      L.parse_spec(env.default_spec))
    state = jax.jit(jax.vmap(run.chunk))(jax.jit(jax.vmap(run.init))(jax.random.split(jax.random.PRNGKey(0), 1)))
    rows = metrics_lib.chunk_rows(1, [0], state)
    names = chunk_metrics.DQN_METRICS if algo == "qrm" else chunk_metrics.PPO_METRICS
    assert rows and all(list(r)[len(metrics_lib.KEY_COLUMNS):] == list(names) for r in rows)
    # each trained edge: every iteration of the chunk (QRM's own chunk is 8 iterations long)
    assert {r["updates"] for r in rows} == {run.config.chunk_iterations}
    out_of_q0 = {e for e, (src, _, _) in enumerate(run.spec.edges) if src == 0}
    assert {r["edge"] for r in rows} <= (out_of_q0 if algo == "dirl" else {0})  # DiRL trains q0's out-edges first
    assert all(math.isfinite(r[n]) for r in rows for n in names)
    if algo != "qrm":
        assert all(r["entropy"] > 0 and r["approx_kl"] >= 0 for r in rows)
