"""LSTS and LSTS^ct (Algorithm 1 of the appendix) as one jitted program of a PRNG key.

``make_run(config, env, env_params, spec)`` returns an ``LSTSRun`` whose ``run(key) -> RunState`` is a
single ``lax.while_loop`` over PPO iterations. Each iteration rolls out the env batch (every env runs its
own edge episode; new episodes take the teacher's current edge), records the finished learning segments in
the teacher, and takes a PPO update for every edge that has data. A *teacher step* ends when the sampled
edge has had ``episodes_per_step`` episodes, or earlier when it converges (the reference run tests
convergence after every episode; here after every rollout): then the teacher is updated with the step's
success rate, a converged edge is learned (discards, next tasks), and a new edge is sampled. The loop stops
at an accepting node, at the interaction budget, or on a NaN; with ``train_until`` it trains the learned
path's edges on until that many interactions instead of stopping at the accepting node. ``chunk`` runs at
most ``K`` iterations so the host can checkpoint and report progress in between; ``jax.vmap`` over keys
runs many seeds at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from lsts_jax import cohorts as cohorts_lib
from lsts_jax import edge_window
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents import chunk_metrics
from lsts_jax.agents.networks import where_edges
from lsts_jax.agents.ppo import PPOConfig, PPOState
from lsts_jax.curricula.common import (
    EdgeCurriculum,
    EnvBatch,
    count_iteration,
    hold_inactive,
    learn_iteration,
    per_edge_outcomes,
    reset_batch,
    run_iterations,
    tested_envs,
)
from lsts_jax.spec import SpecGraph
from lsts_jax.tasks import TaskConfig, make_context
from lsts_jax.validation import require_bools, require_positive_ints, require_train_until

TRAIN_EDGES = ("all", "current")


@dataclass(frozen=True)
class LSTSConfig:
    """Everything that defines an LSTS run (validated on construction)."""

    teacher: teacher_lib.TeacherConfig = field(default_factory=teacher_lib.TeacherConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    budget: int = 10_000_000  # env interactions per seed, roll-ins included
    log_capacity: int = 1024  # teacher steps kept for learning curves
    chunk_iterations: int = 64  # PPO iterations per host round-trip (checkpoint/progress granularity)
    # Which edges a PPO update trains: "all" edges with learning samples in the rollout, or only the
    # teacher's "current" edge (Algorithm 1 trains the sampled edge; E x cheaper updates). Samples of an
    # edge's episodes still running when the teacher switched away are then recorded but not trained.
    train_edges: str = "all"
    # Train on after the spec is learned (0: stop there, Algorithm 1): until this many interactions the
    # learned path's edges keep training, each teacher step on one of them drawn with probability
    # proportional to its windowed failure rate (``train_on_step``). The table's ``--set train_until=``: the
    # paper's t-test compares success "after 1e7 interactions", not at each method's convergence.
    train_until: int = 0
    # A failed roll-in is a failure of the edge being learned (appendix B's eq. 1: e's success is measured
    # from S0, the learned prefix included); False: only e's own segments count (the reference run).
    rollin_failures_count: bool = True
    # This share of the env batch (at least one env when > 0) runs every policy greedily (argmax), roll-ins
    # included: its steps are counted but kept out of the loss, and only its outcomes fill the teacher's
    # ring, so an edge converges when its greedy policy passes the test; the sampled envs' outcomes drive
    # the teacher's progress signal. 0: every env samples and feeds the ring (a sampled-only test).
    greedy_fraction: float = 0.125
    # Which episodes an edge's convergence test reads: its last ``teacher.window`` in "start" order (the
    # episodes one sequential env would have seen, ``lsts_jax.edge_window``; the full-task baselines' rule)
    # or in "completion" order (the teacher's ring, where a wide batch's quick successes arrive first).
    window_order: str = "start"
    # An edge marked learned keeps the parameters whose rollouts passed its test: the PPO update of the
    # iteration in which it converged is dropped for it (that update ran after the outcomes the test read,
    # and a near-tie argmax can flip in it). False: the edge keeps that last update (Algorithm 1 as written).
    keep_tested_params: bool = False
    # An edge that passes its test is first *held*: frozen (no more updates; every env whose episode targets
    # it acts greedily and feeds its test) and marked learned only when a fresh window of the frozen policy's
    # own episodes passes too; a full fresh window that fails releases it to train on
    # (``edge_window.confirm``). The learned chain is then exactly the policy that was tested. Needs
    # ``window_order="start"``. False: the first pass marks the edge learned (Algorithm 1 as written).
    confirm_learned: bool = True
    # An edge passes its test only if the sampling envs' episodes of it pass too: their last
    # ``teacher.window`` outcomes in start order, above ``teacher.threshold``, beside the greedy window. With
    # roll-in starts and ``rollin_failures_count`` that window is the composed chain's sampled success from
    # S0, so a converged chain works both ways (the greedy test alone freezes an edge while its sampled
    # policy still explores). Under ``confirm_learned`` the sampled window is read when the edge would be
    # held (a held edge's episodes are all greedy). Active with ``window_order="start"`` and a greedy share
    # only (without one every episode is sampled and feeds the one test; the completion-ordered ring has
    # no second window). False: the greedy window alone (the behaviour before this field existed).
    sampled_test: bool = True
    # Under ``task.start="reset"`` with ``task.test_start="s0"`` (and the sampled test active): as many sampling
    # envs as the greedy share start their episodes at S0 too, roll in along the learned route (counted) and
    # train on the edge; only sampling episodes that started at S0 feed the sampled test
    # (``EdgeEnvState.from_s0``). So each edge also trains where its test and the
    # composed chain run it (a roll-in leaves the agent beside the key, never on the key's cell where the
    # hand-built start puts it), and the sampled window is the chain's sampled success from S0, as under
    # roll-in starts. False: every sampling env starts at the hand-built node start (the sampled test then
    # reads those episodes).
    reset_sampled_s0: bool = True
    # LSTS^ct: whether the edge's continuation segments (begun where the previous edge just succeeded) fill its
    # sampled window too. False: only the episodes started for the edge, so that window is the composed
    # chain's sampled success from S0 (continuations still train and score the teacher; the greedy envs
    # take none). True: the behaviour before this field existed, a window that overstates the chain.
    sampled_window_continuations: bool = False
    # Under ``confirm_learned`` with the sampled test: a held edge's episodes act greedily in half of the
    # sampling envs only (the greedy share always does); the others keep sampling with the frozen
    # parameters, and the edge is learned only when a fresh sampled window of the held parameters passes
    # too (a full failing one releases it); like the greedy ones, these episodes end with the held edge (no
    # LSTS^ct continuation: a hold tests the frozen chain). Why: the sampled window that let an edge be held
    # was read while the policy trained, so the frozen chain's own sampled success is otherwise never tested. Under
    # ``reset_sampled_s0`` every env starts its episodes at S0 while the current edge is held (nothing trains
    # on it then), so both fresh windows read the chain from S0 and fill from half the batch, not from the
    # S0 share alone. False: every episode of a held edge is greedy (the behaviour before).
    confirm_sampled: bool = True

    def __post_init__(self) -> None:
        require_positive_ints(self, ("budget", "log_capacity", "chunk_iterations"))
        edge_window.check_order(self.window_order, self.teacher)
        require_bools(self, ("confirm_learned", "sampled_test", "reset_sampled_s0", "confirm_sampled",
                             "sampled_window_continuations", "keep_tested_params", "rollin_failures_count"))
        if self.confirm_learned and self.window_order != "start":
            raise ValueError("confirm_learned=True needs window_order='start' (the held edge's fresh window is "
                             "read from its start buckets); set confirm_learned=false or window_order=start")
        require_train_until(self)
        if isinstance(self.greedy_fraction, bool) or not 0.0 <= self.greedy_fraction < 1.0:
            raise ValueError(f"greedy_fraction must be in [0, 1), got {self.greedy_fraction!r}")
        if self.train_edges not in TRAIN_EDGES:
            raise ValueError(f"train_edges must be one of {TRAIN_EDGES}, got {self.train_edges!r}")
        if self.train_edges == "current" and self.task.continue_tasks:
            raise ValueError(
                "train_edges='current' cannot be combined with task.continue_tasks (LSTS^ct trains the "
                "continuation edges too); use train_edges='all'"
            )

    @property
    def steps_per_iteration(self) -> int:
        """Env steps per PPO iteration (num_envs x num_steps)."""
        return self.ppo.num_envs * self.ppo.num_steps

    @property
    def num_greedy_envs(self) -> int:
        """Envs of the batch that act greedily (``greedy_fraction``; at least one when it is > 0)."""
        if self.greedy_fraction <= 0:
            return 0
        return min(max(1, round(self.greedy_fraction * self.ppo.num_envs)), self.ppo.num_envs - 1)

    @property
    def tests_sampled(self) -> bool:
        """The sampled window is a second test (``sampled_test`` with start-ordered windows and a greedy share
        to set it beside)."""
        return self.sampled_test and self.window_order == "start" and self.num_greedy_envs > 0

    @property
    def confirms_sampled(self) -> bool:
        """A held edge is confirmed on a fresh sampled window too (``confirm_sampled`` where it applies)."""
        return self.confirm_sampled and self.confirm_learned and self.tests_sampled

    @property
    def num_s0_sampled_envs(self) -> int:
        """Sampling envs that start at S0 under reset starts (``reset_sampled_s0``; 0 where it does not apply):
        the greedy share's size, or every sampling env if there are fewer."""
        task = self.task
        if not (self.reset_sampled_s0 and self.tests_sampled and task.start == "reset" and task.test_start == "s0"):
            return 0
        return min(self.num_greedy_envs, self.ppo.num_envs - self.num_greedy_envs)

    def with_ct(self, on: bool = True) -> LSTSConfig:
        """The LSTS^ct variant of this configuration (which trains every edge with data)."""
        train_edges = "all" if on else self.train_edges
        return replace(self, task=replace(self.task, continue_tasks=on), train_edges=train_edges)


