"""Teacher-Student Curriculum Learning (online slope bandit) on the LSTS machinery.

The source tasks (Key1, Key2, Door) and the target task (Goal) are single-proposition reach tasks from the
initial state, 500-step episodes, modelled as the edges out of q0 of the spec ``Key1 | Key2 | Door | Goal``
(plus the main spec's avoid list) with ``avoid_other_edges=False`` (picking up a key does not fail the Goal
task). The teacher is the LSTS teacher without its learning rules: epsilon-greedy over all tasks, and
Q <- Q + alpha (r - r_prev - Q) (``signal="progress"``), i.e. the online slope of each task's score; its
convergence threshold is set above 1 so no task is ever "learned" or discarded. So the loop is exactly
``LSTSRun``'s; only the learner and the stopping rule differ:

* one policy shared by every task (TSCL trains one student on a task mix), i.e. the edge-stacked PPO with
  E = 1; the student observes the task id (``task_id``, default: a one-hot appended to the observation, as
  the original's student is told its task), since Key1 and Key2 ask for different actions in the same S0;
* the reported success is the Goal task's; the run stops when it passes the LSTS convergence test, read
  by default over complete start cohorts of Goal episodes (``window_order="start"``, ``lsts_jax.cohorts``):
  with hundreds of envs the first Goal episodes of a teacher step to finish are the quick successes, and a
  completion-ordered window (``"completion"``, the rule of LSTS's edge tests) has passed the test for
  policies that evaluate at 0.2.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from lsts_jax import cohorts as cohorts_lib
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.ppo import PPO, PPOConfig
from lsts_jax.curricula.base import ChunkedRun, SuccessEvaluation
from lsts_jax.curricula.lsts import LSTSConfig, LSTSRun, RunState
from lsts_jax.curricula.scratch import SuccessCurve, curve_append, curve_init, first_pass
from lsts_jax.evaluate import make_evaluator
from lsts_jax.spec import SpecGraph, parse_spec
from lsts_jax.tasks import TaskConfig
from lsts_jax.validation import require_bools, require_choice, require_train_until


def with_task_id(obs: jax.Array, task: jax.Array, num_tasks: int) -> jax.Array:
    """``obs`` with a one-hot of ``task`` appended on its last (channel / feature) axis.

    ``obs`` is one observation or a batch whose leading axes match ``task``'s shape; on a grid ([.., H, W,
    C]) the one-hot is K constant planes, on a vector ([.., D]) K more features.
    """
    task = jnp.asarray(task, jnp.int32)
    onehot = jax.nn.one_hot(task, num_tasks, dtype=obs.dtype)
    lead = task.ndim
    onehot = onehot.reshape(task.shape + (1,) * (obs.ndim - lead - 1) + (num_tasks,))
    return jnp.concatenate([obs, jnp.broadcast_to(onehot, obs.shape[:-1] + (num_tasks,))], axis=-1)


class SharedPPO(PPO):
    """One policy for every task: the edge-stacked learner with E = 1, whatever edge a sample is tagged with.

    With ``task_id`` (TSCL's student, as in the original, knows which task it is given) the task's one-hot
    is appended to the observation (``with_task_id``); without it the tasks are indistinguishable in S0.
    """

    def __init__(self, config: PPOConfig, num_actions: int, num_tasks: int = 1, task_id: bool = False):
        super().__init__(config, num_actions, 1)
        self.num_tasks, self.task_id = num_tasks, task_id
        self._plain = PPO(config, num_actions, 1)  # the same network on observations already augmented

    def observe(self, obs: jax.Array, edge: jax.Array) -> jax.Array:
        """What the shared policy sees: ``obs``, with the task's one-hot appended if ``task_id``."""
        return with_task_id(obs, edge, self.num_tasks) if self.task_id else obs

    def init(self, key: jax.Array, obs_example: jax.Array):
        """Initial parameters for the (task-id augmented) observation."""
        return self._plain.init(key, self.observe(obs_example, jnp.zeros((), jnp.int32)))

    def apply(self, params: Any, obs: jax.Array, edge: jax.Array):
        """One shared policy for every task: the edge index selects no parameters, only the task id."""
        return self._plain.apply(params, self.observe(obs, edge), jnp.zeros_like(edge))

    def loss(self, params: Any, mb: Any, adv: jax.Array, ret: jax.Array):
        """The PPO loss with every sample on the shared policy (each sees its own task id)."""
        mb = mb.replace(obs=self.observe(mb.obs, mb.edge), edge=jnp.zeros_like(mb.edge))
        return self._plain.loss(params, mb, adv, ret)


@dataclass(frozen=True)
class TSCLConfig:
    """Teacher-Student curriculum learning baseline: task list (the last is the target), budgets."""
    tasks: tuple[str, ...] = ("Key1", "Key2", "Door", "Goal")  # the last one is the target task
    eps: float = 0.1  # epsilon of the bandit teacher
    alpha: float = 0.1  # step size of the bandit teacher's Q update
    episodes_per_step: int = 10  # episodes of the sampled task per teacher step (online: small)
    episode_budget: int = 500  # T of a task episode
    window: int = 100  # target-task episodes in the convergence window
    threshold: float = 0.93  # the Goal task's convergence test (reporting/stopping only)
    window_order: str = "start"  # which Goal episodes that test reads: by "start" (cohorts) or "completion"
    ppo: PPOConfig = field(default_factory=PPOConfig)
    budget: int = 50_000_000  # env interactions per seed
    log_capacity: int = 1024  # rows kept for learning curves
    chunk_iterations: int = 64  # PPO iterations per host round-trip
    # Keep training after convergence until this many interactions (0: stop at convergence): the table's
    # --set train_until=, the fixed budget at which every algorithm is evaluated.
    train_until: int = 0
    task_id: bool = True  # the student observes which task it is given (a one-hot appended to the observation)

    def __post_init__(self) -> None:
        require_train_until(self)
        require_bools(self, ("task_id",), prefix="tscl.")
        if len(self.tasks) < 1 or len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"tscl.tasks must be distinct proposition names, got {self.tasks!r}")
        require_choice(self, "window_order", cohorts_lib.WINDOW_ORDERS, "tscl.")

    def lsts_config(self) -> LSTSConfig:
        """The LSTS loop that runs it: a teacher that can never mark a task learned (threshold > 1)."""
        teacher = teacher_lib.TeacherConfig(
            eps=self.eps, alpha=self.alpha, signal="progress", episodes_per_step=self.episodes_per_step,
            window=self.window, threshold=1.0,
        )
        task = TaskConfig(edge_budget=self.episode_budget, start="rollin", avoid_other_edges=False)
        return LSTSConfig(teacher=teacher, task=task, ppo=self.ppo, budget=self.budget,
                          log_capacity=self.log_capacity, chunk_iterations=self.chunk_iterations,
                          rollin_failures_count=False, greedy_fraction=0.0, window_order="completion",
                          confirm_learned=False)

    @property
    def target_config(self) -> teacher_lib.TeacherConfig:
        """Window and threshold of the target task's success test, as a TeacherConfig."""
        return teacher_lib.TeacherConfig(window=self.window, threshold=self.threshold)


