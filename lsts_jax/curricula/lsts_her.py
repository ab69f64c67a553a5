"""LSTS with DDPG + HER edge learners (the paper's Panda setting) as one jitted, seed-vmappable program.

Same outer shape as ``lsts.LSTSRun`` (``init(key) -> RunState``, ``chunk(state)``, ``run(key)``; the
RunState has ``interactions``, ``rollin_interactions``, ``edge_interactions``, ``teacher``, ``log``, ...),
so ``lsts_jax.driver`` drives, checkpoints and summarises it like the PPO curriculum. One *iteration* is
one DDPG + HER cycle for the teacher's current edge e = (q, p):

1. ``ddpg.num_envs`` episodes start in S0 (``env.reset``) and roll in along the learned edges to q with
   their deterministic policies (``drive``: each segment has ``task.edge_budget`` steps; these steps are
   counted as roll-in interactions). A roll-in that fails (time-out or a reach-avoid failure of the
   rolling edge) makes the episode a failure of e (``rollin_failures_count``, default: appendix B's
   eq. 1 measures e's success from S0) and e's phase is skipped for it (no data, no steps).
2. The rolled-in episodes run e's exploring policy for exactly ``task.edge_budget`` steps (whole episodes
   for HER; all counted as e's interactions); with ``greedy_fraction`` > 0 that fraction of them runs e's
   deterministic policy instead, and only those outcomes go to the teacher (step 4). The policy sees
   ``concat(observation, desired goal of p)``, where the 3-D goal view is
   ``env.edge_goal_from_goals(achieved, desired, i)`` for e's proposition i; with ``edge_context``
   (default) the observation also carries the other propositions' targets (``env.edge_context_from_goals``).
   The outcome is the first decisive event (``tasks.step_outcome``): success = p holds and, with
   ``hold_reached`` (default), every proposition reached on the way to q still holds (the cube placed
   first is still at its target); failure = reach-avoid violated (another out-edge of q triggers, or a
   reached proposition breaks) before that.
3. The episodes go into e's HER ring (``agents.replay``; achieved/desired = e's goal view, so 'future'
   relabelling uses cube i's positions; ``keep`` = e's reach-avoid constraints per state, see below),
   e's normalisers are updated, and ``ddpg_her.learn(focus=[e])``
   takes ``ddpg.n_batches`` gradient steps for e only (every other edge stays bit-identical).
4. The outcomes (of the deterministic episodes only, with ``greedy_fraction``) are recorded in the
   teacher; the teacher step ends as in ``lsts`` (converged, or ``teacher.episodes_per_step``
   episodes): ``lsts.maybe_end_teacher_step`` (update, learn/discard/next
   tasks, curve row, new sample).

The loop stops at an accepting node or at the interaction budget. The HER reward is the goal-conditioned
reward of cube i (relabellable) and, with ``avoid_reward`` (default), -1 in every state that breaks e's
reach-avoid constraints (``tasks.edge_constraints_hold``: a cube placed earlier left its target, or
another out-edge of q triggered). Relabelling changes the goal, never these constraints. Without it the
learner of a second edge is never told that the first cube must stay, and its success from S0
plateaus (measured on an H200: q2 -p1-> q3 at 0.33-0.52 from S0 for the last 3e6-4e6 interactions of a seed).
Per-edge outcome counts of the teacher's episodes (``edge_outcomes``: success, broken constraint,
time-out, failed roll-in) go to summary.json. The machinery (roll-in, collection, one cycle with its
accounting, evaluation) lives in ``HEREdgeRun``, which DiRL with DDPG + HER edges (``curricula.dirl_her``)
shares.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from lsts_jax import teacher as teacher_lib
from lsts_jax.agents import chunk_metrics, ddpg_her
from lsts_jax.agents.ddpg_her import DDPGHERConfig, DDPGState, env_batched
from lsts_jax.agents.networks import where_edges
from lsts_jax.agents.replay import EpisodeBuffer, Episodes, add_episodes, init_buffer
from lsts_jax.curricula.common import run_iterations
from lsts_jax.curricula.lsts import TeacherStepState, fresh_counters, maybe_end_teacher_step
from lsts_jax.evaluate import EvalResult
from lsts_jax.spec import SpecGraph
from lsts_jax.tasks import TaskConfig, edge_constraints_hold, node_seen_table, step_outcome
from lsts_jax.validation import require_positive_int, require_positive_ints

S = TypeVar("S")  # a run state of a curriculum with DDPG + HER edges


@dataclass(frozen=True)
class LSTSHERConfig:
    """An LSTS run with DDPG + HER edge policies (validated on construction)."""

    teacher: teacher_lib.TeacherConfig = field(default_factory=teacher_lib.TeacherConfig)
    # edge_budget = steps of an edge episode (panda-gym: 50) and of each roll-in segment; only
    # start="rollin" and continue_tasks=False are supported here.
    task: TaskConfig = field(default_factory=lambda: TaskConfig(edge_budget=50))
    ddpg: DDPGHERConfig = field(default_factory=DDPGHERConfig)
    # reach-avoid: propositions reached on the way to q must keep holding (PandaPush2: the cube placed first
    # stays placed). False: the automaton's own semantics, where q1 -p2-> q3 reads only p2 (F(p1) & F(p2));
    # the converged H100 run of bench/RESULTS.md used it
    hold_reached: bool = True
    rollin_failures_count: bool = True  # a failed roll-in is a failure of the target edge
    # The teacher's signal. 0: every edge episode, all of them exploring (Gaussian noise + random actions),
    # whose success saturates well below the policy's (PandaPush: 0.68 exploring at 0.90 deterministic),
    # so a 0.93 threshold may never be met. > 0: that fraction of each cycle's episodes (at least one) runs
    # the deterministic policy, and only those are the teacher's outcomes; every episode is still stored,
    # learned from and counted.
    greedy_fraction: float = 0.0
    # The HER reward is -1 where e's reach-avoid constraints are broken (a placed cube knocked off its
    # target, another out-edge triggered), so the learner sees the task the teacher measures. False:
    # the plain goal-reaching reward of e's cube (the reward before this field existed).
    avoid_reward: bool = True
    # The edge policy also sees the targets of the other propositions (``env.edge_context_from_goals``; never
    # relabelled), as panda-gym's policy sees the whole desired goal. Without them the held edge's
    # constraint, "the cube placed first stays within 0.05 m of its target", depends on a target the
    # policy and critic never see, and the first edges cannot tell where the other cube must not go.
    # False: the edge's own 3-D goal view only (before this field existed).
    edge_context: bool = True
    budget: int = 20_000_000  # env interactions per seed, roll-ins included
    log_capacity: int = 1024  # teacher steps kept for learning curves
    chunk_iterations: int = 50  # DDPG cycles per host round-trip

    def __post_init__(self) -> None:
        require_positive_ints(self, ("budget", "log_capacity", "chunk_iterations"))
        if not 0.0 <= self.greedy_fraction <= 1.0:
            raise ValueError(f"greedy_fraction must be in [0, 1], got {self.greedy_fraction!r}")
        if self.task.start != "rollin":
            raise ValueError(
                f"task.start={self.task.start!r} is not supported with DDPG + HER (no hand-built node "
                "starts); use start='rollin'"
            )
        if self.task.continue_tasks:
            raise ValueError("task.continue_tasks (LSTS^ct) is not supported with DDPG + HER; use lsts")


@struct.dataclass
class RunState(TeacherStepState):
    """The whole state of one LSTS + DDPG/HER run: the shared teacher-step fields (failed roll-ins count
    in ``edge_episodes``), the DDPG learner and the per-edge HER rings."""

    learner: DDPGState
    buffer: EpisodeBuffer
    #: i32[E, 4]: the teacher's episodes of each edge by outcome: success, broken constraint (reach-avoid
    #: failure), time-out, failed roll-in (see OUTCOMES)
    edge_outcomes: jax.Array
    stats: chunk_metrics.ChunkMetrics  # this chunk's DDPG metrics per edge (``chunk_metrics.DDPG_METRICS``)


#: the columns of ``RunState.edge_outcomes``
OUTCOMES = ("success", "broken", "timeout", "rollin_failed")


@struct.dataclass
class Collected:
    """One cycle's edge episodes of the current edge (leading axis M = ddpg.num_envs)."""

    episodes: Episodes  # the edge phase, in e's goal view
    rolled_in: jax.Array  # bool[M]: reached e's source node (e's phase ran)
    success: jax.Array  # bool[M]: e succeeded (False where the roll-in failed)
    broken: jax.Array  # bool[M]: e's first decisive event was a reach-avoid failure
    rollin_steps: jax.Array  # i32: live roll-in steps of the batch
    signal: jax.Array  # bool[M]: the teacher records this episode's outcome (see greedy_fraction)