@struct.dataclass
class CurveLog:
    """One row per teacher step, preallocated (static shapes); rows past ``capacity`` are dropped."""

    interactions: jax.Array  # i32[L]
    edge: jax.Array  # i32[L] the teacher step's edge
    score: jax.Array  # f32[L] its success rate in that step
    success: jax.Array  # f32[L, E] every edge's windowed success rate
    status: jax.Array  # i32[L, E]
    length: jax.Array  # i32


@struct.dataclass
class TeacherStepState:
    """What every LSTS program's state holds besides its learner: the teacher and its current step, the
    interaction counters and the curve log (one seed; ``vmap`` adds a leading seed axis). The PPO run here
    and the DDPG + HER run of ``lsts_her`` extend it; ``maybe_end_teacher_step`` and the train driver
    read only these fields."""

    key: jax.Array
    teacher: teacher_lib.TeacherState
    cur_edge: jax.Array  # i32: the teacher's sampled edge
    step_episodes: jax.Array  # f32[E]: learning episodes recorded in this teacher step
    step_successes: jax.Array  # f32[E]
    interactions: jax.Array  # i32: every env step (roll-ins, discarded edges, everything)
    rollin_interactions: jax.Array  # i32: steps executed by learned policies on the way to an edge
    edge_interactions: jax.Array  # i32[E]: learning steps per edge
    edge_episodes: jax.Array  # i32[E]: episodes recorded per edge
    iteration: jax.Array  # i32: learner iterations (PPO iterations, DDPG cycles)
    teacher_steps: jax.Array  # i32
    converged_at: jax.Array  # i32: interactions when the accepting node was learned (-1 if not)
    nan: jax.Array  # bool: a loss became NaN; the run stopped
    log: CurveLog

    @property
    def finished(self) -> jax.Array:
        """The run stopped: spec learned or a NaN loss."""
        return self.teacher.done | self.nan


