"""The edge curricula's convergence test reads each edge's window in start order (``lsts_jax.edge_window``)."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax import make
from lsts_jax import cohorts, edge_window
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.config import load_config
from lsts_jax.curricula import dirl
from lsts_jax.curricula.lsts import LSTSConfig, make_run
from lsts_jax.spec import parse_spec

T, B = 4, 4  # steps per rollout, envs


def _infos(done_at: dict[int, tuple[int, bool]], started: list[int]):
    """[T, B] step reports of edge 0: env b's learning segment ends at step t with success s (done_at[b]);
    env b's episode had ``started[b]`` steps before this rollout."""
    z = np.zeros((T, B), bool)
    record, success = z.copy(), z.copy()
    for b, (t, s) in done_at.items():
        record[t, b], success[t, b] = True, s
    steps = np.arange(1, T + 1)[:, None] + np.asarray(started)[None, :]
    i32 = lambda x: jnp.asarray(x, jnp.int32)  # noqa: E731
    return SimpleNamespace(edge=i32(np.zeros((T, B))), success=jnp.asarray(success), record=jnp.asarray(record),
                           rollin_failed=jnp.asarray(z), target=i32(np.zeros((T, B))),
                           continuation=jnp.asarray(z), seg_len=i32(steps), ep_len=i32(steps))


def _running(elapsed: list[int]):
    """The batch after the rollout: every env on edge 0, ``elapsed`` steps into its episode."""
    e = jnp.asarray(elapsed, jnp.int32)
    return SimpleNamespace(learning=jnp.ones(B, bool), exec_edge=jnp.zeros(B, jnp.int32),
                           target=jnp.zeros(B, jnp.int32), seg_t=e, ep_t=e)


def test_quick_successes_pass_the_completion_window_but_not_the_start_window():
    """Four episodes start together; the two that succeed quickly fill a window of 2 in completion order,
    while in start order the window waits for the whole start cohort and then reads 2 of 4."""
    cfg = teacher_lib.TeacherConfig(window=2, threshold=0.9, min_episodes=1)
    teacher = teacher_lib.init(parse_spec("A").arrays, cfg)
    c = edge_window.init(1, cfg.window, 8, B, T)
    # iteration 0: envs 0 and 1 succeed after 2 steps and restart; envs 2 and 3 run on (4 steps so far)
    infos = _infos({0: (1, True), 1: (1, True)}, [0, 0, 0, 0])
    teacher = teacher_lib.record(teacher, infos.edge.reshape(-1), infos.success.reshape(-1), infos.record.reshape(-1))
    c = edge_window.observe(c, jnp.int32(0), T, infos, _running([2, 2, 4, 4]), True)
    assert bool(teacher_lib.converged(teacher, 0, cfg))  # the ring: 2 of 2
    assert not bool(edge_window.passed("start", c, teacher, cfg)[0])  # cohort 0 still has 2 running
    assert bool(edge_window.passed("completion", c, teacher, cfg)[0])
    # iteration 1: envs 0 and 1 succeed again at their 3rd step (episodes started in iteration 0), envs 2
    # and 3 time out at their 8th: start cohort 0 is complete, 4 successes of 6
    infos = _infos({0: (0, True), 1: (0, True), 2: (3, False), 3: (3, False)}, [2, 2, 4, 4])
    teacher = teacher_lib.record(teacher, infos.edge.reshape(-1), infos.success.reshape(-1), infos.record.reshape(-1))
    c = edge_window.observe(c, jnp.int32(1), T, infos, _running([3, 3, 0, 0]), True)
    rate, count = (np.asarray(x) for x in cohorts.window_rate(c, 2))
    assert count[0] == 6 and rate[0] == pytest.approx(4 / 6)
    assert not bool(edge_window.passed("start", c, teacher, cfg)[0])
    assert not bool(teacher_lib.converged(teacher, 0, cfg))  # the ring now holds the two time-outs


def test_start_order_is_validated_on_the_host():
    with pytest.raises(ValueError, match="window_order must be one of start, completion"):
        LSTSConfig(window_order="newest")
    with pytest.raises(ValueError, match="cannot be combined with teacher.plateau"):
        LSTSConfig(teacher=teacher_lib.TeacherConfig(plateau=True))
    LSTSConfig(teacher=teacher_lib.TeacherConfig(plateau=True), window_order="completion", confirm_learned=False)
    with pytest.raises(ValueError, match="dirl.window_order must be one of"):
        dirl.DiRLConfig(window_order="x")


def test_every_table_algorithm_reads_its_window_in_start_order():
    """One rule for all: LSTS, LSTS^ct, DiRL, DiRL^c and the full-task baselines default to start order."""
    for algo in ("lsts", "lsts_ct", "dirl", "dirl_c", "scratch", "gsrs", "qrm"):
        cfg = load_config(algo, "doorkey", "quick")
        assert cfg.window_order == "start", algo
    assert load_config("tscl", "doorkey", "quick").window_order == "start"


def test_lsts_cohorts_file_every_outcome_the_ring_gets():
    """In a tiny LSTS run (greedy share, roll-ins, failed roll-ins counted), the edge cohorts hold exactly the
    outcomes of the teacher's ring, edge by edge: same masks, nothing lost to the bucket ring."""
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    cfg = LSTSConfig(
        ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
        teacher=teacher_lib.TeacherConfig(episodes_per_step=4, window=8), budget=8 * 8 * 40, chunk_iterations=40,
        greedy_fraction=0.25)
    run = make_run(cfg, env, params, spec)
    s = jax.jit(run.chunk)(jax.jit(run.init)(jax.random.PRNGKey(3)))
    ring = np.asarray(s.teacher.hist_count)
    assert ring.sum() > 0 and int(s.iteration) == 40
    np.testing.assert_array_equal(np.asarray(s.cohorts.n).sum(1), ring)
    assert float(np.asarray(s.cohorts.s).sum()) <= float(ring.sum())


def test_dirl_cohorts_file_every_outcome_the_ring_gets():
    """DiRL^c's start-ordered cohorts hold the same outcomes as its ring (every env's learning segments)."""
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    cfg = dirl.DiRLConfig(
        ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
        teacher=teacher_lib.TeacherConfig(window=8), edge_interactions=10**6, budget=8 * 8 * 30,
        chunk_iterations=30, stop_on_converge=True)
    run = dirl.make_run(cfg, env, params, spec)
    s = jax.jit(run.chunk)(jax.jit(run.init)(jax.random.PRNGKey(1)))
    ring = np.asarray(s.teacher.hist_count)
    assert ring.sum() > 0
    np.testing.assert_array_equal(np.asarray(s.cohorts.n).sum(1), ring)
