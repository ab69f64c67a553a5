"""The edge curricula's success test read in start order: each edge's last W episodes as one sequential env
would have seen them.

Why: the teacher's ring (``teacher.record``) is filled in completion order. Right after the teacher switches
to an edge, the first of its episodes to finish across a wide env batch are the short ones, the successes
(a failure runs to the time-out or through a long roll-in), so a completion-ordered window overstates the
edge's success. The full-task baselines read start-ordered cohorts (``lsts_jax.cohorts``) for the same
reason; this module gives LSTS and DiRL the same rule, one row of cohorts per edge.

An outcome of an episode's target edge (its learning segment, or a failed roll-in under
``rollin_failures_count``) is filed under the iteration in which the episode started at S0, since the
edge's success is measured from S0 (appendix B's eq. 1); an LSTS^ct continuation segment under the
iteration its segment started. The teacher's other readings (its progress score, the curve log, the
train-on draw) keep the ring: only the convergence decision changes.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from lsts_jax import cohorts as cohorts_lib
from lsts_jax import teacher as teacher_lib

WINDOW_ORDERS = cohorts_lib.WINDOW_ORDERS


def horizon(edge_budget: int, max_edges: int, start: str) -> int:
    """Most steps from an episode's start to an outcome of its target: the roll-in through at most
    ``max_edges - 1`` learned edges and the target's own segment (``start="reset"``: one segment)."""
    return edge_budget * (1 if start == "reset" else max(1, max_edges))


def init(num_edges: int, window: int, steps: int, num_envs: int, num_steps: int, share: float = 1.0
         ) -> cohorts_lib.Cohorts:
    """Empty cohorts sized by ``cohorts.buckets_needed`` (``steps``: ``horizon``; ``num_envs``: the envs whose
    outcomes feed the test; ``share``: the smallest share of them one edge gets)."""
    return cohorts_lib.init(num_edges, cohorts_lib.buckets_needed(window, steps, num_envs, num_steps, share))


def init_for(config: Any, num_edges: int, num_nodes: int, num_envs: int, share: float = 1.0,
             from_s0: bool | None = None) -> cohorts_lib.Cohorts:
    """The edge cohorts of an edge curriculum's ``config`` (its ``window_order``, ``teacher.window``,
    ``task`` and ``ppo.num_steps``): sized by :func:`init` for ``num_envs`` test envs of which one edge gets
    at least ``share``, or one bucket, never filled, under ``window_order="completion"``. ``from_s0``: the
    envs' episodes start at S0 and roll in (default: under roll-in starts, and under reset starts with
    ``task.test_start="s0"``, where the test envs roll in from S0)."""
    if config.window_order != "start":
        return cohorts_lib.init(num_edges, 1)
    task = config.task
    if from_s0 is None:
        from_s0 = task.start != "reset" or getattr(task, "test_start", "s0") == "s0"
    steps = horizon(task.edge_budget, num_nodes - 1, "rollin" if from_s0 else "reset")
    return init(num_edges, config.teacher.window, steps, num_envs, config.ppo.num_steps, share)


def observe(c: cohorts_lib.Cohorts, iteration: jax.Array, num_steps: int, infos: Any, env_state: Any,
            rollin_failures_count: bool, envs: jax.Array | None = None,
            running_envs: jax.Array | None = None, continuations: bool = True) -> cohorts_lib.Cohorts:
    """One rollout (iteration ``iteration``, ``infos`` [T, B]) seen by the edge cohorts: the outcomes the
    teacher's ring gets (``teacher_outcomes``, of the envs marked in ``envs``, bool[B] or per step bool[T, B],
    if given), and the episodes still running after it (``env_state``: the batch's ``EdgeEnvState``; of the
    envs marked in ``running_envs`` bool[B], by default ``envs`` when it is bool[B]). ``continuations=False``:
    LSTS^ct continuation segments are left out, so each edge's window holds only the episodes started for
    it (from S0 under roll-in starts: the composed chain's success, not that of a segment begun where the
    previous edge just succeeded)."""
    from lsts_jax.curricula.common import teacher_outcomes  # common imports the curricula's pieces

    edge, success, valid = teacher_outcomes(infos, rollin_failures_count)
    length = jnp.where(infos.continuation, infos.seg_len, infos.ep_len)
    st = env_state
    continuing = st.learning & (st.exec_edge != st.target)
    run_edge = jnp.where(continuing, st.exec_edge, st.target)
    elapsed = jnp.where(continuing, st.seg_t, st.ep_t)
    running = jnp.ones(run_edge.shape, bool)
    if not continuations:
        valid = valid & ~infos.continuation
        running = ~continuing
    if envs is not None:
        envs = jnp.asarray(envs, bool)
        valid = valid & (envs if envs.ndim == 2 else envs[None, :])
        if running_envs is None and envs.ndim == 1:
            running_envs = envs
    if running_envs is not None:
        running = running & running_envs
    return cohorts_lib.observe(c, iteration, num_steps, edge, success, valid, length, run_edge, running, elapsed)