def task_spec(config: TSCLConfig, spec: SpecGraph) -> SpecGraph:
    """``t1 | t2 | ... | target`` (edge i = task i out of q0), keeping ``spec``'s avoid list."""
    text = " | ".join(config.tasks)
    if spec.avoid:
        text += " ensuring " + " & ".join(f"!{a}" for a in sorted(spec.avoid))
    return parse_spec(text)


@struct.dataclass
class TSCLState(RunState):
    """LSTS's run state (its ``cohorts``: the Goal test's start-ordered cohorts, one row per task) plus
    the curve."""

    curve: SuccessCurve  # one row per chunk: the Goal task's windowed success, in the test's window order
    completion_passed_at: jax.Array  # i32: when the completion-ordered Goal test would have passed (-1: never)


class TSCLRun(ChunkedRun, SuccessEvaluation, LSTSRun):
    """TSCL on the LSTS machinery: independent tasks from S0, one shared policy, a bandit teacher."""

    name = "tscl"
    learner = "ppo"

    @property
    def algorithm_config(self) -> TSCLConfig:
        """The TSCLConfig it was built with (``config`` is the LSTS config it runs as)."""
        return self.tscl

    def __init__(self, config: TSCLConfig, env: Any, env_params: Any, spec: SpecGraph):
        self.tscl = config
        super().__init__(config.lsts_config(), env, env_params, task_spec(config, spec))
        self.target = len(config.tasks) - 1
        self.agent = SharedPPO(self.config.ppo, self.task_env.num_actions, self.num_edges, config.task_id)

    def init(self, key: jax.Array) -> TSCLState:
        base = super().init(key)
        ppo, tscl = self.config.ppo, self.tscl
        buckets = cohorts_lib.buckets_needed(tscl.window, tscl.episode_budget, ppo.num_envs, ppo.num_steps,
                                             share=1.0 / len(tscl.tasks))
        return TSCLState(**{f.name: getattr(base, f.name) for f in fields(base) if f.name != "cohorts"},
                         cohorts=cohorts_lib.init(self.num_edges, buckets),
                         completion_passed_at=jnp.full((), -1, jnp.int32),
                         curve=curve_init(self.config.log_capacity))

    def _observe(self, s: TSCLState, infos, *_: Any) -> TSCLState:
        st = s.envs.state
        c = cohorts_lib.observe(s.cohorts, s.iteration - 1, self.config.ppo.num_steps, infos.edge, infos.success,
                                infos.record, infos.seg_len, st.exec_edge, st.learning, st.seg_t)
        return s.replace(cohorts=c)

    def running(self, s: RunState) -> jax.Array:
        learning = (s.converged_at < 0) | (s.interactions < self.tscl.train_until)
        return ~s.nan & learning & (s.interactions < self.config.budget)

    def _iteration(self, s: TSCLState, active: jax.Array | None = None) -> TSCLState:
        """LSTS's iteration, then the Goal task's test; ``active`` False: ``s`` unchanged (guarded loop)."""
        s = super()._iteration(s, active)  # a stopped seed's ``s`` comes back as it was
        _, conv, by_completion = self._goal_test(s)
        converged_at = jnp.where(conv & (s.converged_at < 0), s.interactions, s.converged_at)
        passed_at = first_pass(s.completion_passed_at, by_completion, s.interactions)
        if active is not None:
            converged_at = jnp.where(active, converged_at, s.converged_at)
            passed_at = jnp.where(active, passed_at, s.completion_passed_at)
        return s.replace(converged_at=converged_at, completion_passed_at=passed_at)

    def _goal_test(self, s: TSCLState) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(rate, passed, passed in completion order) of the Goal task's window (``cohorts.ordered_test``)."""
        tscl = self.tscl
        return cohorts_lib.ordered_test(tscl.window_order, s.cohorts, s.teacher, tscl.target_config, self.target)

    def goal_success(self, s: TSCLState) -> jax.Array:
        """f32: the Goal task's windowed training success, in the configured window order."""
        return self._goal_test(s)[0]

    def chunk(self, s: TSCLState) -> TSCLState:
        s = super().chunk(s)
        return s.replace(curve=curve_append(s.curve, s.interactions, self.goal_success(s)))

    # -- what the experiment driver needs ----------------------------------------------------------
    def converged(self, s: RunState) -> jax.Array:
        """bool: the target task converged."""
        return s.converged_at >= 0

    def make_evaluate(self, episodes: int = 100):
        """``evaluate(state, key)``: the target task from S0 (the learned 'path' = the target edge)."""
        ev = make_evaluator(self.env, self.env_params, self.arrays, replace(self.config.task), self.agent,
                            episodes)
        e = self.target
        dst = self.arrays.edge_dst[e]

        def evaluate(s: RunState, key: jax.Array) -> jax.Array:
            t = s.teacher
            t = t.replace(incoming=t.incoming.at[dst].set(e), reached=t.reached.at[dst].set(True),
                          done=jnp.array(True), final_node=dst.astype(jnp.int32))
            return ev(s.learner.params, t, key).success_rate

        return evaluate


def make_run(config: TSCLConfig, env: Any, env_params: Any, spec: SpecGraph) -> TSCLRun:
    """Build the TSCL program for this configuration, env and specification."""
    return TSCLRun(config, env, env_params, spec)
