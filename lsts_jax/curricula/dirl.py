"""DiRL and DiRL^c (Jothimurugan et al., 2021) as one jitted, seed-vmappable program, like ``lsts.py``.

The planning below (``PlanState``, ``DijkstraPlanner``: edge choice, when an edge is done, Dijkstra's pops,
convergence) is learner-free; ``DiRLRun`` trains the edges with PPO, ``curricula.dirl_her`` with DDPG + HER.

DiRL runs Dijkstra over the spec DAG with edge cost -log(success rate). Expanding a node trains ALL of its
out-edges, each for ``edge_interactions`` learning steps (paper: 20000 episodes x 100 steps); DiRL^c
(``stop_on_converge``) stops an edge as soon as it meets the LSTS convergence test (``teacher.converged``).
Episodes of an edge out of q start in S0 and roll in along the best known path q0 -> q (the Dijkstra
predecessor tree), so the start states of an edge are end states of successful roll-outs; those roll-in
steps are real and counted. The run ends when Dijkstra pops an accepting node: that path is the output.

Convergence (``converged`` / ``converged_at``), the same for DiRL and DiRL^c: the run converged when Dijkstra
pops an accepting node AND every edge of the popped path (the predecessor tree followed from that node back
to q0) passes the LSTS convergence test ``teacher.converged`` (see ``path_converged``). Edge costs are capped
at -log(min_success), so Dijkstra can pop an accepting node over an edge that never succeeded; such a run
still ends there (its output path is fixed, DiRL cannot improve it, and it is evaluated like any other)
but is NOT converged: ``converged_at`` stays -1 and ``converged(state)`` is False. A NON-accepting node
reached that way is not expanded: roll-ins would almost never reach it, so its out-edges would get no
learning steps and the expansion would run to the budget; the run stops there instead (``stuck``, not
converged, evaluated as 0 since no accepting node was popped). ``DiRLState.finished``
(the run stopped) is the separate notion the drivers use to stop stepping a seed.

The teacher machinery is reused for the bookkeeping: ``TeacherState.status`` ACTIVE = being trained now,
LEARNED = trained (frozen), ``incoming``/``reached`` = the predecessor tree (so ``rollin_route`` and the
composed-chain evaluator work unchanged), ``hist`` = each edge's recent outcomes. Within one expansion the
env batch is shared by the edges being trained: an episode that starts now is given the trained edge with
the fewest learning steps so far, which balances the per-edge budgets exactly up to one rollout.

Dijkstra lives inside the jitted program as relaxation in a topological edge order computed on the host
(node ids of the Glushkov DAG are not necessarily topological).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
from flax import struct

from lsts_jax import cohorts as cohorts_lib
from lsts_jax import edge_window
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents import chunk_metrics
from lsts_jax.agents.ppo import PPOConfig, PPOState
from lsts_jax.curricula.base import ChunkedRun, SuccessEvaluation
from lsts_jax.curricula.common import (
    EdgeCurriculum,
    EnvBatch,
    count_iteration,
    hold_inactive,
    learn_iteration,
    per_edge_outcomes,
    reset_batch,
    run_iterations,
)
from lsts_jax.curricula.scratch import SuccessCurve, curve_append, curve_init
from lsts_jax.evaluate import make_evaluator
from lsts_jax.spec import SpecArrays, SpecGraph
from lsts_jax.tasks import TaskConfig, make_context
from lsts_jax.validation import require_positive_ints


@dataclass(frozen=True)
class DiRLConfig:
    """A DiRL run; the teacher config only supplies the outcome window and (DiRL^c) the convergence test."""

    teacher: teacher_lib.TeacherConfig = field(default_factory=teacher_lib.TeacherConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    edge_interactions: int = 2_000_000  # K: learning steps per edge (paper: 20000 episodes x 100 steps)
    stop_on_converge: bool = False  # DiRL^c
    min_success: float = 1e-3  # success floor inside -log (an untrained-to-0 edge keeps a finite cost)
    # update only a stack of max-out-degree edges (the expanded node's out-edges); False = all E edges
    focus_updates: bool = True
    budget: int = 10_000_000  # env interactions per seed, roll-ins included
    log_capacity: int = 1024  # rows kept for learning curves
    chunk_iterations: int = 64  # PPO iterations per host round-trip
    # the episodes the LSTS test reads (DiRL^c's stop, the converged path): "start" order (one sequential
    # env's view, ``lsts_jax.edge_window``) or "completion" order (the teacher's ring), as in LSTSConfig
    window_order: str = "start"

    def __post_init__(self) -> None:
        require_positive_ints(self, ("edge_interactions", "budget", "log_capacity", "chunk_iterations"), "dirl.")
        edge_window.check_order(self.window_order, self.teacher, "dirl.")
        if not 0.0 < self.min_success < 1.0:
            raise ValueError(f"dirl.min_success must be in (0, 1), got {self.min_success}")

    @property
    def steps_per_iteration(self) -> int:
        """Env steps per PPO iteration (num_envs x num_steps)."""
        return self.ppo.num_envs * self.ppo.num_steps


def topological_edge_order(spec: SpecGraph) -> np.ndarray:
    """int32[E]: edge ids sorted by the topological position of their source node (host, networkx)."""
    g = spec.to_networkx()
    pos = {n: i for i, n in enumerate(nx.topological_sort(g))}
    return np.array(sorted(range(spec.num_edges), key=lambda e: (pos[spec.edges[e][0]], e)), np.int32)


def shortest_paths(
    cost: jax.Array, usable: jax.Array, arrays: SpecArrays, edge_order: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Dijkstra on a DAG = relaxation in topological order: (dist f32[N] from q0, pred i32[N] edge ids).

    Only ``usable`` edges (bool[E]) are relaxed; unreachable nodes have dist inf and pred -1. Ties keep the
    edge relaxed first (lowest topological position, then lowest id).
    """
    n_nodes = arrays.accepting.shape[0]
    dist = jnp.full(n_nodes, jnp.inf, jnp.float32).at[0].set(0.0)
    pred = jnp.full(n_nodes, -1, jnp.int32)

    def relax(i, carry):
        dist, pred = carry
        e = edge_order[i]
        u, v = arrays.edge_src[e], arrays.edge_dst[e]
        new = dist[u] + cost[e]
        better = usable[e] & jnp.isfinite(dist[u]) & (new < dist[v])
        return dist.at[v].set(jnp.where(better, new, dist[v])), pred.at[v].set(jnp.where(better, e, pred[v]))

    return jax.lax.fori_loop(0, edge_order.shape[0], relax, (dist, pred))