def passed(order: str, c: cohorts_lib.Cohorts, teacher: teacher_lib.TeacherState,
           config: teacher_lib.TeacherConfig, since: jax.Array | None = None) -> jax.Array:
    """bool[E]: each edge's convergence test, its window read in ``order`` ("start": these cohorts, with
    the ring's ``min_count``, from bucket ``since[e]`` on if given; "completion": ``teacher.converged`` on
    the ring)."""
    edges = jnp.arange(teacher.hist_count.shape[0])
    if order == "completion":
        return jax.vmap(lambda e: teacher_lib.converged(teacher, e, config))(edges)
    return _start_test(c, teacher, config, since)[0]


def _start_test(c: cohorts_lib.Cohorts, teacher: teacher_lib.TeacherState, config: teacher_lib.TeacherConfig,
                since: jax.Array | None) -> tuple[jax.Array, jax.Array]:
    """(passed bool[E], window full bool[E]) of the start-ordered test, one read of the cohorts."""
    rate, count = cohorts_lib.window_rate(c, config.window, since)
    full = count >= config.window
    return full & (rate > config.threshold) & (teacher.hist_count > config.min_count), full


def confirm(c: cohorts_lib.Cohorts, teacher: teacher_lib.TeacherState, config: teacher_lib.TeacherConfig,
            held: jax.Array, since: jax.Array, edge: jax.Array, next_bucket: jax.Array,
            also: jax.Array | None = None, also_fresh: cohorts_lib.Cohorts | None = None
            ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The two-window test of ``confirm_learned``: (passed bool[E] for the teacher, held, since).

    Why: the parameters that pass a test are never quite the ones that produced its window. A window holds
    only complete start buckets, so its newest outcome is at least an edge budget old, and the policy kept
    training meanwhile; with a greedy test, an argmax that flips in those updates freezes an edge that fails
    from some starts, and every later edge's test (run through that roll-in) is capped below the threshold.
    So when the current ``edge`` first passes, it is *held*: frozen, its window restarted at
    ``next_bucket`` (the next rollout's start bucket). It is passed to the teacher (marked learned) when a
    full window of the held policy's own episodes passes too, and released (trains again) when such a full
    window fails; its window then keeps starting at ``since``, so the failing outcomes age out of it.
    ``also`` (bool[E]): a second test an edge must pass too before it is held (``sampled_test``).
    ``also_fresh``: a second set of cohorts whose fresh window (from the same bucket) must pass too before
    a held edge is learned, and whose full failing fresh window releases it (``confirm_sampled``)."""
    e = jnp.maximum(edge, 0)
    ok, full = _start_test(c, teacher, config, since)
    active = (edge >= 0) & (teacher.status[e] == teacher_lib.ACTIVE)
    start = active & ~held[e] & ok[e] & (True if also is None else also[e])
    confirmed = active & held[e] & ok[e]
    release = active & held[e] & full[e] & ~ok[e]
    if also_fresh is not None:
        ok2, full2 = _start_test(also_fresh, teacher, config, since)
        release = release | (active & held[e] & full2[e] & ~ok2[e])
        confirmed = confirmed & ok2[e]
    held = held.at[e].set(jnp.where(start, True, jnp.where(confirmed | release, False, held[e])))
    since = since.at[e].set(jnp.where(start, jnp.asarray(next_bucket, jnp.int32), since[e]))
    return jnp.zeros_like(ok).at[e].set(confirmed), held, since


def check_order(order: str, config: teacher_lib.TeacherConfig, prefix: str = "") -> None:
    """Host-side: ``order`` is a known window order, and "start" is not combined with the plateau test
    (which compares two ring windows)."""
    if order not in WINDOW_ORDERS:
        raise ValueError(f"{prefix}window_order must be one of {', '.join(WINDOW_ORDERS)}, got {order!r}")
    if order == "start" and config.plateau:
        raise ValueError(f"{prefix}window_order='start' cannot be combined with teacher.plateau=True (the "
                         "plateau test compares ring windows); set window_order=completion")