@struct.dataclass
class RunState(TeacherStepState):
    """The whole state of one LSTS run: the shared teacher-step fields, the PPO learner and the env batch."""

    learner: PPOState
    envs: EnvBatch
    stats: chunk_metrics.ChunkMetrics  # this chunk's PPO metrics per edge (``chunk_metrics.PPO_METRICS``)
    cohorts: cohorts_lib.Cohorts  # the edges' start-ordered outcomes (``window_order="start"``; else unused)
    #: the sampling envs' start-ordered outcomes, the second test of ``sampled_test`` (one bucket, never
    #: filled, otherwise)
    sampled_cohorts: cohorts_lib.Cohorts
    held: jax.Array  # bool[E]: edges passed once and frozen until a fresh window confirms (``confirm_learned``)
    since: jax.Array  # i32[E]: first start bucket each edge's test reads (-1: all; ``confirm_learned``)
    holds: jax.Array  # i32[E]: times each edge was held (each but a learned edge's last one was released)


def init_log(capacity: int, num_edges: int) -> CurveLog:
    """An empty curve log of ``capacity`` teacher steps."""
    return CurveLog(
        interactions=jnp.zeros(capacity, jnp.int32),
        edge=jnp.full(capacity, -1, jnp.int32),
        score=jnp.zeros(capacity, jnp.float32),
        success=jnp.zeros((capacity, num_edges), jnp.float32),
        status=jnp.zeros((capacity, num_edges), jnp.int32),
        length=jnp.zeros((), jnp.int32),
    )