def chain_success(
    success: jax.Array, arrays: SpecArrays, edge_order: jax.Array, usable: jax.Array | None = None
) -> jax.Array:
    """f32: the highest product of edge success rates over q0 -> F paths (an estimate of the chain's)."""
    usable = jnp.ones(success.shape, bool) if usable is None else usable
    cost = -jnp.log(jnp.clip(success, 1e-12, 1.0))
    dist, _ = shortest_paths(cost, usable, arrays, edge_order)
    return jnp.exp(-jnp.min(jnp.where(arrays.accepting, dist, jnp.inf)))


def path_converged(
    teacher: teacher_lib.TeacherState, arrays: SpecArrays, node: jax.Array, config: teacher_lib.TeacherConfig,
    passed: jax.Array | None = None,
) -> jax.Array:
    """bool: ``node`` is reached and every edge q0 -> ``node`` on the tree ``teacher.incoming`` passes
    ``teacher.converged`` (the LSTS test DiRL^c stops an edge on), or ``passed`` (bool[E]) where given.
    Vacuously True for q0; jittable."""
    node = jnp.asarray(node, jnp.int32)
    path = teacher_lib.path_to(teacher, arrays, node)  # edge ids, padded with -1
    if passed is None:
        conv = jax.vmap(lambda e: teacher_lib.converged(teacher, e, config))(path)
    else:
        conv = passed[jnp.maximum(path, 0)]
    reached = (node >= 0) & teacher.reached[jnp.maximum(node, 0)]
    return reached & jnp.all(jnp.where(path >= 0, conv, True))