def edge_goal_index(spec: SpecGraph, propositions: tuple[str, ...]) -> np.ndarray:
    """int32[E]: the proposition whose goal view edge e's policy is conditioned on (its one positive literal)."""
    out = []
    for i, (s, d, props) in enumerate(spec.edges):
        if len(props) != 1:
            raise ValueError(
                f"DDPG + HER edges need exactly one positive proposition (its goal view); edge {i} "
                f"q{s}->q{d} has {sorted(props) or 'none'}"
            )
        out.append(propositions.index(next(iter(props))))
    return np.asarray(out, np.int32)


class HEREdgeRun:
    """What every curriculum with DDPG + HER edges shares, on one goal-conditioned env and spec: the roll-in
    (``drive``), one cycle's episodes of an edge (``collect``), one whole cycle with its accounting
    (``cycle``) and the composed evaluation (``evaluator``). LSTS (``LSTSHERRun``) and DiRL
    (``curricula.dirl_her``) add only which edge a cycle trains and when the run ends.

    The env follows the brax API (``reset(key)``, ``step(state, action)``) and adds ``labels``,
    ``goal_slices``, ``obs_dim``, ``action_size``, ``compute_reward`` and
    ``edge_goal_from_goals(achieved, desired, i)``, optionally ``edge_context_from_goals(desired, i)``
    (envs_jax.panda.push2.PandaPush2 has both). The config has the fields of ``LSTSHERConfig``.
    """

    learner = "ddpg_her"

    #: the driver evaluates only the deterministic policy (DDPG has no stochastic one).
    eval_modes = (True,)

    def __init__(self, config: LSTSHERConfig, env: Any, env_params: Any, spec: SpecGraph):
        spec.validate(env.propositions)
        for name in ("edge_goal_from_goals", "goal_slices", "compute_reward", "obs_dim", "action_size"):
            if not hasattr(env, name):
                raise ValueError(f"LSTS with DDPG + HER needs a goal-conditioned env; {type(env).__name__} "
                                 f"has no {name!r}")
        self.config, self.env, self.env_params, self.spec = config, env, env_params, spec
        self.arrays = spec.arrays_for(env.propositions)
        self.num_edges = spec.num_edges
        self.num_nodes = int(self.arrays.accepting.shape[0])
        self.goal_index = jnp.asarray(edge_goal_index(spec, tuple(env.propositions)))
        self.T = config.task.edge_budget
        M = config.ddpg.num_envs
        #: deterministic signal episodes per cycle (0: the teacher sees every, exploring, episode)
        self.greedy_envs = 0 if config.greedy_fraction == 0 else min(M, max(1, round(config.greedy_fraction * M)))
        sl = env.goal_slices
        probe = jnp.zeros(sl["achieved_goal"].stop - sl["achieved_goal"].start)
        self.goal_size = int(jax.eval_shape(lambda a: env.edge_goal_from_goals(a, a, 0)[0], probe).shape[-1])
        #: the edge context's size (0 without ``edge_context`` or where the env has none)
        self.context_size = 0
        if config.edge_context and hasattr(env, "edge_context_from_goals"):
            self.context_size = int(jax.eval_shape(lambda d: env.edge_context_from_goals(d, 0), probe).shape[-1])
        #: the policy's observation: the env's observation, then the edge context
        self.obs_size, self.act_size = int(env.obs_dim) + self.context_size, int(env.action_size)
        self.agent = ddpg_her.DDPGHER(config.ddpg, self.obs_size, self.goal_size, self.act_size, self.num_edges)
        batched = lambda f: env_batched(f, config.ddpg.env_batch)
        self._reset = batched(env.reset)
        self._step = batched(env.step)
        self._labels = batched(lambda s: env.labels(s, env_params))

    # -- views of an env state ----------------------------------------------------------------------
    def _views(self, states: Any, prop: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(observation with the edge context, achieved, desired) of the batch, the goals in proposition
        ``prop``'s view."""
        sl = self.env.goal_slices
        obs, desired = states.obs, states.obs[..., sl["desired_goal"]]
        ag, dg = self.env.edge_goal_from_goals(obs[..., sl["achieved_goal"]], desired, prop)
        o = obs[..., sl["observation"]]
        if self.context_size:
            o = jnp.concatenate([o, self.env.edge_context_from_goals(desired, prop)], -1)
        return o, ag, dg

    def _outcome(self, seen: jax.Array, edge: jax.Array, labels: jax.Array) -> tuple[jax.Array, jax.Array]:
        cfg = self.config
        judge = lambda e, lab: step_outcome(
            self.arrays, seen, e, lab, cfg.task.avoid_other_edges, cfg.hold_reached
        )
        return jax.vmap(judge)(edge, labels)

    def _constraints_hold(self, seen: jax.Array, edge: jax.Array, labels: jax.Array) -> jax.Array:
        cfg = self.config
        holds = lambda e, lab: edge_constraints_hold(
            self.arrays, seen, e, lab, cfg.task.avoid_other_edges, cfg.hold_reached
        )
        return jax.vmap(holds)(edge, labels)

    # -- roll-in / evaluation: follow the learned route ----------------------------------------------
    def drive(
        self, agent: DDPGState, teacher: teacher_lib.TeacherState, states: Any, goal: jax.Array, key: jax.Array
    ) -> tuple[Any, jax.Array, jax.Array, jax.Array]:
        """Run the learned edges' deterministic policies from every env's q0 towards node ``goal`` (i32).

        Each segment has ``edge_budget`` steps; an env stops (frozen, no more steps counted) when it
        reaches ``goal`` or fails (time-out, reach-avoid, no learned route). A ``lax.while_loop`` that
        ends when every env has stopped. Returns (states, reached bool[M], node i32[M], live steps i32).
        """
        cond, body, c0 = self._drive_loop(agent, teacher, states, goal, key)
        _, states, node, _, status, n, _ = jax.lax.while_loop(cond, body, c0)
        return states, status == 1, node, n

    def drive_trajectory(
        self, agent: DDPGState, teacher: teacher_lib.TeacherState, states: Any, goal: jax.Array, key: jax.Array
    ) -> tuple[Any, jax.Array, jax.Array, jax.Array]:
        """:meth:`drive`, step by step, for pictures: the same steps (same keys), kept for the longest
        horizon (``edge_budget`` x path edges; an env that has stopped stays frozen).

        Returns (states with a leading time axis H, node i32[H, M], status i32[H, M]: 0 moving, 1 arrived,
        2 failed, length i32[M]: steps until each env stopped). The states after ``length`` steps are
        :meth:`drive`'s.
        """
        _, body, c0 = self._drive_loop(agent, teacher, states, goal, key)

        def step(c, _):
            c = body(c)
            return c, (c[1], c[2], c[4])

        _, (traj, node, status) = jax.lax.scan(step, c0, length=self.T * max(self.num_nodes - 1, 1))
        before = jnp.concatenate([c0[4][None], status[:-1]])  # each step's status when it began
        length = jnp.sum(before == 0, axis=0).astype(jnp.int32)  # the steps an env took while moving
        return traj, node, status, length

    def _drive_loop(
        self, agent: DDPGState, teacher: teacher_lib.TeacherState, states: Any, goal: jax.Array, key: jax.Array
    ) -> tuple[Any, Any, tuple]:
        """The (cond, body, initial carry) of :meth:`drive`'s loop; carry = (t, states, node, segment step,
        status, live steps, key)."""
        M = states.obs.shape[0]
        route = teacher_lib.rollin_route(teacher, self.arrays)
        seen = node_seen_table(teacher, self.arrays)
        goal = jnp.broadcast_to(jnp.asarray(goal, jnp.int32), (M,))
        max_steps = self.T * max(self.num_nodes - 1, 1)
        node0 = jnp.zeros(M, jnp.int32)
        status0 = jnp.where(node0 == goal, 1, 0).astype(jnp.int32)  # 0 moving, 1 arrived, 2 failed

        def cond(c):
            t, _, _, _, status, _, _ = c
            return (t < max_steps) & jnp.any(status == 0)

        def body(c):
            t, st, node, seg_t, status, n, k = c
            k, k_act = jax.random.split(k)
            live = status == 0
            x = route[node, goal]
            xs = jnp.maximum(x, 0)
            o, _, g = self._views(st, self.goal_index[xs])
            a = ddpg_her.act(agent, jnp.concatenate([o, g], -1), xs, k_act, False)
            st2 = self._step(st, a)
            succ, fail = self._outcome(seen, xs, self._labels(st2))
            seg_t = seg_t + live.astype(jnp.int32)
            node2 = jnp.where(live & succ, self.arrays.edge_dst[xs], node)
            stop_fail = (x < 0) | fail | (~succ & (seg_t >= self.T))
            new_status = jnp.where(node2 == goal, 1, jnp.where(stop_fail, 2, 0))
            st = where_edges(live, st2, st)
            return (
                t + 1,
                st,
                node2,
                jnp.where(live & succ, 0, seg_t),
                jnp.where(live, new_status, status).astype(jnp.int32),
                n + jnp.sum(live).astype(jnp.int32),
                k,
            )

        c0 = (jnp.zeros((), jnp.int32), states, node0, jnp.zeros(M, jnp.int32), status0,
              jnp.zeros((), jnp.int32), key)
        return cond, body, c0

    # -- one cycle's episodes --------------------------------------------------------------------------
    def collect(
        self, agent: DDPGState, teacher: teacher_lib.TeacherState, edge: jax.Array, key: jax.Array
    ) -> Collected:
        """``ddpg.num_envs`` episodes of ``edge``: reset in S0, roll in to its source, explore for T steps."""
        M, T = self.config.ddpg.num_envs, self.T
        k_reset, k_rollin, k_edge = jax.random.split(key, 3)
        edge = jnp.asarray(edge, jnp.int32)
        states = self._reset(jax.random.split(k_reset, M))
        states, rolled_in, _, rollin_steps = self.drive(agent, teacher, states, self.arrays.edge_src[edge], k_rollin)
        seen = node_seen_table(teacher, self.arrays)
        prop = self.goal_index[edge]
        edges = jnp.full(M, edge)
        greedy = jnp.arange(M) >= M - self.greedy_envs  # the last ``greedy_envs`` envs act deterministically
        explore = ~greedy[:, None]

        def body(c, k):
            st, status = c
            st2, status, (o, ag, a, labels) = self._edge_step(agent, seen, edges, prop, st, status, k, explore)
            return (st2, status), (o, ag, a, self._constraints_hold(seen, edges, labels))

        (final, status), (o, ag, a, keep) = jax.lax.scan(
            body, (states, jnp.zeros(M, jnp.int32)), jax.random.split(k_edge, T)
        )
        keep0 = self._constraints_hold(seen, edges, self._labels(states))
        o_f, ag_f, _ = self._views(final, prop)
        g0 = self._views(states, prop)[2]
        eps = Episodes(
            obs=jnp.concatenate([o, o_f[None]]).swapaxes(0, 1),
            ag=jnp.concatenate([ag, ag_f[None]]).swapaxes(0, 1),
            goal=g0,
            act=a.swapaxes(0, 1),
            keep=jnp.concatenate([keep0[None], keep]).swapaxes(0, 1) if self.config.avoid_reward else None,
        )
        signal = greedy if self.greedy_envs else jnp.ones(M, bool)
        return Collected(episodes=eps, rolled_in=rolled_in, success=rolled_in & (status == 1),
                         broken=rolled_in & (status == 2), rollin_steps=rollin_steps, signal=signal)

    def _edge_step(self, agent: DDPGState, seen: jax.Array, edges: jax.Array, prop: jax.Array, st: Any,
                   status: jax.Array, key: jax.Array, explore: jax.Array) -> tuple[Any, jax.Array, tuple]:
        """One step of the edges' policies (``explore``: with exploration noise) and the episodes' status
        (0 running, 1 success, 2 broken constraint; kept once decided): (states, status, (obs, achieved
        goal, action, labels))."""
        o, ag, g = self._views(st, prop)
        a = ddpg_her.act(agent, jnp.concatenate([o, g], -1), edges, key, explore)
        st2 = self._step(st, a)
        labels = self._labels(st2)
        succ, fail = self._outcome(seen, edges, labels)
        status = jnp.where(status == 0, jnp.where(succ, 1, jnp.where(fail, 2, 0)), status)
        return st2, status, (o, ag, a, labels)

    def edge_trajectory(
        self, agent: DDPGState, teacher: teacher_lib.TeacherState, states: Any, edge: jax.Array, key: jax.Array
    ) -> tuple[Any, jax.Array]:
        """``edge``'s deterministic policy for T steps from ``states`` (already at its source node), as the
        teacher's signal episodes run it, step by step: (states with a leading time axis T, status i32[T, M]:
        0 running, 1 success, 2 broken constraint). An episode is decided at its first non-zero status."""
        M = states.obs.shape[0]
        seen = node_seen_table(teacher, self.arrays)
        edge = jnp.asarray(edge, jnp.int32)
        edges, prop = jnp.full(M, edge), self.goal_index[edge]

        def body(c, k):
            st, status, _ = self._edge_step(agent, seen, edges, prop, *c, k, jnp.zeros((M, 1), bool))
            return (st, status), (st, status)

        _, (traj, status) = jax.lax.scan(body, (states, jnp.zeros(M, jnp.int32)), jax.random.split(key, self.T))
        return traj, status

    # -- one DDPG + HER cycle of an edge, with its accounting -------------------------------------------
    def cycle(self, s: S, e: jax.Array, k_roll: jax.Array, k_learn: jax.Array) -> tuple[S, jax.Array, jax.Array]:
        """One DDPG + HER cycle of edge ``e`` (i32) on a run state ``s`` of either curriculum: collect
        ``ddpg.num_envs`` episodes (roll-in included), store them in e's ring, update e's normalisers, learn
        e only (a NaN loss keeps the old learner and sets ``nan``), record the teacher's outcomes, count.

        ``s`` needs the fields ``teacher, learner, buffer, interactions, rollin_interactions,
        edge_interactions, edge_episodes, edge_outcomes, iteration, nan, stats``; every env step of the
        cycle, roll-ins included, goes to ``interactions``. Returns (state, episodes, successes): the
        outcomes the teacher recorded (f32; failed roll-ins included with ``rollin_failures_count``).
        """
        cfg, M = self.config, self.config.ddpg.num_envs
        c = self.collect(s.learner, s.teacher, e, k_roll)
        edges = jnp.full(M, e)
        buffer = add_episodes(s.buffer, c.episodes, edges, c.rolled_in)
        learner = ddpg_her.update_normalizers(s.learner, c.episodes, edges, c.rolled_in)
        learner, metrics = ddpg_her.learn(learner, buffer, k_learn, self.env.compute_reward, focus=e[None])
        nan = (jnp.isnan(metrics["critic_loss"][e]) | jnp.isnan(metrics["actor_loss"][e])) & (buffer.size[e] > 0)
        learner = jax.tree.map(lambda new, old: jnp.where(nan, old, new), learner, s.learner)
        counted = (c.rolled_in | cfg.rollin_failures_count) & c.signal
        teacher = teacher_lib.record(s.teacher, edges, c.success, counted)
        n_ep = jnp.sum(counted).astype(jnp.int32)
        n_succ = jnp.sum(c.success & counted).astype(jnp.int32)
        edge_steps = self.T * jnp.sum(c.rolled_in).astype(jnp.int32)
        kinds = jnp.stack([c.success, c.broken, c.rolled_in & ~c.success & ~c.broken, ~c.rolled_in], -1)
        outcomes = jnp.sum(kinds & c.signal[:, None], 0).astype(jnp.int32)
        s = s.replace(
            teacher=teacher,
            learner=learner,
            buffer=buffer,
            interactions=s.interactions + c.rollin_steps + edge_steps,
            rollin_interactions=s.rollin_interactions + c.rollin_steps,
            edge_interactions=s.edge_interactions.at[e].add(edge_steps),
            edge_episodes=s.edge_episodes.at[e].add(n_ep),
            edge_outcomes=s.edge_outcomes.at[e].add(outcomes),
            iteration=s.iteration + 1,
            nan=s.nan | nan,
            stats=chunk_metrics.add(s.stats, metrics, (jnp.arange(self.num_edges) == e) & (buffer.size > 0)),
        )
        return s, n_ep.astype(jnp.float32), n_succ.astype(jnp.float32)

    def init_learning(self, key: jax.Array) -> dict[str, Any]:
        """The learner-side fields of a new run state: ``learner``, ``buffer`` (empty rings), ``edge_outcomes``
        and ``stats``."""
        cfg, E = self.config, self.num_edges
        return dict(
            learner=self.agent.init(key),
            buffer=init_buffer(E, cfg.ddpg.buffer_episodes, self.T, self.obs_size, self.goal_size, self.act_size),
            edge_outcomes=jnp.zeros((E, len(OUTCOMES)), jnp.int32),
            stats=chunk_metrics.init(chunk_metrics.DDPG_METRICS, E),
        )

    def chunk(self, s: Any) -> Any:
        """At most ``chunk_iterations`` more cycles (the host checkpoints between chunks)."""
        return run_iterations(self.running, self._iteration, s, self.config.chunk_iterations)

    # -- composed evaluation -------------------------------------------------------------------------
    def make_evaluate(self, episodes: int = 100):
        """``evaluate(state, key) -> success rate`` (the experiment interface; see :meth:`evaluator`)."""
        ev = self.evaluator(episodes)
        return lambda s, key: ev(s, key).success_rate

    def evaluator(self, episodes: int = 100, greedy: bool = True):
        """A jittable ``evaluate(state, key) -> EvalResult``: the learned chain's deterministic policies
        from S0 (``drive`` to the accepting node), success of the whole spec over ``episodes`` episodes.

        With ``hold_reached`` an episode succeeds only if every proposition of the path holds at once at
        the end (PandaPush2: both cubes at their targets). 0 until the spec is learned. ``greedy`` is
        ignored: DDPG's policy is deterministic.
        """
        del greedy
        require_positive_int("eval_episodes", episodes)

        def evaluate(s: Any, key: jax.Array) -> EvalResult:
            k_reset, k_run = jax.random.split(key)
            states = self._reset(jax.random.split(k_reset, episodes))
            goal = jnp.maximum(s.teacher.final_node, 0)
            _, reached, _, n = self.drive(s.learner, s.teacher, states, goal, k_run)
            ok = s.teacher.done
            return EvalResult(
                success_rate=jnp.where(ok, jnp.mean(reached.astype(jnp.float32)), 0.0),
                episodes=jnp.int32(episodes),
                path=teacher_lib.learned_path(s.teacher, self.arrays),
                interactions=n,
            )

        return evaluate


class LSTSHERRun(HEREdgeRun):
    """The compiled pieces of one LSTS + DDPG/HER configuration (see the module docstring): the teacher's
    edge gets each cycle."""

    name = "lsts"

    # -- construction ----------------------------------------------------------------------------
    def init(self, key: jax.Array) -> RunState:
        cfg, E = self.config, self.num_edges
        k_learner, k_sample, key = jax.random.split(key, 3)
        teacher = teacher_lib.init(self.arrays, cfg.teacher)
        return RunState(
            key=key,
            teacher=teacher,
            cur_edge=teacher_lib.sample(teacher, k_sample, cfg.teacher),
            **self.init_learning(k_learner),
            **fresh_counters(E, cfg.log_capacity),
        )

    # -- the loop --------------------------------------------------------------------------------
    def running(self, s: RunState) -> jax.Array:
        return ~s.finished & (s.interactions < self.config.budget)

    def _iteration(self, s: RunState) -> RunState:
        cfg = self.config
        key, k_roll, k_learn, k_sample = jax.random.split(s.key, 4)
        e = s.cur_edge
        s, n_ep, n_succ = self.cycle(s.replace(key=key), e, k_roll, k_learn)
        s = s.replace(step_episodes=s.step_episodes.at[e].add(n_ep), step_successes=s.step_successes.at[e].add(n_succ))
        return maybe_end_teacher_step(s, k_sample, self.arrays, cfg.teacher, cfg.log_capacity)

    def run(self, key: jax.Array) -> RunState:
        return jax.lax.while_loop(self.running, self._iteration, self.init(key))

    def converged(self, s: RunState) -> jax.Array:
        """bool: an accepting node was reached by learned edges (the experiment interface)."""
        return s.teacher.done


def make_run(config: LSTSHERConfig, env: Any, env_params: Any, spec: SpecGraph) -> LSTSHERRun:
    """Build the LSTS + DDPG/HER program for this configuration, env and specification."""
    return LSTSHERRun(config, env, env_params, spec)