def fresh_counters(num_edges: int, log_capacity: int) -> dict[str, jax.Array]:
    """The zeroed fields of a new run's ``TeacherStepState`` (all but ``key``, ``teacher`` and ``cur_edge``)."""
    zero_e = jnp.zeros(num_edges, jnp.float32)
    return dict(
        step_episodes=zero_e,
        step_successes=zero_e,
        interactions=jnp.zeros((), jnp.int32),
        rollin_interactions=jnp.zeros((), jnp.int32),
        edge_interactions=jnp.zeros(num_edges, jnp.int32),
        edge_episodes=jnp.zeros(num_edges, jnp.int32),
        iteration=jnp.zeros((), jnp.int32),
        teacher_steps=jnp.zeros((), jnp.int32),
        converged_at=jnp.full((), -1, jnp.int32),
        nan=jnp.zeros((), bool),
        log=init_log(log_capacity, num_edges),
    )


def maybe_end_teacher_step(
    s: TeacherStepState, key: jax.Array, arrays: Any, tcfg: teacher_lib.TeacherConfig, log_capacity: int,
    continue_tasks: bool = False, passed: jax.Array | None = None,
) -> TeacherStepState:
    """End the teacher step if the current edge converged or had ``episodes_per_step`` episodes.

    ``s`` is a ``TeacherStepState``: the PPO ``RunState`` here or the DDPG + HER one of ``lsts_her``.
    Convergence is tested after every rollout / cycle, on the teacher's ring or, if given, ``passed``
    (bool[E], ``edge_window.passed``).
    """
    e = s.cur_edge
    conv = teacher_lib.converged(s.teacher, e, tcfg) if passed is None else (e >= 0) & passed[jnp.maximum(e, 0)]
    step_end = conv | (s.step_episodes[e] >= tcfg.episodes_per_step)
    return jax.lax.cond(
        step_end,
        lambda st: end_teacher_step(st, conv, key, arrays, tcfg, log_capacity, continue_tasks),
        lambda st: st,
        s,
    )


def end_teacher_step(
    s: TeacherStepState, conv: jax.Array, key: jax.Array, arrays: Any, tcfg: teacher_lib.TeacherConfig,
    log_capacity: int, continue_tasks: bool = False,
) -> TeacherStepState:
    """Update_Teacher, Convergence -> Learned/Discarded/Next_Tasks, log a curve row, sample anew."""
    e = s.cur_edge
    num_edges = s.step_episodes.shape[0]
    has = s.step_episodes > 0
    score = s.step_successes / jnp.maximum(s.step_episodes, 1.0)
    teacher = teacher_lib.update(s.teacher, e, score[e], tcfg, apply=~conv)
    if continue_tasks:
        # LSTS^ct: continuation tasks played in this step update the teacher too (not the sampled e).
        def upd(i, t):
            return teacher_lib.update(t, i, score[i], tcfg, apply=has[i] & (i != e))

        teacher = jax.lax.fori_loop(0, num_edges, upd, teacher)
    teacher = jax.lax.cond(conv, lambda t: teacher_lib.on_learned(t, e, arrays, tcfg), lambda t: t, teacher)
    done_now = teacher.done & ~s.teacher.done
    log = log_row(s.log, s.interactions, e, score[e], teacher, tcfg, log_capacity)
    nxt = teacher_lib.sample(teacher, key, tcfg)
    return s.replace(
        teacher=teacher,
        cur_edge=jnp.where(teacher.done, e, nxt),
        step_episodes=jnp.zeros_like(s.step_episodes),
        step_successes=jnp.zeros_like(s.step_successes),
        teacher_steps=s.teacher_steps + 1,
        converged_at=jnp.where(done_now, s.interactions, s.converged_at),
        log=log,
    )


