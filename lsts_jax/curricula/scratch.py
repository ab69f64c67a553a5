"""PPO from scratch on the full task (sparse reward), plus the small pieces every baseline shares.

The whole specification is one episodic task (``tasks.FullTaskEnv``: the automaton node is tracked on the
side, reward 1 - 0.9 t/T on reaching an accepting node, 500-step episodes). One PPO policy (the edge-stacked
learner with E = 1). ``FullTaskRun`` is also GSRS's base: a subclass only overrides ``shaping`` (the extra
reward of a transition between automaton nodes); the reported success is always the unshaped task's.

Shared with the other baselines: ``SuccessCurve`` (one learning-curve row per chunk) and ``Outcomes`` (a
ring buffer of episode outcomes per task that ``teacher.record`` / ``success_rate`` / ``converged`` operate
on, duck-typed: they only touch ``hist`` and ``hist_count``; ``window_order="completion"`` reads it
in completion order, as LSTS's and DiRL's edge tests do), beside the start-ordered ``cohorts`` that the
default ``window_order="start"`` reads (see ``lsts_jax.cohorts``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from lsts_jax import cohorts as cohorts_lib
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents import chunk_metrics
from lsts_jax.agents.ppo import PPO, PPOConfig, PPOState, Transition
from lsts_jax.curricula.base import ChunkedRun, SuccessEvaluation
from lsts_jax.curricula.common import run_iterations
from lsts_jax.spec import SpecGraph
from lsts_jax.step_outputs import scan_packed
from lsts_jax.tasks import FullTaskEnv, FullTaskState
from lsts_jax.validation import require_choice, require_positive_ints, require_train_until, require_unit_interval


# ------------------------------------------------------------------------------------ shared pieces
@struct.dataclass
class SuccessCurve:
    """Learning curve, one row per chunk (static capacity; rows past it are dropped)."""

    interactions: jax.Array  # i32[L]
    success: jax.Array  # f32[L]: the algorithm's reported success measure at that point
    length: jax.Array  # i32


def curve_init(capacity: int) -> SuccessCurve:
    """An empty training-success curve with room for ``capacity`` rows."""
    return SuccessCurve(
        interactions=jnp.zeros(capacity, jnp.int32),
        success=jnp.zeros(capacity, jnp.float32),
        length=jnp.zeros((), jnp.int32),
    )


def curve_append(curve: SuccessCurve, interactions: jax.Array, success: jax.Array) -> SuccessCurve:
    """Append one (interactions, success) row; rows past the capacity are dropped."""
    cap = curve.interactions.shape[0]
    row = jnp.minimum(curve.length, cap - 1)
    write = curve.length < cap
    return SuccessCurve(
        interactions=curve.interactions.at[row].set(jnp.where(write, interactions, curve.interactions[row])),
        success=curve.success.at[row].set(jnp.where(write, success, curve.success[row])),
        length=curve.length + write.astype(jnp.int32),
    )


@struct.dataclass
class Outcomes:
    """Per-task ring buffer of episode outcomes, in the teacher's layout (hist [K, H], hist_count [K])."""

    hist: jax.Array
    hist_count: jax.Array


def outcomes_init(num_tasks: int, config: teacher_lib.TeacherConfig) -> Outcomes:
    """Empty outcome ring buffers for ``num_tasks`` tasks (the teacher's convergence test)."""
    return Outcomes(
        hist=jnp.zeros((num_tasks, config.history), jnp.float32), hist_count=jnp.zeros(num_tasks, jnp.int32)
    )


def full_task_cohorts(config: Any) -> cohorts_lib.Cohorts:
    """Empty start-bucket cohorts for a full-task config (``window``, ``episode_budget``, envs, steps)."""
    num_envs, num_steps = full_task_batch(config)
    return cohorts_lib.init(1, cohorts_lib.buckets_needed(config.window, config.episode_budget, num_envs, num_steps))


def full_task_batch(config: Any) -> tuple[int, int]:
    """(envs, steps per env) of one iteration of a full-task config (PPO's or QRM's layout)."""
    if hasattr(config, "ppo"):
        return config.ppo.num_envs, config.ppo.num_steps
    return config.num_envs, config.num_steps