@struct.dataclass
class PlanState:
    """What DiRL's planning (``DijkstraPlanner``) reads and writes, whatever learns the edges (one seed).

    The PPO run (``DiRLState``) and the DDPG + HER run (``curricula.dirl_her``) extend it with their learner.
    """
    key: jax.Array
    teacher: teacher_lib.TeacherState  # bookkeeping only (see module docstring)
    expanded: jax.Array  # bool[N]: nodes Dijkstra has popped
    dist: jax.Array  # f32[N]: -log success of the best known path from q0
    interactions: jax.Array  # i32: every env step
    rollin_interactions: jax.Array  # i32
    edge_interactions: jax.Array  # i32[E]: learning steps per edge
    edge_episodes: jax.Array  # i32[E]
    iteration: jax.Array
    converged_at: jax.Array  # i32: interactions when an accepting node was popped with every path edge
    #   passing the LSTS test (``path_converged``); -1 if not (also when the run ended on a failing path)
    stuck: jax.Array  # bool: nothing left worth expanding: no reachable node, or the next pop is a dead end
    #   (a non-accepting node whose best path succeeds at most min_success of the time; see ``pop``)
    nan: jax.Array
    curve: SuccessCurve  # one row per chunk: best path's product of windowed edge success rates

    @property
    def finished(self) -> jax.Array:
        """The run stopped: an accepting node popped (converged or not), no node left to pop, or a NaN loss."""
        return self.teacher.done | self.stuck | self.nan


@struct.dataclass
class DiRLState(PlanState):
    """DiRL run state with PPO edges: the planning fields, the learner, the env batch (one seed)."""
    learner: PPOState
    envs: EnvBatch
    stats: chunk_metrics.ChunkMetrics  # this chunk's PPO metrics per edge
    cohorts: cohorts_lib.Cohorts  # the edges' start-ordered outcomes (``window_order="start"``; else unused)


def plan_init(arrays: SpecArrays, tcfg: teacher_lib.TeacherConfig, log_capacity: int) -> dict[str, jax.Array]:
    """The fields of a new run's ``PlanState`` but ``key``: q0's out-edges ACTIVE (q0 expanded), counters 0."""
    n_nodes, n_edges = arrays.out_edges.shape
    zero_e = jnp.zeros(n_edges, jnp.int32)
    return dict(
        teacher=teacher_lib.init(arrays, tcfg),
        expanded=jnp.zeros(n_nodes, bool).at[0].set(True),
        dist=jnp.full(n_nodes, jnp.inf, jnp.float32).at[0].set(0.0),
        interactions=jnp.zeros((), jnp.int32),
        rollin_interactions=jnp.zeros((), jnp.int32),
        edge_interactions=zero_e,
        edge_episodes=zero_e,
        iteration=jnp.zeros((), jnp.int32),
        converged_at=jnp.full((), -1, jnp.int32),
        stuck=jnp.zeros((), bool),
        nan=jnp.zeros((), bool),
        curve=curve_init(log_capacity),
    )


def target_edge(s_teacher: teacher_lib.TeacherState, edge_interactions: jax.Array) -> jax.Array:
    """i32: the trained (ACTIVE) edge with the fewest learning steps: the edge new episodes are given, which
    balances the expanded node's per-edge budgets up to one rollout (PPO) or one cycle (DDPG + HER)."""
    active = s_teacher.status == teacher_lib.ACTIVE
    return jnp.argmin(jnp.where(active, edge_interactions, jnp.iinfo(jnp.int32).max)).astype(jnp.int32)


def end_trained_edges(
    teacher: teacher_lib.TeacherState, trainable: jax.Array, edge_interactions: jax.Array, config: Any,
    passed: jax.Array | None = None,
) -> teacher_lib.TeacherState:
    """``teacher`` with the ``trainable`` edges (bool[E]) that are done training LEARNED (frozen): K learning
    steps spent (``config.edge_interactions``), or, DiRL^c (``config.stop_on_converge``), the LSTS
    convergence test passed (``teacher.converged`` on the ring, or ``passed`` bool[E] where given).
    ``config``: a DiRL config of either learner."""
    done_e = trainable & (edge_interactions >= config.edge_interactions)
    if config.stop_on_converge:
        conv = passed if passed is not None else jax.vmap(
            lambda e: teacher_lib.converged(teacher, e, config.teacher))(jnp.arange(trainable.shape[0]))
        done_e = done_e | (trainable & conv)
    return teacher.replace(status=jnp.where(done_e, teacher_lib.LEARNED, teacher.status))