def log_row(log: CurveLog, interactions: jax.Array, edge: jax.Array, score: jax.Array,
            teacher: teacher_lib.TeacherState, tcfg: teacher_lib.TeacherConfig, log_capacity: int) -> CurveLog:
    """Append one teacher step's row (its edge and score, every edge's windowed success and status)."""
    row = jnp.minimum(log.length, log_capacity - 1)
    write = log.length < log_capacity
    return CurveLog(
        interactions=log.interactions.at[row].set(jnp.where(write, interactions, log.interactions[row])),
        edge=log.edge.at[row].set(jnp.where(write, edge, log.edge[row])),
        score=log.score.at[row].set(jnp.where(write, score, log.score[row])),
        success=log.success.at[row].set(
            jnp.where(write, teacher_lib.success_rate(teacher, tcfg), log.success[row])
        ),
        status=log.status.at[row].set(jnp.where(write, teacher.status, log.status[row])),
        length=log.length + write.astype(jnp.int32),
    )


def learned_path_mask(teacher: teacher_lib.TeacherState, arrays: Any, num_edges: int) -> jax.Array:
    """bool[E]: the edges of the learned path q0 -> F (all False before the spec is learned)."""
    path = teacher_lib.learned_path(teacher, arrays)
    return jnp.zeros(num_edges, bool).at[jnp.where(path >= 0, path, num_edges)].set(True, mode="drop")


def train_on_edge(teacher: teacher_lib.TeacherState, arrays: Any, tcfg: teacher_lib.TeacherConfig,
                  key: jax.Array) -> jax.Array:
    """i32: an edge of the learned path, drawn with probability proportional to its windowed failure rate.

    The composed policy succeeds with the product of its edges' success rates, so the weakest edge bounds
    it; drawing (not taking the argmin of a noisy 100-episode window) keeps every edge of the path trained
    (a floor of 1 % failure each) so that none drifts while another is polished.
    """
    path = teacher_lib.learned_path(teacher, arrays)
    on_path = path >= 0
    fail = 1.0 - teacher_lib.success_rate(teacher, tcfg)[jnp.maximum(path, 0)]
    weight = jnp.where(on_path, jnp.maximum(fail, 0.01), 0.0)
    return path[jax.random.categorical(key, jnp.log(weight))]


def train_on_step(s: TeacherStepState, key: jax.Array, arrays: Any, tcfg: teacher_lib.TeacherConfig,
                  log_capacity: int) -> TeacherStepState:
    """The teacher step after the spec is learned (``train_until``): when the current edge has had its
    ``episodes_per_step`` episodes, log the step and move on to ``train_on_edge``'s draw. The teacher's
    statuses, Q values and ``converged_at`` stay as they were at convergence."""
    e = s.cur_edge

    def switch(st: TeacherStepState) -> TeacherStepState:
        score = st.step_successes[e] / jnp.maximum(st.step_episodes[e], 1.0)
        return st.replace(
            cur_edge=train_on_edge(st.teacher, arrays, tcfg, key),
            step_episodes=jnp.zeros_like(st.step_episodes),
            step_successes=jnp.zeros_like(st.step_successes),
            teacher_steps=st.teacher_steps + 1,
            log=log_row(st.log, st.interactions, e, score, st.teacher, tcfg, log_capacity),
        )

    return jax.lax.cond(s.step_episodes[e] >= tcfg.episodes_per_step, switch, lambda st: st, s)


