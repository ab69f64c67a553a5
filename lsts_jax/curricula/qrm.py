"""QRM (Q-learning for reward machines): one Q head per automaton node, counterfactual updates.

A DQN-style learner on the full task (``tasks.FullTaskEnv``, 500-step episodes). The network maps an
observation to Q[N, A] (one head per automaton node); the behaviour policy is epsilon-greedy on the head of
the current node. Every real transition (s, a, s') is stored once with the labels of s' and whether the
env itself failed (lava/avoid/termination); a training batch expands it into one experience per automaton
node q: q' = advance(q, L(s')), reward 1 only on entering an accepting node, terminal when q' is accepting
or the env failed, target r + gamma (1 - terminal) max_a Q_target(s', q', a). Accepting nodes have no head to
learn (their experiences are masked out). The replay buffer is a device ring buffer of transitions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from lsts_jax import cohorts as cohorts_lib
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents import chunk_metrics
from lsts_jax.curricula.base import ChunkedRun, SuccessEvaluation
from lsts_jax.curricula.common import hold_inactive
from lsts_jax.curricula.scratch import (
    Outcomes,
    SuccessCurve,
    curve_init,
    first_pass,
    full_task_chunk,
    full_task_cohorts,
    full_task_observe,
    outcomes_init,
)
from lsts_jax.spec import SpecArrays, SpecGraph
from lsts_jax.step_outputs import scan_packed
from lsts_jax.tasks import FullTaskEnv, FullTaskState
from lsts_jax.validation import require_choice, require_positive_ints, require_train_until, require_unit_interval


@dataclass(frozen=True)
class QRMConfig:
    """Q-learning for reward machines (QRM baseline): DQN sizes, exploration, replay, budgets."""
    num_envs: int = 32  # parallel envs per seed
    num_steps: int = 8  # env steps per iteration (per env)
    updates_per_iteration: int = 2  # gradient steps per iteration
    batch_size: int = 128  # transitions per gradient step
    buffer_capacity: int = 50_000  # replay buffer size (transitions)
    learning_starts: int = 5_000  # transitions in the buffer before learning
    target_every: int = 250  # iterations between target-network copies
    lr: float = 5e-4  # Adam learning rate
    gamma: float = 0.99  # discount factor
    max_grad_norm: float = 10.0  # global gradient norm clip
    eps_start: float = 1.0  # initial exploration epsilon
    eps_end: float = 0.05  # final exploration epsilon
    eps_decay: int = 500_000  # interactions of linear decay
    eval_eps: float = 0.05  # exploration epsilon of the evaluation
    hidden: int = 128  # width of the Q network's hidden layers
    episode_budget: int = 500  # T of a full-task episode
    window: int = 100  # full-task episodes in the convergence window
    threshold: float = 0.93  # converged when the windowed success is above this
    window_order: str = "start"  # the convergence window's episodes, as in FullTaskConfig
    budget: int = 50_000_000  # env interactions per seed
    log_capacity: int = 1024  # rows kept for learning curves
    chunk_iterations: int = 64  # iterations per host round-trip
    # Keep training after convergence until this many interactions (0: stop at convergence): the table's
    # --set train_until=, the fixed budget at which every algorithm is evaluated.
    train_until: int = 0

    def __post_init__(self) -> None:
        ints = ("num_envs", "num_steps", "updates_per_iteration", "batch_size", "buffer_capacity", "target_every",
                "eps_decay", "hidden", "episode_budget", "window", "budget", "log_capacity", "chunk_iterations")
        require_positive_ints(self, ints, "qrm.")
        require_unit_interval(self, ("gamma", "eps_start", "eps_end", "eval_eps", "threshold"), "qrm.")
        require_choice(self, "window_order", cohorts_lib.WINDOW_ORDERS, "qrm.")
        require_train_until(self)

    @property
    def steps_per_iteration(self) -> int:
        """Env steps per iteration (num_envs x num_steps)."""
        return self.num_envs * self.num_steps

    @property
    def outcome_config(self) -> teacher_lib.TeacherConfig:
        """Window and threshold of the full-task success test, as a TeacherConfig."""
        return teacher_lib.TeacherConfig(window=self.window, threshold=self.threshold)

    @staticmethod
    def from_preset(name: str, **kw: Any) -> QRMConfig:
        """The QRM configuration matching a named preset (``quick`` or ``paper``)."""
        if name == "quick":
            return QRMConfig(num_envs=32, num_steps=8, buffer_capacity=20_000, learning_starts=2_000,
                             eps_decay=150_000, chunk_iterations=kw.pop("chunk_iterations", 32) * 4, **kw)
        return QRMConfig(num_envs=256, num_steps=8, updates_per_iteration=4, batch_size=256,
                         buffer_capacity=500_000, learning_starts=20_000, eps_decay=5_000_000, hidden=256,
                         chunk_iterations=kw.pop("chunk_iterations", 64) * 4, **kw)


class QNetwork(nn.Module):
    """obs -> Q[N, A]: a shared MLP torso and one linear head per automaton node."""

    num_nodes: int
    num_actions: int
    hidden: int = 128

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = obs.astype(jnp.float32).reshape(obs.shape[0], -1)
        x = nn.relu(nn.Dense(self.hidden)(x))
        x = nn.relu(nn.Dense(self.hidden)(x))
        return nn.Dense(self.num_nodes * self.num_actions)(x).reshape(-1, self.num_nodes, self.num_actions)


@struct.dataclass
class Replay:
    """Uniform transition replay with the labels of the next state (for counterfactual updates)."""
    obs: jax.Array  # [C, ...]
    action: jax.Array  # i32[C]
    next_obs: jax.Array  # [C, ...] the true next observation (before any auto-reset)
    labels: jax.Array  # bool[C, P] labels of the next state
    fail: jax.Array  # bool[C] the env failed (avoid/termination), whatever the automaton node
    ptr: jax.Array
    size: jax.Array


def replay_init(capacity: int, obs_example: jax.Array, num_props: int) -> Replay:
    """An empty replay of ``capacity`` transitions shaped like ``obs_example``."""
    z = jnp.zeros((capacity,) + obs_example.shape, obs_example.dtype)
    return Replay(obs=z, action=jnp.zeros(capacity, jnp.int32), next_obs=z,
                  labels=jnp.zeros((capacity, num_props), bool), fail=jnp.zeros(capacity, bool),
                  ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def replay_add(buf: Replay, obs, action, next_obs, labels, fail, keep: jax.Array | None = None) -> Replay:
    """Append a batch of M transitions (M <= capacity) at the ring pointer.

    ``keep`` (bool scalar) False adds nothing: the M rows at the pointer are written back as they were and
    the pointer and size stay. Why not a choice between the old and the new buffer afterwards: that keeps
    the old buffer alive past the in-place write, and XLA then copies the whole ring (a GB for the seeds of
    the table's QRM row) in every iteration.
    """
    cap, m = buf.action.shape[0], action.shape[0]
    idx = (buf.ptr + jnp.arange(m)) % cap

    def put(ring: jax.Array, rows: jax.Array) -> jax.Array:
        return ring.at[idx].set(rows if keep is None else jnp.where(keep, rows, ring[idx]))

    added = m if keep is None else jnp.where(keep, m, 0)
    return Replay(obs=put(buf.obs, obs), action=put(buf.action, action), next_obs=put(buf.next_obs, next_obs),
                  labels=put(buf.labels, labels), fail=put(buf.fail, fail), ptr=(buf.ptr + added) % cap,
                  size=jnp.minimum(buf.size + added, cap))


def counterfactual_targets(
    q_next: jax.Array, labels: jax.Array, fail: jax.Array, arrays: SpecArrays, advance, gamma: float
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """For a batch of real transitions and EVERY automaton node q: (target [B, N], reward [B, N], valid [B, N]).

    ``q_next``: target-network Q(s', ., .) [B, N, A]; ``advance(node, labels) -> next node``.
    """
    n_nodes = arrays.accepting.shape[0]
    nodes = jnp.arange(n_nodes)
    nxt = jax.vmap(lambda lab: jax.vmap(lambda q: advance(q, lab))(nodes))(labels)  # [B, N]
    acc = arrays.accepting
    reward = (acc[nxt] & ~acc[nodes][None, :]).astype(jnp.float32)
    terminal = acc[nxt] | fail[:, None]
    v_next = jnp.max(jnp.take_along_axis(q_next, nxt[:, :, None], axis=1), axis=-1)  # [B, N]
    target = reward + gamma * (1.0 - terminal.astype(jnp.float32)) * v_next
    valid = jnp.broadcast_to(~acc[nodes][None, :], nxt.shape)
    return target, reward, valid


@struct.dataclass
class QRMState:
    """QRM run state: Q-network parameters, target, replay, env batch, counters (one seed)."""
    key: jax.Array
    params: Any
    target_params: Any
    opt_state: Any
    buffer: Replay
    obs: jax.Array
    env: FullTaskState
    outcomes: Outcomes
    cohorts: cohorts_lib.Cohorts
    interactions: jax.Array
    iteration: jax.Array
    done: jax.Array
    converged_at: jax.Array
    nan: jax.Array
    curve: SuccessCurve
    completion_passed_at: jax.Array  # i32: as in FullTaskRunState
    stats: chunk_metrics.ChunkMetrics  # this chunk's mean TD loss (``chunk_metrics.DQN_METRICS``, one edge)

    @property
    def finished(self) -> jax.Array:
        """The run stopped: converged or a NaN loss."""
        return self.done | self.nan


class QRMRun(ChunkedRun, SuccessEvaluation):
    """The compiled pieces of QRM on one env and spec (one Q-head per automaton node)."""

    name = "qrm"
    learner = "dqn"
    def __init__(self, config: QRMConfig, env: Any, env_params: Any, spec: SpecGraph):
        spec.validate(env.propositions)
        self.config, self.env, self.env_params, self.spec = config, env, env_params, spec
        self.arrays = spec.arrays_for(env.propositions)
        self.task_env = FullTaskEnv(env, env_params, self.arrays, budget=config.episode_budget)
        self.net = QNetwork(self.arrays.num_nodes, self.task_env.num_actions, config.hidden)
        self.tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.lr))

    def _reset(self, key, n):
        return jax.vmap(self.task_env.reset)(jax.random.split(key, n))

    def init(self, key: jax.Array) -> QRMState:
        cfg = self.config
        k_net, k_env, key = jax.random.split(key, 3)
        obs, es = self._reset(k_env, cfg.num_envs)
        params = self.net.init(k_net, obs[:1])
        z = jnp.zeros((), jnp.int32)
        return QRMState(
            key=key, params=params, target_params=params, opt_state=self.tx.init(params),
            buffer=replay_init(cfg.buffer_capacity, obs[0], self.arrays.num_props), obs=obs, env=es,
            outcomes=outcomes_init(1, cfg.outcome_config), cohorts=full_task_cohorts(cfg), interactions=z, iteration=z,
            done=jnp.zeros((), bool), converged_at=jnp.full((), -1, jnp.int32), nan=jnp.zeros((), bool),
            curve=curve_init(cfg.log_capacity), completion_passed_at=jnp.full((), -1, jnp.int32),
            stats=chunk_metrics.init(chunk_metrics.DQN_METRICS, 1),
        )

    def _act(self, params, obs, node, key, eps):
        q = self.net.apply(params, obs)  # [B, N, A]
        q_node = jnp.take_along_axis(q, node[:, None, None], axis=1)[:, 0]
        k_e, k_a = jax.random.split(key)
        rand = jax.random.randint(k_a, node.shape, 0, q.shape[-1])
        explore = jax.random.uniform(k_e, node.shape) < eps
        return jnp.where(explore, rand, jnp.argmax(q_node, -1)).astype(jnp.int32)

    def rollout(self, params, obs, es, key, num_steps, eps):
        """``num_steps`` epsilon-greedy steps of the env batch; returns the new batch and transitions."""
        n = obs.shape[0]
        step = jax.vmap(self.task_env.step)
        avoid = self.arrays.avoid

        def one(carry, k):
            obs, es = carry
            k_act, k_env = jax.random.split(k)
            action = self._act(params, obs, es.node, k_act, eps)
            obs2, es2, _, done, info = step(jax.random.split(k_env, n), es, action)
            fail = info["terminated"] | jnp.any(avoid[None, :] & info["labels"], axis=-1)
            out = (obs, action, info["obs"], info["labels"], fail, done, info["success"], info["t"])
            return (obs2, es2), out

        return scan_packed(one, (obs, es), jax.random.split(key, num_steps), (n,))

    def loss(self, params, target_params, batch):
        """Huber TD loss of every automaton node's Q-head on counterfactual targets, averaged over valid pairs."""
        obs, action, next_obs, labels, fail = batch
        q_next = self.net.apply(target_params, next_obs)
        target, _, valid = counterfactual_targets(q_next, labels, fail, self.arrays, self.task_env.advance,
                                                  self.config.gamma)
        q = self.net.apply(params, obs)  # [B, N, A]
        q_sa = jnp.take_along_axis(q, action[:, None, None], axis=-1)[..., 0]  # [B, N]
        err = optax.huber_loss(q_sa, jax.lax.stop_gradient(target))
        w = valid.astype(jnp.float32)
        return jnp.sum(err * w) / jnp.maximum(jnp.sum(w), 1.0)

    def running(self, s: QRMState) -> jax.Array:
        learning = ~s.done | (s.interactions < self.config.train_until)
        return learning & ~s.nan & (s.interactions < self.config.budget)

    #: ``_iteration(s, active)`` keeps a stopped seed's state itself (``run_iterations(guarded=True)``)
    guarded_iteration = True

    def _iteration(self, s: QRMState, active: jax.Array | None = None) -> QRMState:
        """Roll out, add to the replay, take the gradient steps; ``active`` False (a seed that stopped inside
        a vmapped loop): ``s`` unchanged, the replay kept in place (``replay_add``'s ``keep``)."""
        cfg = self.config
        key, k_roll, k_upd = jax.random.split(s.key, 3)
        frac = jnp.minimum(s.interactions / cfg.eps_decay, 1.0)
        eps = cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)
        (obs, es), (o, a, o2, lab, fail, done, succ, length) = self.rollout(s.params, s.obs, s.env, k_roll,
                                                                     cfg.num_steps, eps)
        flat = lambda x: x.reshape((-1,) + x.shape[2:])
        buf = replay_add(s.buffer, flat(o), flat(a), flat(o2), flat(lab), flat(fail), keep=active)

        def upd(carry, k):
            params, opt_state = carry
            idx = jax.random.randint(k, (cfg.batch_size,), 0, jnp.maximum(buf.size, 1))
            batch = (buf.obs[idx], buf.action[idx], buf.next_obs[idx], buf.labels[idx], buf.fail[idx])
            loss, g = jax.value_and_grad(self.loss)(params, s.target_params, batch)
            updates, opt_state = self.tx.update(g, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(upd, (s.params, s.opt_state),
                                                   jax.random.split(k_upd, cfg.updates_per_iteration))
        learn = buf.size >= cfg.learning_starts
        nan = s.nan | (learn & jnp.any(jnp.isnan(losses)))
        keep = learn & ~nan
        if active is not None:
            keep = keep & active
        params = jax.tree.map(lambda n, o: jnp.where(keep, n, o), params, s.params)
        opt_state = jax.tree.map(lambda n, o: jnp.where(keep, n, o), opt_state, s.opt_state)
        it = s.iteration + 1
        copy_target = it % cfg.target_every == 0
        if active is not None:
            copy_target = copy_target & active
        target_params = jax.tree.map(lambda p, t: jnp.where(copy_target, p, t), params, s.target_params)
        outcomes, cohorts, conv, by_completion = full_task_observe(cfg, s, done, succ, length, es.t)
        interactions = s.interactions + cfg.steps_per_iteration
        return hold_inactive(active, s.replace(
            key=key, params=params, target_params=target_params, opt_state=opt_state, buffer=buf, obs=obs,
            env=es, outcomes=outcomes, cohorts=cohorts, interactions=interactions, iteration=it, done=s.done | conv,
            converged_at=jnp.where(conv & ~s.done, interactions, s.converged_at), nan=nan,
            completion_passed_at=first_pass(s.completion_passed_at, by_completion, interactions),
            stats=chunk_metrics.add(s.stats, {"td_loss": jnp.mean(losses)[None]}, keep[None]),
        ), s, own=("buffer", "params", "opt_state", "target_params"))

    def chunk(self, s: QRMState) -> QRMState:
        return full_task_chunk(self, s)

    def converged(self, s: QRMState) -> jax.Array:
        """bool: the full-task success window passed the threshold."""
        return s.done

    def make_evaluate(self, episodes: int = 100):
        """Success of the first episode of ``episodes`` fresh envs, epsilon-greedy with ``eval_eps``."""
        horizon, eps = self.config.episode_budget, self.config.eval_eps

        def evaluate(s: QRMState, key: jax.Array) -> jax.Array:
            k_reset, k_roll = jax.random.split(key)
            obs, es = self._reset(k_reset, episodes)
            _, out = self.rollout(s.params, obs, es, k_roll, horizon, eps)
            done, succ = out[5], out[6]
            first = done & (jnp.cumsum(done, axis=0) == 1)
            return jnp.mean(jnp.any(first & succ, axis=0).astype(jnp.float32))

        return evaluate


def make_run(config: QRMConfig, env: Any, env_params: Any, spec: SpecGraph) -> QRMRun:
    """Build the QRM program for this configuration, env and specification."""
    return QRMRun(config, env, env_params, spec)