class DijkstraPlanner:
    """DiRL's planning, shared by its PPO and DDPG + HER runs: which edge trains (``target_edge``), when an edge
    is done (``end_trained_edges``), Dijkstra's pops (``_pop``), the curve row per chunk, convergence.

    A subclass sets ``config`` (``teacher``, ``edge_interactions``, ``stop_on_converge``, ``min_success``,
    ``budget``, ``chunk_iterations``), ``arrays``, ``spec`` and an ``_iteration(state) -> state`` that trains
    ``target_edge``'s edge(s) and ends with :meth:`_schedule`; its state extends ``PlanState``.
    """

    #: ``_iteration(s, active)`` keeps a stopped seed's state itself (``run_iterations(guarded=True)``)
    guarded_iteration = False

    def _plan_setup(self) -> None:
        self.edge_order = jnp.asarray(topological_edge_order(self.spec))

    def running(self, s: PlanState) -> jax.Array:
        return ~s.finished & (s.interactions < self.config.budget)

    def _passed(self, s: PlanState) -> jax.Array | None:
        """bool[E]: every edge's LSTS test as this run reads it; None: ``teacher.converged`` on the ring."""
        return None

    def _schedule(self, s: PlanState, trainable: jax.Array) -> PlanState:
        """After an iteration that trained the ``trainable`` edges (bool[E], the ACTIVE ones when it began):
        freeze those done training, and once none is left ACTIVE pop Dijkstra's next node."""
        teacher = end_trained_edges(s.teacher, trainable, s.edge_interactions, self.config, self._passed(s))
        s = s.replace(teacher=teacher)
        expansion_over = ~jnp.any(teacher.status == teacher_lib.ACTIVE)
        return jax.lax.cond(expansion_over, self._pop, lambda st: st, s)

    def _pop(self, s: PlanState) -> PlanState:
        """Dijkstra's next node: relax the trained edges, pop the closest unexpanded node, expand it."""
        cfg, arr = self.config, self.arrays
        trained = s.teacher.status == teacher_lib.LEARNED
        sr = teacher_lib.success_rate(s.teacher, cfg.teacher)
        floor_cost = -jnp.log(jnp.float32(cfg.min_success))  # the cost of an edge that never succeeded
        cost = jnp.minimum(-jnp.log(sr), floor_cost)
        dist, pred = shortest_paths(cost, trained, arr, self.edge_order)
        cand = jnp.isfinite(dist) & ~s.expanded
        node = jnp.argmin(jnp.where(cand, dist, jnp.inf)).astype(jnp.int32)
        # A non-accepting node whose best path is at or over the floor cost is a dead end (module docstring):
        # roll-ins (almost) never reach it, so its out-edges would get no learning steps until the budget ends.
        dead_end = ~arr.accepting[node] & (dist[node] >= floor_cost * (1.0 - 1e-6))
        ok = jnp.any(cand) & ~dead_end
        accept = ok & arr.accepting[node]
        reached = jnp.isfinite(dist)
        status = jnp.where(ok & ~accept & arr.out_edges[node], teacher_lib.ACTIVE, s.teacher.status)
        teacher = s.teacher.replace(
            status=status.astype(jnp.int32),
            incoming=jnp.where(reached, pred, -1).astype(jnp.int32),
            reached=reached,
            done=s.teacher.done | accept,
            final_node=jnp.where(accept, node, s.teacher.final_node).astype(jnp.int32),
        )
        # Popping an accepting node ends the run; it converged only if every edge of that path passes the test.
        conv = accept & path_converged(teacher, arr, node, cfg.teacher, self._passed(s))
        return s.replace(
            teacher=teacher,
            expanded=s.expanded.at[node].set(s.expanded[node] | ok),
            dist=dist,
            converged_at=jnp.where(conv & (s.converged_at < 0), s.interactions, s.converged_at),
            stuck=~ok,
        )

    def chunk(self, s: PlanState) -> PlanState:
        """At most ``chunk_iterations`` more iterations, then one learning-curve row."""
        s = run_iterations(self.running, self._iteration, s, self.config.chunk_iterations,
                           guarded=self.guarded_iteration)
        sr = teacher_lib.success_rate(s.teacher, self.config.teacher)
        est = chain_success(sr, self.arrays, self.edge_order, usable=s.teacher.hist_count > 0)
        return s.replace(curve=curve_append(s.curve, s.interactions, est))

    def converged(self, s: PlanState) -> jax.Array:
        """bool: an accepting node was popped and every edge of its path passed the LSTS test.

        A run can be ``finished`` without having converged (the popped path has an edge that fails the test).
        """
        return s.converged_at >= 0