def full_task_observe(config: Any, s: Any, done: jax.Array, success: jax.Array, length: jax.Array,
                      elapsed: jax.Array) -> tuple[Outcomes, cohorts_lib.Cohorts, jax.Array, jax.Array]:
    """(outcomes, cohorts, converged, completion test) after one rollout: both windows updated and tested;
    ``converged`` is the configured order's test, the last the completion-ordered one (a diagnostic).

    ``done / success / length`` are the rollout's [T, B] step reports, ``elapsed`` [B] the steps of the
    episodes still running (``FullTaskState.t``); ``s`` carries ``outcomes``, ``cohorts`` and ``iteration``.
    """
    num_steps = done.shape[0]
    flat_done = done.reshape(-1)
    outcomes = teacher_lib.record(s.outcomes, jnp.zeros(flat_done.shape, jnp.int32), success.reshape(-1), flat_done)
    zeros = jnp.zeros(elapsed.shape, jnp.int32)
    cohorts = cohorts_lib.observe(s.cohorts, s.iteration, num_steps, jnp.zeros(done.shape, jnp.int32), success,
                                  done, length, zeros, jnp.ones(elapsed.shape, bool), elapsed)
    _, conv, by_completion = cohorts_lib.ordered_test(config.window_order, cohorts, outcomes, config.outcome_config, 0)
    return outcomes, cohorts, conv, by_completion


def first_pass(at: jax.Array, passed: jax.Array, interactions: jax.Array) -> jax.Array:
    """i32: ``at`` if already set (>= 0), else ``interactions`` where ``passed``, else -1."""
    return jnp.where((at < 0) & passed, interactions, at)


def full_task_success(config: Any, s: Any) -> jax.Array:
    """f32: the full task's windowed training success, in the configured window order."""
    return cohorts_lib.ordered_test(config.window_order, s.cohorts, s.outcomes, config.outcome_config, 0)[0]


def full_task_chunk(run: Any, s: Any) -> Any:
    """``run.chunk`` of a full-task baseline (scratch, GSRS, QRM): at most ``chunk_iterations`` more
    iterations (guarded as ``run.guarded_iteration`` says), then one learning-curve row with the full
    task's windowed success."""
    s = run_iterations(run.running, run._iteration, s, run.config.chunk_iterations,
                       guarded=run.guarded_iteration)
    return s.replace(curve=curve_append(s.curve, s.interactions, full_task_success(run.config, s)))


# ------------------------------------------------------------------------------------ full-task PPO
SHAPING_TERMINALS = ("keep", "zero")

@dataclass(frozen=True)
class FullTaskConfig:
    """PPO on the whole spec. Convergence = the LSTS test on the full task's episodes (window/threshold)."""

    ppo: PPOConfig = field(default_factory=PPOConfig)
    episode_budget: int = 500  # T of a full-task episode (paper)
    window: int = 100  # full-task episodes in the convergence window
    threshold: float = 0.93  # converged when the windowed success is above this
    # Which episodes the convergence window holds: the last complete start cohorts ("start", default: what
    # one sequential env sees, as in the paper's runs) or the last ``window`` to finish ("completion", the
    # rule of LSTS's edge tests): with hundreds of envs and 500-step episodes the first episodes of a cohort
    # to finish are its quick successes, so a completion-ordered window of 100 can pass at 20 % success.
    window_order: str = "start"
    shaping_scale: float = 1.0  # GSRS only: Phi(q) = -scale * hops_to_accept(q) / max finite hops
    # GSRS only: Phi(q') at the step that ends an episode: "zero" (default; Ng et al.'s terminal Phi = 0, the
    # policy-invariant form: the shaping's return is the same for every episode) or "keep" (the appendix's F
    # as written, which pays a bonus for staying alive).
    shaping_terminal: str = "zero"
    budget: int = 50_000_000  # env interactions per seed
    log_capacity: int = 1024  # rows kept for learning curves
    chunk_iterations: int = 64  # PPO iterations per host round-trip
    # Keep training after convergence until this many interactions (0: stop at convergence): the table's
    # --set train_until=, the fixed budget at which every algorithm is evaluated.
    train_until: int = 0

    def __post_init__(self) -> None:
        require_positive_ints(self, ("episode_budget", "window", "budget", "log_capacity", "chunk_iterations"))
        require_train_until(self)
        require_unit_interval(self, ("threshold",))
        require_choice(self, "window_order", cohorts_lib.WINDOW_ORDERS)
        if self.shaping_scale < 0:
            raise ValueError(f"shaping_scale must be >= 0, got {self.shaping_scale}")
        require_choice(self, "shaping_terminal", SHAPING_TERMINALS)

    @property
    def steps_per_iteration(self) -> int:
        """Env steps per PPO iteration (num_envs x num_steps)."""
        return self.ppo.num_envs * self.ppo.num_steps

    @property
    def outcome_config(self) -> teacher_lib.TeacherConfig:
        """Window and threshold of the full-task success test, as a TeacherConfig."""
        return teacher_lib.TeacherConfig(window=self.window, threshold=self.threshold)