def still_training(s: TeacherStepState, budget: int, train_until: int) -> jax.Array:
    """bool: the run goes on: no NaN, budget left, and the spec not yet learned or ``train_until`` not reached."""
    learning = ~s.teacher.done | (s.interactions < train_until)
    return ~s.nan & (s.interactions < budget) & learning


class LSTSRun(EdgeCurriculum):
    """The pieces of one LSTS configuration on one env and spec (see module docstring)."""

    name = "lsts"
    learner = "ppo"
    #: ``_iteration(s, active)`` keeps a stopped seed's state itself (``run_iterations(guarded=True)``)
    guarded_iteration = True

    def __init__(self, config: LSTSConfig, env: Any, env_params: Any, spec: SpecGraph):
        super().__init__(config, env, env_params, spec)
        g = config.num_greedy_envs
        #: bool[B] (None without a greedy share): the envs that act greedily (``greedy_fraction``)
        self.greedy_envs = None if g == 0 else jnp.arange(config.ppo.num_envs) < g
        n0 = config.num_s0_sampled_envs
        index = jnp.arange(config.ppo.num_envs)
        #: bool[B] (None unless ``reset_sampled_s0`` applies): the sampling envs that start at S0 under reset
        #: starts (the sampled test reads the sampling episodes from S0: theirs, and during a
        #: ``confirm_sampled`` hold every sampling env's)
        self.s0_sampled_envs = None if n0 == 0 else (index >= g) & (index < g + n0)
        #: bool[B] (None: all): the envs in which a held edge's episodes act greedily (``confirm_sampled``)
        self.held_greedy_envs = None
        if config.confirms_sampled:  # half of the sampling envs keep sampling (the highest indices)
            self.held_greedy_envs = index < config.ppo.num_envs - max(1, (config.ppo.num_envs - g) // 2)

    # -- construction ----------------------------------------------------------------------------
    def init(self, key: jax.Array) -> RunState:
        cfg, E = self.config, self.num_edges
        k_learner, k_sample, k_env, key = jax.random.split(key, 4)
        teacher = teacher_lib.init(self.arrays, cfg.teacher)
        cur = teacher_lib.sample(teacher, k_sample, cfg.teacher)
        envs = reset_batch(self.task_env, k_env, make_context(teacher, self.arrays, cur), cfg.ppo.num_envs,
                           self._starts_s0(self.greedy_envs))
        learner = self.agent.init(k_learner, envs.obs[0])
        stats = chunk_metrics.init(chunk_metrics.PPO_METRICS, self.agent.num_edges)
        return RunState(
            key=key, teacher=teacher, learner=learner, envs=envs, cur_edge=cur, stats=stats,
            cohorts=self._init_cohorts(), sampled_cohorts=self._init_sampled_cohorts(), held=jnp.zeros(E, bool),
            since=jnp.full(E, -1, jnp.int32),
            holds=jnp.zeros(E, jnp.int32),
            **fresh_counters(E, cfg.log_capacity),
        )

    def _starts_s0(self, greedy: jax.Array | None) -> jax.Array | None:
        """bool[B]: the envs whose episodes start as test episodes (``EdgeTaskEnv.reset``'s ``test``)."""
        if self.s0_sampled_envs is None:
            return greedy
        return self.s0_sampled_envs if greedy is None else greedy | self.s0_sampled_envs

    def _s0_envs(self, s: RunState) -> jax.Array | None:
        """bool[B] (None unless ``reset_sampled_s0`` applies): the sampling envs whose next episode starts at
        S0: the S0 share, and under ``confirm_sampled`` every env while the current edge is held (nothing
        trains then, and both of its fresh windows read only episodes from S0)."""
        if self.s0_sampled_envs is None or not self.config.confirms_sampled:
            return self.s0_sampled_envs
        return self.s0_sampled_envs | s.held[jnp.maximum(s.cur_edge, 0)]

    def _init_cohorts(self) -> cohorts_lib.Cohorts:
        """The edge cohorts of ``window_order="start"`` (one bucket, never filled, otherwise)."""
        cfg = self.config
        g = cfg.num_greedy_envs or cfg.ppo.num_envs  # the envs whose outcomes feed the test
        # under reset starts the greedy test envs roll in from S0 (``task.test_start="s0"``)
        from_s0 = cfg.task.start != "reset" or (cfg.task.test_start == "s0" and cfg.num_greedy_envs > 0)
        return edge_window.init_for(cfg, self.num_edges, self.arrays.accepting.shape[0], g, from_s0=from_s0)

    def _init_sampled_cohorts(self) -> cohorts_lib.Cohorts:
        """The sampling envs' cohorts of ``sampled_test`` (one bucket, never filled, otherwise)."""
        cfg = self.config
        if not cfg.tests_sampled:
            return cohorts_lib.init(self.num_edges, 1)
        n = cfg.num_s0_sampled_envs or cfg.ppo.num_envs - cfg.num_greedy_envs
        return edge_window.init_for(cfg, self.num_edges, self.arrays.accepting.shape[0], n,
                                    from_s0=cfg.task.start != "reset" or cfg.num_s0_sampled_envs > 0)

    # -- the loop --------------------------------------------------------------------------------
    def running(self, s: RunState) -> jax.Array:
        return still_training(s, self.config.budget, self.config.train_until)

    def _iteration(self, s: RunState, active: jax.Array | None = None) -> RunState:
        """One PPO iteration and teacher step; ``active`` False (a stopped seed): ``s`` unchanged
        (``run_iterations``' guarded loop)."""
        cfg, tcfg, E = self.config, self.config.teacher, self.num_edges
        before = s
        key, k_roll, k_upd, k_sample = jax.random.split(s.key, 4)
        ctx = make_context(s.teacher, self.arrays, s.cur_edge)
        focus = s.cur_edge[None] if cfg.train_edges == "current" else None
        trainable = None  # Algorithm 1: the ACTIVE edges
        if cfg.train_until:  # after the spec is learned, only the learned path trains on (``train_on_step``)
            active = s.teacher.status == teacher_lib.ACTIVE
            trainable = jnp.where(s.teacher.done, learned_path_mask(s.teacher, self.arrays, E), active)
        greedy = self.greedy_envs
        frozen = s.held if cfg.confirm_learned else None
        greedy_targets = frozen if greedy is not None else None
        envs, teacher, learner, infos, nan, stats = learn_iteration(
            self.agent,
            self.task_env,
            s.learner,
            s.envs,
            s.teacher,
            ctx,
            k_roll,
            k_upd,
            cfg.ppo.num_steps,
            s.nan,
            focus=focus,
            trainable=trainable,
            rollin_failures_count=cfg.rollin_failures_count,
            greedy=greedy,
            stats=s.stats,
            frozen=frozen,
            greedy_targets=greedy_targets,
            s0_envs=self._s0_envs(s),
            held_envs=self.held_greedy_envs,
            active=active,
        )
        tested = (None if greedy is None
                  else tested_envs(greedy[None, :], greedy_targets, infos.target, self.held_greedy_envs))
        # the teacher step's score (progress signal, episodes_per_step): the sampling envs' outcomes
        episodes, successes = per_edge_outcomes(
            infos, E, cfg.rollin_failures_count, envs=None if tested is None else ~tested
        )

        s = count_iteration(
            s, infos, episodes, cfg.steps_per_iteration, key=key, teacher=teacher, learner=learner, envs=envs,
            nan=nan, stats=stats, step_episodes=s.step_episodes + episodes,
            step_successes=s.step_successes + successes,
        )
        s = self._observe(s, infos, tested, greedy_targets)

        def teacher_step(st: RunState) -> RunState:
            sampled_ok = None
            if cfg.tests_sampled:
                sampled_ok = edge_window.passed("start", st.sampled_cohorts, st.teacher, tcfg)
            if cfg.confirm_learned:  # (implies window_order="start")
                passed, held, since = edge_window.confirm(
                    st.cohorts, st.teacher, tcfg, st.held, st.since, st.cur_edge, st.iteration, also=sampled_ok,
                    also_fresh=st.sampled_cohorts if cfg.confirms_sampled else None)
                st = st.replace(held=held, since=since, holds=st.holds + (held & ~st.held).astype(jnp.int32))
            else:
                passed = None if cfg.window_order != "start" else edge_window.passed(
                    cfg.window_order, st.cohorts, st.teacher, tcfg)
                if sampled_ok is not None:
                    passed = passed & sampled_ok
            return maybe_end_teacher_step(
                st, k_sample, self.arrays, tcfg, cfg.log_capacity, continue_tasks=cfg.task.continue_tasks,
                passed=passed,
            )

        if not cfg.train_until:  # Algorithm 1 (the program is the one it was before train_until existed)
            return hold_inactive(active, self._keep_tested(before, teacher_step(s)), before)
        return hold_inactive(active, self._keep_tested(before, jax.lax.cond(
            s.teacher.done, lambda st: train_on_step(st, k_sample, self.arrays, tcfg, cfg.log_capacity),
            teacher_step, s,
        )), before)

    def _keep_tested(self, before: RunState, after: RunState) -> RunState:
        """With ``keep_tested_params``: the edges this iteration marked learned get back the parameters (and
        Adam state) of ``before``, the ones whose rollouts their test read."""
        if not self.config.keep_tested_params:
            return after
        learned = teacher_lib.LEARNED
        newly = (after.teacher.status == learned) & (before.teacher.status != learned)
        old, new = before.learner, after.learner
        return after.replace(learner=new.replace(
            params=where_edges(newly, old.params, new.params),
            opt_state=where_edges(newly, old.opt_state, new.opt_state),
        ))

    def _observe(self, s: RunState, infos: Any, tested: jax.Array | None, greedy_targets: jax.Array | None
                 ) -> RunState:
        """See the iteration's step reports ([T, B]) before the teacher step may end: the edge cohorts of
        ``window_order="start"`` (the outcomes the ring got: ``tested``, the greedy share's and, with
        ``greedy_targets``, those of the episodes of held edges)."""
        cfg = self.config
        if cfg.window_order != "start":
            return s
        running = None
        if tested is not None:
            running = tested_envs(self.greedy_envs, greedy_targets, s.envs.state.target, self.held_greedy_envs)
        c = edge_window.observe(s.cohorts, s.iteration - 1, cfg.ppo.num_steps, infos, s.envs.state,
                                cfg.rollin_failures_count, envs=tested, running_envs=running)
        if not cfg.tests_sampled:
            return s.replace(cohorts=c)
        sampled, sampled_running = ~tested, ~running
        if self.s0_sampled_envs is not None:  # reset starts: only the sampling episodes that started at S0
            sampled, sampled_running = sampled & infos.from_s0, sampled_running & s.envs.state.from_s0
        sc = edge_window.observe(s.sampled_cohorts, s.iteration - 1, cfg.ppo.num_steps, infos, s.envs.state,
                                 cfg.rollin_failures_count, envs=sampled, running_envs=sampled_running,
                                 continuations=cfg.sampled_window_continuations)
        return s.replace(cohorts=c, sampled_cohorts=sc)

    def run(self, key: jax.Array) -> RunState:
        return jax.lax.while_loop(self.running, self._iteration, self.init(key))

    def converged(self, s: RunState) -> jax.Array:
        """bool: an accepting node was reached by learned edges."""
        return s.teacher.done

    #: the policy modes ``lsts_jax.driver`` evaluates: sampled (False) and greedy (True)
    eval_modes = (False, True)

    def evaluator(self, episodes: int = 100, greedy: bool = False):
        """A jittable ``evaluate(state, key) -> EvalResult`` of the composed chain (``evaluate.make_evaluator``)."""
        from lsts_jax.evaluate import make_evaluator

        ev = make_evaluator(
            self.env, self.env_params, self.arrays, self.config.task, self.agent, episodes=episodes, greedy=greedy
        )
        return lambda s, key: ev(s.learner.params, s.teacher, key)

    def chunk(self, s: RunState) -> RunState:
        """At most ``chunk_iterations`` more iterations (the host checkpoints between chunks)."""
        return run_iterations(self.running, self._iteration, s, self.config.chunk_iterations,
                              guarded=self.guarded_iteration)


def make_run(config: LSTSConfig, env: Any, env_params: Any, spec: SpecGraph) -> LSTSRun:
    """Build the LSTS program for this configuration, env and specification."""
    return LSTSRun(config, env, env_params, spec)
