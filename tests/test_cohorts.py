"""Start-ordered success windows (lsts_jax.cohorts): the bias they remove, and their bookkeeping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lsts_jax import cohorts
from lsts_jax import teacher as teacher_lib
from lsts_jax.curricula.scratch import Outcomes


def _completion_ring(window):
    cfg = teacher_lib.TeacherConfig(window=window, threshold=0.93)
    return Outcomes(hist=jnp.zeros((1, cfg.history)), hist_count=jnp.zeros(1, jnp.int32)), cfg


def test_a_cohort_of_quick_successes_fools_the_completion_window_but_not_the_start_window():
    # 512 envs start together (bucket 0); 20 % succeed after 10 steps, the rest time out at step 500.
    n_envs, window, steps = 512, 100, 32
    ok = np.arange(n_envs) < n_envs // 5
    ring, cfg = _completion_ring(window)
    c = cohorts.init(1, cohorts.buckets_needed(window, 500, n_envs, steps))
    task = jnp.zeros(n_envs, jnp.int32)
    for it in range(17):  # 17 iterations of 32 steps: 544 steps, past the time-outs
        t0, t1 = it * steps, (it + 1) * steps
        ends = np.where(ok, 10, 500)
        finished = (ends > t0) & (ends <= t1)
        ring = teacher_lib.record(ring, task, jnp.asarray(ok), jnp.asarray(finished))
        # every finished episode started at step 0 (length = its end step)
        c = cohorts.record(c, task, jnp.asarray(ok), jnp.asarray(finished), jnp.zeros(n_envs, jnp.int32))
        running = ends > t1
        c = cohorts.set_running(c, task, jnp.asarray(running), jnp.zeros(n_envs, jnp.int32))
        if it == 0:
            # after one rollout only the quick successes are in: the completion window says 1.0
            assert bool(teacher_lib.converged(ring, 0, cfg))
            assert not bool(cohorts.converged(c, 0, window, 0.93))
            assert float(cohorts.window_rate(c, window)[1][0]) == 0.0  # bucket 0 is still open
            # the runs' shared entry point reads the same two windows
            rate, passed, by_completion = cohorts.ordered_test("completion", c, ring, cfg, 0)
            assert float(rate) == 1.0 and bool(passed) and bool(by_completion)
            rate, passed, by_completion = cohorts.ordered_test("start", c, ring, cfg, 0)
            assert float(rate) == 0.0 and not bool(passed) and bool(by_completion)
    rate, count = cohorts.window_rate(c, window)
    assert float(count[0]) == n_envs  # the whole cohort, once its last episode ended
    assert float(rate[0]) == pytest.approx(0.2, abs=0.01)
    assert not bool(cohorts.converged(c, 0, window, 0.93))


def test_window_takes_the_newest_complete_buckets_until_full():
    c = cohorts.init(2, 8)
    # task 0: buckets 1..4 with 40 episodes each; success rates 0.0, 0.5, 1.0, 1.0 (bucket 4 still open)
    for b, rate in zip(range(1, 5), (0.0, 0.5, 1.0, 1.0), strict=True):
        succ = np.arange(40) < rate * 40
        c = cohorts.record(c, jnp.zeros(40, jnp.int32), jnp.asarray(succ), jnp.ones(40, bool), jnp.full(40, b))
    c = cohorts.set_running(c, jnp.array([0, 1]), jnp.array([True, False]), jnp.array([4, 0]))
    rate, count = cohorts.window_rate(c, 100)
    # complete = buckets 1..3; newest first: 3 (40), 2 (40) -> 80 < 100, so bucket 1 too (120 episodes)
    assert float(count[0]) == 120 and float(rate[0]) == pytest.approx(60 / 120)
    rate, count = cohorts.window_rate(c, 60)  # buckets 3 and 2: 80 episodes, 60 successes
    assert float(count[0]) == 80 and float(rate[0]) == pytest.approx(60 / 80)
    assert float(count[1]) == 0 and not bool(cohorts.converged(c, 1, 1, 0.5))  # nothing recorded for task 1
    # bucket 4 completes when nothing of task 0 runs any more
    c = cohorts.set_running(c, jnp.array([0]), jnp.array([False]), jnp.array([0]))
    rate, count = cohorts.window_rate(c, 60)
    assert float(count[0]) == 80 and float(rate[0]) == 1.0
    assert bool(cohorts.converged(c, 0, 60, 0.93))


def test_ring_slots_are_recycled_and_stale_outcomes_dropped():
    c = cohorts.init(1, 4)
    one = jnp.zeros(1, jnp.int32)
    c = cohorts.record(c, one, jnp.array([True]), jnp.array([True]), jnp.array([1]))
    c = cohorts.record(c, one, jnp.array([False]), jnp.array([True]), jnp.array([5]))  # same slot, newer
    np.testing.assert_array_equal(np.asarray(c.bucket[0]), [-1, 5, -1, -1])
    np.testing.assert_array_equal(np.asarray(c.n[0]), [0, 1, 0, 0])
    assert float(c.s[0, 1]) == 0.0
    c = cohorts.record(c, one, jnp.array([True]), jnp.array([True]), jnp.array([1]))  # stale: dropped
    np.testing.assert_array_equal(np.asarray(c.n[0]), [0, 1, 0, 0])
    # invalid entries and other tasks' ids are ignored
    c = cohorts.record(c, jnp.array([0, 3]), jnp.array([True, True]), jnp.array([False, True]), jnp.array([5, 5]))
    np.testing.assert_array_equal(np.asarray(c.n[0]), [0, 1, 0, 0])


def test_observe_files_each_episode_under_the_iteration_it_started_in():
    # 2 envs, 4 steps per iteration, iteration 3 (steps 12..15): env 0 ends at its 2nd step after 6 steps
    # (started at step 8 = bucket 2), env 1 ends at the 4th step after 1 step (started at step 15 = bucket 3)
    T, B = 4, 2
    finished = np.zeros((T, B), bool)
    finished[1, 0] = finished[3, 1] = True
    length = np.zeros((T, B), np.int32)
    length[1, 0], length[3, 1] = 6, 1
    success = finished.copy()
    c = cohorts.observe(cohorts.init(1, 8), 3, T, jnp.zeros((T, B), jnp.int32), jnp.asarray(success),
                        jnp.asarray(finished), jnp.asarray(length), jnp.zeros(B, jnp.int32), jnp.ones(B, bool),
                        jnp.array([2, 0]))
    assert {int(b) for b, n in zip(c.bucket[0], c.n[0], strict=True) if n} == {2, 3}
    # still running: env 0 for 2 steps (started at step 14, bucket 3), env 1 just reset (step 16, bucket 4)
    assert int(c.oldest[0]) == 3


def test_buckets_needed_and_config_checks():
    assert cohorts.buckets_needed(100, 500, 512, 32) == (16 + 1) + (4 + 1)
    with pytest.raises(ValueError, match="share"):
        cohorts.buckets_needed(100, 500, 512, 32, share=0.0)
    from lsts_jax.curricula import qrm, scratch, tscl
    for make, prefix in ((scratch.FullTaskConfig, ""), (qrm.QRMConfig, "qrm."), (tscl.TSCLConfig, "tscl.")):
        with pytest.raises(ValueError, match=f"{prefix}window_order must be one of 'start', 'completion'"):
            make(window_order="finish")


def test_summary_edge_tests_report_ring_and_start_windows_per_edge():
    """``results.edge_tests``: per edge the status name, the ring's rate over its newest outcomes, and the
    start-ordered window the test reads (complete buckets only) with the age of the oldest open episode."""
    from types import SimpleNamespace

    from lsts_jax import results

    # one seed, two edges, ring of 4: edge 0 saw 6 outcomes (newest four: 1, 1, 0, 1), edge 1 none
    hist = np.array([[[1.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]]])  # slots: count 6 -> newest at slot 1
    teacher = SimpleNamespace(hist=hist, hist_count=np.array([[6, 0]]),
                              status=np.array([[teacher_lib.LEARNED, teacher_lib.ACTIVE]]))
    c = cohorts.init(2, 8)
    c = cohorts.record(c, jnp.array([0, 0, 0, 1]), jnp.array([1.0, 0.0, 1.0, 1.0]), jnp.ones(4, bool),
                       jnp.array([0, 0, 1, 5]))
    c = cohorts.set_running(c, jnp.array([1]), jnp.array([True]), jnp.array([3]))  # edge 1: one open since 3
    state = SimpleNamespace(teacher=teacher, cohorts=jax.tree.map(lambda x: np.asarray(x)[None], c),
                            iteration=np.array([7]))
    e0, e1 = results.edge_tests(state, 0)
    assert e0 == {"status": "learned", "ring_rate": 0.75, "ring_count": 6, "start_rate": round(2 / 3, 4),
                  "start_count": 3, "open_buckets": 0}
    # edge 1's outcome started in bucket 5, after its open episode (bucket 3): not yet complete
    assert e1 == {"status": "active", "ring_rate": None, "ring_count": 0, "start_rate": None, "start_count": 0,
                  "open_buckets": 4}
    assert results.edge_tests(SimpleNamespace(), 0) is None
    # ``confirm_learned``: edge 0 held since bucket 1 reads only its outcome of bucket 1, and says so
    held = SimpleNamespace(**vars(state), held=np.array([[True, False]]), holds=np.array([[2, 0]]),
                           since=np.array([[1, -1]]))
    e0, _ = results.edge_tests(held, 0)
    assert (e0["start_rate"], e0["start_count"], e0["held"], e0["holds"]) == (1.0, 1, True, 2)
