"""Success over the last W episodes *in start order*: the window a single sequential env would see.

Why: a ring buffer filled in completion order is biased when many envs run at once. Right after a task
starts (a reset of every env, or the teacher switching to it), the first episodes to *finish* are the short
ones, which are the successes; time-outs arrive 500 steps later. With 512 envs and a window of 100, the
window can fill with one cohort's quick successes before any of its failures is in, and a policy with 20 %
success passes a 0.93 test (seen in the Door-Key table: two Teacher-Student seeds "converged" at 4e5
interactions and evaluated at 0.20 and 0.26). The paper's baselines run one env, where completion order is
start order, so there is no such bias.

Here every outcome is filed under the *start bucket* of its episode (the iteration in which it started), and
the test reads only *complete* buckets: those older than the oldest episode still running, so that no
outcome of them can still arrive. The window is the newest complete buckets that together hold at least
``window`` episodes (whole buckets, so it may hold a few more). All pure and jittable; one row per task.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from lsts_jax import teacher as teacher_lib

WINDOW_ORDERS = ("start", "completion")
NO_RUNNING = jnp.iinfo(jnp.int32).max  # ``oldest`` when nothing of a task is running


@struct.dataclass
class Cohorts:
    """Episode outcomes per (task, start bucket); ring of B buckets per task."""

    n: jax.Array  # f32[K, B]: finished episodes that started in the slot's bucket
    s: jax.Array  # f32[K, B]: of them, successes
    bucket: jax.Array  # i32[K, B]: absolute bucket id the slot holds (-1: empty)
    oldest: jax.Array  # i32[K]: start bucket of the oldest episode still running (NO_RUNNING if none)


def buckets_needed(window: int, horizon: int, num_envs: int, bucket_steps: int, share: float = 1.0) -> int:
    """Ring size B that holds the running episodes' buckets plus a full window of finished ones.

    An episode lasts at most ``horizon`` steps (``horizon / bucket_steps`` buckets may still be open); in the
    worst case (every episode times out) ``num_envs * share`` episodes of a task start per ``horizon`` steps,
    so ``window`` of them span ``window * horizon / (num_envs * share)`` steps. Host-side, static.
    """
    if min(window, horizon, num_envs, bucket_steps) < 1 or not 0 < share <= 1:
        raise ValueError(f"buckets_needed: positive sizes and 0 < share <= 1 needed, got window={window}, "
                         f"horizon={horizon}, num_envs={num_envs}, bucket_steps={bucket_steps}, share={share}")
    open_buckets = math.ceil(horizon / bucket_steps) + 1
    span = math.ceil(window * horizon / (num_envs * share * bucket_steps)) + 1
    return open_buckets + span


def init(num_tasks: int, num_buckets: int) -> Cohorts:
    """Empty cohorts for ``num_tasks`` tasks and a ring of ``num_buckets`` start buckets each."""
    return Cohorts(
        n=jnp.zeros((num_tasks, num_buckets), jnp.float32),
        s=jnp.zeros((num_tasks, num_buckets), jnp.float32),
        bucket=jnp.full((num_tasks, num_buckets), -1, jnp.int32),
        oldest=jnp.full((num_tasks,), NO_RUNNING, jnp.int32),
    )


def record(c: Cohorts, task: jax.Array, success: jax.Array, valid: jax.Array, start_bucket: jax.Array) -> Cohorts:
    """File finished episodes (flat arrays of one shape) under (task, start bucket).

    A slot whose bucket id is older than an incoming one is recycled (cleared) first; outcomes of buckets
    older than the slot's are dropped (they fell out of the ring).
    """
    k, b = c.n.shape
    task = jnp.asarray(task, jnp.int32).reshape(-1)
    start = jnp.asarray(start_bucket, jnp.int32).reshape(-1)
    valid = jnp.asarray(valid, bool).reshape(-1) & (task >= 0) & (task < k) & (start >= 0)
    flat = jnp.where(valid, jnp.clip(task, 0, k - 1) * b + start % b, k * b)  # k * b: dropped
    # ``flat == k * b`` (not valid) is out of range: segment ops drop it rather than piling every
    # unfinished step onto one bin (a GPU serialises such scatters on atomics)
    incoming = jax.ops.segment_max(jnp.where(valid, start, -1), flat, num_segments=k * b)
    old = c.bucket.reshape(-1)
    new = jnp.maximum(old, incoming)
    fresh = new > old
    n = jnp.where(fresh, 0.0, c.n.reshape(-1))
    s = jnp.where(fresh, 0.0, c.s.reshape(-1))
    ok = valid & (start == jnp.concatenate([new, jnp.array([-1], jnp.int32)])[flat])
    w = ok.astype(jnp.float32)
    n = n + jax.ops.segment_sum(w, flat, num_segments=k * b)
    s = s + jax.ops.segment_sum(w * jnp.asarray(success, jnp.float32).reshape(-1), flat, num_segments=k * b)
    return c.replace(n=n.reshape(k, b), s=s.reshape(k, b), bucket=new.reshape(k, b))


def set_running(c: Cohorts, task: jax.Array, running: jax.Array, start_bucket: jax.Array) -> Cohorts:
    """Replace ``oldest`` by the oldest start bucket among the running episodes given (flat arrays)."""
    k = c.n.shape[0]
    task = jnp.asarray(task, jnp.int32).reshape(-1)
    running = jnp.asarray(running, bool).reshape(-1) & (task >= 0) & (task < k)
    start = jnp.where(running, jnp.asarray(start_bucket, jnp.int32).reshape(-1), NO_RUNNING)
    oldest = jax.ops.segment_min(start, jnp.where(running, task, k), num_segments=k)  # k: dropped
    return c.replace(oldest=jnp.minimum(oldest, NO_RUNNING).astype(jnp.int32))


def window_rate(c: Cohorts, window: int, since: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """(success rate f32[K], episodes f32[K]) over the newest complete buckets holding >= ``window``; with
    ``since`` (i32[K]) only the buckets from ``since[k]`` on count for task k."""
    complete = (c.bucket >= 0) & (c.bucket < c.oldest[:, None])
    if since is not None:
        complete = complete & (c.bucket >= jnp.asarray(since, jnp.int32)[:, None])
    order = jnp.argsort(-jnp.where(complete, c.bucket, -1), axis=1)  # newest complete first
    n = jnp.take_along_axis(jnp.where(complete, c.n, 0.0), order, 1)
    s = jnp.take_along_axis(jnp.where(complete, c.s, 0.0), order, 1)
    take = (jnp.cumsum(n, 1) - n) < window  # buckets until the window is full
    count = jnp.sum(n * take, 1)
    return jnp.sum(s * take, 1) / jnp.maximum(count, 1.0), count


def converged(c: Cohorts, task: int | jax.Array, window: int, threshold: float) -> jax.Array:
    """bool: at least ``window`` episodes in complete start buckets and their success rate > threshold."""
    rate, count = window_rate(c, window)
    return (count[task] >= window) & (rate[task] > threshold)


def ordered_test(
    order: str, c: Cohorts, ring: Any, config: teacher_lib.TeacherConfig, task: int | jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(rate, passed, passed in completion order) of ``task``'s success window read in ``order``.

    ``order="start"`` reads these cohorts, ``"completion"`` the completion-ordered ring ``ring`` (anything in
    the teacher's layout, ``hist`` / ``hist_count``); ``config`` gives the window and threshold. The last
    value is always the ring's test, which the runs keep as a diagnostic.
    """
    by_completion = teacher_lib.converged(ring, task, config)
    if order == "start":
        rate = window_rate(c, config.window)[0][task]
        return rate, converged(c, task, config.window, config.threshold), by_completion
    return teacher_lib.success_rate(ring, config)[task], by_completion, by_completion


def observe(
    c: Cohorts,
    iteration: jax.Array,
    num_steps: int,
    task: jax.Array,
    success: jax.Array,
    finished: jax.Array,
    length: jax.Array,
    run_task: jax.Array,
    running: jax.Array,
    elapsed: jax.Array,
) -> Cohorts:
    """One rollout of ``num_steps`` steps (iteration ``iteration``) seen by the cohorts; one bucket = one
    iteration.

    ``task / success / finished / length`` are [T, B] step reports (``length``: steps of the episode that
    ended at that step); ``run_task / running / elapsed`` describe the episodes still running after the
    rollout ([B]: task, whether it counts, steps so far).
    """
    it = jnp.asarray(iteration, jnp.int32)
    t_after = it * num_steps + jnp.arange(1, num_steps + 1, dtype=jnp.int32)[:, None]  # [T, 1]
    start = (t_after - jnp.asarray(length, jnp.int32)) // num_steps
    c = record(c, task, success, finished, start)
    start_running = ((it + 1) * num_steps - jnp.asarray(elapsed, jnp.int32)) // num_steps
    return set_running(c, run_task, running, start_running)