class DiRLRun(DijkstraPlanner, ChunkedRun, SuccessEvaluation, EdgeCurriculum):
    """The compiled pieces of a DiRL / DiRL^c configuration with PPO edges on one env and spec."""

    name = "dirl"
    learner = "ppo"
    guarded_iteration = True

    def __init__(self, config: DiRLConfig, env: Any, env_params: Any, spec: SpecGraph):
        super().__init__(config, env, env_params, spec)
        self._plan_setup()
        # DiRL trains the out-edges of one expanded node at a time, so at most the largest out-degree K of
        # the DAG is ACTIVE: the PPO update runs on a K-stack of edges (``_focus``) instead of all E (same
        # result: edges without learning samples are left untouched by the masked update either way).
        out_degree = np.asarray(self.arrays.out_edges).sum(axis=1)
        self.focus_size = int(max(1, out_degree.max())) if config.focus_updates else None

    def _focus(self, s_teacher: teacher_lib.TeacherState) -> jax.Array | None:
        """int32[K] distinct edges for the update: the ACTIVE ones first, padded with inactive edges."""
        if self.focus_size is None:
            return None
        active = s_teacher.status == teacher_lib.ACTIVE
        return jnp.argsort(~active, stable=True)[: self.focus_size].astype(jnp.int32)

    def init(self, key: jax.Array) -> DiRLState:
        cfg, E = self.config, self.num_edges
        k_learner, k_env, key = jax.random.split(key, 3)
        plan = plan_init(self.arrays, cfg.teacher, cfg.log_capacity)
        teacher = plan["teacher"]
        ctx = make_context(teacher, self.arrays, target_edge(teacher, plan["edge_interactions"]))
        envs = reset_batch(self.task_env, k_env, ctx, cfg.ppo.num_envs)
        return DiRLState(
            key=key,
            learner=self.agent.init(k_learner, envs.obs[0]),
            envs=envs,
            stats=chunk_metrics.init(chunk_metrics.PPO_METRICS, E),
            cohorts=self._init_cohorts(),
            **plan,
        )

    def _init_cohorts(self) -> cohorts_lib.Cohorts:
        """The edge cohorts of ``window_order="start"`` (one bucket, never filled, otherwise). The expanded
        node's out-edges share the batch, so one edge gets at least 1 / (max out-degree) of it."""
        out_degree = int(max(1, np.asarray(self.arrays.out_edges).sum(axis=1).max()))
        return edge_window.init_for(self.config, self.num_edges, self.arrays.num_nodes, self.config.ppo.num_envs,
                                    share=1.0 / out_degree)

    def _passed(self, s: DiRLState) -> jax.Array | None:
        if self.config.window_order != "start":
            return None
        return edge_window.passed("start", s.cohorts, s.teacher, self.config.teacher)

    def _iteration(self, s: DiRLState, active: jax.Array | None = None) -> DiRLState:
        """One PPO iteration and schedule step; ``active`` False (a stopped seed): ``s`` unchanged."""
        cfg, E = self.config, self.num_edges
        before = s
        key, k_roll, k_upd = jax.random.split(s.key, 3)
        ctx = make_context(s.teacher, self.arrays, target_edge(s.teacher, s.edge_interactions))
        trainable = s.teacher.status == teacher_lib.ACTIVE
        envs, teacher, learner, infos, nan, stats = learn_iteration(
            self.agent, self.task_env, s.learner, s.envs, s.teacher, ctx, k_roll, k_upd, cfg.ppo.num_steps, s.nan,
            focus=self._focus(s.teacher), stats=s.stats, active=active,
        )
        episodes, _ = per_edge_outcomes(infos, E)
        cohorts = s.cohorts
        if cfg.window_order == "start":  # DiRL's outcomes: its learning segments, every env (no greedy share)
            cohorts = edge_window.observe(cohorts, s.iteration, cfg.ppo.num_steps, infos, envs.state, False)
        s = count_iteration(s, infos, episodes, cfg.steps_per_iteration, cohorts=cohorts, key=key,
                            teacher=teacher, learner=learner, envs=envs, nan=nan, stats=stats)
        # An edge is done training after K learning steps (DiRL^c: or once it passes the LSTS test).
        return hold_inactive(active, self._schedule(s, trainable), before)

    # -- what the experiment driver needs ----------------------------------------------------------
    def make_evaluate(self, episodes: int = 100):
        """``evaluate(state, key) -> success rate`` of the chosen path's policy chain from S0."""
        ev = make_evaluator(self.env, self.env_params, self.arrays, self.config.task, self.agent, episodes)
        return lambda s, key: ev(s.learner.params, s.teacher, key).success_rate


def make_run(config: DiRLConfig, env: Any, env_params: Any, spec: SpecGraph) -> DiRLRun:
    """Build the DiRL program for this configuration, env and specification."""
    return DiRLRun(config, env, env_params, spec)