@struct.dataclass
class FullTaskRunState:
    """State of a full-task PPO run (scratch / GSRS baselines; one seed)."""
    key: jax.Array
    learner: PPOState
    obs: jax.Array  # [B, ...]
    env: FullTaskState  # [B]
    outcomes: Outcomes  # one task: the full spec, unshaped success (completion order)
    cohorts: cohorts_lib.Cohorts  # the same outcomes by start bucket
    interactions: jax.Array
    episodes: jax.Array
    successes: jax.Array
    iteration: jax.Array
    done: jax.Array  # the full-task convergence test passed
    converged_at: jax.Array
    nan: jax.Array
    curve: SuccessCurve
    completion_passed_at: jax.Array  # i32: when a completion-ordered window would have passed (-1: never)
    stats: chunk_metrics.ChunkMetrics  # this chunk's PPO metrics (one edge: the full task)

    @property
    def finished(self) -> jax.Array:
        """The run stopped: converged or a NaN loss."""
        return self.done | self.nan


class FullTaskRun(ChunkedRun, SuccessEvaluation):
    """PPO (E = 1) on ``FullTaskEnv``; ``shaping`` adds a reward term per automaton transition (0 here)."""

    #: ``_iteration(s)`` does not take ``active``: ``full_task_chunk`` runs the plain loop
    guarded_iteration = False

    name = "scratch"
    learner = "ppo"

    def __init__(self, config: FullTaskConfig, env: Any, env_params: Any, spec: SpecGraph):
        spec.validate(env.propositions)
        self.config, self.env, self.env_params, self.spec = config, env, env_params, spec
        self.arrays = spec.arrays_for(env.propositions)
        self.task_env = FullTaskEnv(env, env_params, self.arrays, budget=config.episode_budget)
        self.agent = PPO(config.ppo, self.task_env.num_actions, 1)

    def shaping(self, node: jax.Array, next_node: jax.Array, done: jax.Array) -> jax.Array:
        """Extra reward of the automaton transition node -> next_node, ``done`` where the step ends the
        episode (from scratch: none)."""
        return jnp.zeros(node.shape, jnp.float32)

    def _reset(self, key: jax.Array, n: int) -> tuple[jax.Array, FullTaskState]:
        return jax.vmap(self.task_env.reset)(jax.random.split(key, n))

    def init(self, key: jax.Array) -> FullTaskRunState:
        cfg = self.config
        k_learner, k_env, key = jax.random.split(key, 3)
        obs, env_state = self._reset(k_env, cfg.ppo.num_envs)
        z = jnp.zeros((), jnp.int32)
        return FullTaskRunState(
            key=key,
            learner=self.agent.init(k_learner, obs[0]),
            obs=obs,
            env=env_state,
            outcomes=outcomes_init(1, cfg.outcome_config),
            cohorts=full_task_cohorts(cfg),
            interactions=z,
            episodes=z,
            successes=z,
            iteration=z,
            done=jnp.zeros((), bool),
            converged_at=jnp.full((), -1, jnp.int32),
            nan=jnp.zeros((), bool),
            curve=curve_init(cfg.log_capacity),
            completion_passed_at=jnp.full((), -1, jnp.int32),
            stats=chunk_metrics.init(chunk_metrics.PPO_METRICS, 1),
        )

    def rollout(self, params: Any, obs: jax.Array, env_state: FullTaskState, key: jax.Array, num_steps: int,
                greedy: bool = False):
        """``num_steps`` steps of every env: ((obs, env_state), (transitions, success, episode length)), the
        last two [T, B] (the length where an episode ended)."""
        num_envs = obs.shape[0]
        step = jax.vmap(self.task_env.step)
        edge = jnp.zeros(num_envs, jnp.int32)

        def one(carry, k):
            obs, es = carry
            k_act, k_env = jax.random.split(k)
            action, logp, value, log_probs = self.agent.act_log_probs(params, obs, edge, k_act, greedy=greedy)
            obs2, es2, reward, done, info = step(jax.random.split(k_env, num_envs), es, action)
            tr = Transition(
                obs=obs, edge=edge, learn=jnp.ones(num_envs, bool), action=action, logp=logp, value=value,
                reward=reward + self.shaping(info["node"], info["next_node"], done), done=done,
                log_probs=log_probs,
            )
            return (obs2, es2), (tr, info["success"], info["t"])

        return scan_packed(one, (obs, env_state), jax.random.split(key, num_steps), (num_envs,))

    def running(self, s: FullTaskRunState) -> jax.Array:
        return ~s.nan & (s.interactions < self.config.budget) & (~s.done | (s.interactions < self.config.train_until))

    def _iteration(self, s: FullTaskRunState) -> FullTaskRunState:
        cfg = self.config
        key, k_roll, k_upd = jax.random.split(s.key, 3)
        (obs, env_state), (traj, success, length) = self.rollout(s.learner.params, s.obs, s.env, k_roll,
                                                                 cfg.ppo.num_steps)
        _, last_value = self.agent.apply(s.learner.params, obs, jnp.zeros(obs.shape[0], jnp.int32))
        learner, metrics = self.agent.update(s.learner, traj, last_value, k_upd)
        nan = jnp.isnan(metrics["loss"]) | s.nan
        learner = jax.tree.map(lambda new, old: jnp.where(nan, old, new), learner, s.learner)
        outcomes, cohorts, conv, by_completion = full_task_observe(cfg, s, traj.done, success, length, env_state.t)
        done = traj.done.reshape(-1)
        interactions = s.interactions + cfg.steps_per_iteration
        return s.replace(
            key=key,
            learner=learner,
            obs=obs,
            env=env_state,
            outcomes=outcomes,
            cohorts=cohorts,
            interactions=interactions,
            episodes=s.episodes + jnp.sum(done).astype(jnp.int32),
            successes=s.successes + jnp.sum(success).astype(jnp.int32),
            iteration=s.iteration + 1,
            done=s.done | conv,
            converged_at=jnp.where(conv & ~s.done, interactions, s.converged_at),
            nan=nan,
            completion_passed_at=first_pass(s.completion_passed_at, by_completion, interactions),
            stats=chunk_metrics.add(s.stats, metrics, metrics["trained"]),
        )

    def chunk(self, s: FullTaskRunState) -> FullTaskRunState:
        return full_task_chunk(self, s)

    # -- what the experiment driver needs ----------------------------------------------------------
    def converged(self, s: FullTaskRunState) -> jax.Array:
        """bool: the full-task success window passed the threshold."""
        return s.done

    def make_evaluate(self, episodes: int = 100):
        """``evaluate(state, key) -> success rate``: first episode of ``episodes`` fresh envs (stochastic)."""
        horizon = self.config.episode_budget

        def evaluate(s: FullTaskRunState, key: jax.Array) -> jax.Array:
            k_reset, k_roll = jax.random.split(key)
            obs, es = self._reset(k_reset, episodes)
            _, (traj, success, _) = self.rollout(s.learner.params, obs, es, k_roll, horizon)
            first = traj.done & (jnp.cumsum(traj.done, axis=0) == 1)
            return jnp.mean(jnp.any(first & success, axis=0).astype(jnp.float32))

        return evaluate


class ScratchRun(FullTaskRun):
    """PPO from scratch on the full task with the sparse reward."""


def make_run(config: FullTaskConfig, env: Any, env_params: Any, spec: SpecGraph) -> ScratchRun:
    """Build PPO from scratch on the full task for this configuration, env and spec."""
    return ScratchRun(config, env, env_params, spec)
