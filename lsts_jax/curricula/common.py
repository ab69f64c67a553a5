"""Machinery every edge-based curriculum shares: batched edge-env rollouts and per-edge bookkeeping.

LSTS, DiRL and the evaluation all do "run the batch of edge episodes for T steps with the stacked policies,
return PPO training data and what the teacher needs"; this module is the one home of that loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
from flax import struct

from lsts_jax import teacher as teacher_lib
from lsts_jax.agents import chunk_metrics
from lsts_jax.agents.networks import any_over_vmap
from lsts_jax.agents.ppo import PPO, PPOState, Transition
from lsts_jax.edge_sums import edge_sum
from lsts_jax.spec import SpecGraph
from lsts_jax.step_outputs import scan_packed
from lsts_jax.tasks import EdgeEnvState, EdgeTaskEnv, StepInfo, TaskContext

S = TypeVar("S")


class EdgeCurriculum:
    """What every edge-task curriculum (LSTS, TSCL, DiRL) is built from: the validated spec's arrays, the
    edge-task env over the user's env, and the edge-stacked PPO learner. Subclasses add their pure
    ``init`` / ``chunk`` (and ``run``)."""

    def __init__(self, config: Any, env: Any, env_params: Any, spec: SpecGraph):
        spec.validate(env.propositions)
        self.config, self.env, self.env_params, self.spec = config, env, env_params, spec
        self.arrays = spec.arrays_for(env.propositions)
        self.num_edges = spec.num_edges
        self.task_env = EdgeTaskEnv(env, env_params, self.arrays, config.task, config.teacher)
        self.agent = PPO(config.ppo, self.task_env.num_actions, self.num_edges)


def run_iterations(running: Callable[[S], jax.Array], iteration: Callable[..., S], state: S, k: int,
                   guarded: bool = False) -> S:
    """``iteration`` while ``running`` holds, at most ``k`` more times (``state.iteration`` counts them).

    Every curriculum's ``chunk`` is this loop: a bounded slice of its run, so the host can checkpoint and
    report progress between slices. A state with ``stats`` (``chunk_metrics.ChunkMetrics``) starts the slice
    with them zeroed, so after it they hold this chunk's learner metrics.

    ``guarded``: ``iteration(state, active)`` keeps a state whose ``active`` (bool scalar) is False as it
    was, and the loop runs while any seed of a vmapped batch is active (``any_over_vmap``). Why: under
    ``vmap`` a loop whose condition differs per seed makes JAX choose between the old and the new value of
    every carried array after each iteration, so XLA copies the whole edge stack's parameters and Adam
    moments before the update scatters one edge into them. A guarded iteration makes that choice on the
    updated edge alone (:func:`learn_iteration`'s ``active``, :func:`hold_inactive`). Same results.
    """
    if isinstance(getattr(state, "stats", None), chunk_metrics.ChunkMetrics):
        state = state.replace(stats=chunk_metrics.reset(state.stats))
    stop = state.iteration + k

    def go(st: S) -> jax.Array:
        return running(st) & (st.iteration < stop)

    if not guarded:
        return jax.lax.while_loop(go, iteration, state)
    return jax.lax.while_loop(lambda st: any_over_vmap(go(st)), lambda st: iteration(st, go(st)), state)


def hold_inactive(active: jax.Array | None, new: S, old: S, own: tuple[str, ...] = ("learner",)) -> S:
    """A guarded iteration's result (:func:`run_iterations`): ``new`` where ``active`` holds, else ``old``,
    except the fields in ``own``, which the iteration has already kept itself (the learner:
    :func:`learn_iteration`'s ``active``; ``active=None``: ``new``)."""
    if active is None:
        return new
    none = dict.fromkeys(own)
    kept = jax.tree.map(lambda n, o: jnp.where(active, n, o), new.replace(**none), old.replace(**none))
    return kept.replace(**{f: getattr(new, f) for f in own})


@struct.dataclass
class EnvBatch:
    """A batch of edge episodes: current observations and edge-env states (leading batch axis B)."""
    obs: jax.Array  # [B, ...]
    state: EdgeEnvState  # [B]


def reset_batch(task_env: EdgeTaskEnv, key: jax.Array, ctx: TaskContext, num_envs: int,
                test: jax.Array | None = None) -> EnvBatch:
    """``num_envs`` fresh edge episodes for ``ctx.new_target`` (vmapped reset); ``test`` (bool[num_envs]):
    the greedy test envs (``EdgeTaskEnv.reset``'s ``test``)."""
    test = jnp.zeros(num_envs, bool) if test is None else jnp.asarray(test, bool)
    obs, state = jax.vmap(task_env.reset, in_axes=(0, None, 0))(jax.random.split(key, num_envs), ctx, test)
    return EnvBatch(obs=obs, state=state)


def rollout(
    learner: PPO,
    task_env: EdgeTaskEnv,
    params: Any,
    batch: EnvBatch,
    ctx: TaskContext,
    key: jax.Array,
    num_steps: int,
    greedy: bool | jax.Array = False,
    trainable: jax.Array | None = None,
    continuation: jax.Array | None = None,
    frozen: jax.Array | None = None,
    greedy_targets: jax.Array | None = None,
    s0_envs: jax.Array | None = None,
    held_envs: jax.Array | None = None,
) -> tuple[EnvBatch, Transition, StepInfo, jax.Array]:
    """``num_steps`` steps of every env; returns (batch, transitions [T, B], infos [T, B], last_value [B]).

    ``trainable`` (bool[E]) marks the edges whose samples are training data and whose segment outcomes are
    recorded; a learned edge is frozen (its policy joined the output chain), so episodes of it that were
    still running when it converged neither train nor count. ``continuation`` (bool[E]) marks the edges
    that are trainable too where they run as an LSTS^ct continuation task (Algorithm 1 line 19 trains
    P[e~] on the continuation, though e~ is not active yet). A failed roll-in's outcome belongs to the
    episode's target (``StepInfo.rollin_failed``) and is kept where the target is trainable. ``greedy``: a
    bool, or bool[B] per env (those envs run every policy, roll-ins included, with argmax actions, and
    take no continuation tasks: their episodes end with the edge they test). ``frozen`` (bool[E]): edges
    whose outcomes are recorded but whose samples are no training data (``confirm_learned``'s held edges);
    ``greedy_targets`` (bool[E]): episodes whose target is one of these act greedily too (see
    :func:`tested_envs`; ``held_envs`` bool[B]: only in these envs). ``s0_envs`` (bool[B]): sampling envs whose
    episodes start as the greedy envs' do (from S0 under ``task.start="reset"`` with ``test_start="s0"``;
    ``LSTSConfig.reset_sampled_s0``).
    """
    num_envs = batch.obs.shape[0]
    step_env = jax.vmap(task_env.step_split, in_axes=(0, 0, 0, None, 0, 0))
    acting = learner.rollout_params(params)  # laid out for the steps once, outside the scan
    # every step's keys, split before the scan in batched calls (the same keys as splitting inside it)
    k_act, k_env = jnp.moveaxis(jax.vmap(jax.random.split)(jax.random.split(key, num_steps)), 1, 0)
    env_keys = jax.vmap(lambda k: jax.vmap(lambda e: jax.random.split(e, 3))(jax.random.split(k, num_envs)))(k_env)

    def one(carry, ks):
        b = carry
        k_act, k_envs = ks
        edge = b.state.exec_edge
        act_greedy = (greedy if greedy_targets is None
                      else tested_envs(greedy, greedy_targets, b.state.target, held_envs))
        # test episodes take no LSTS^ct continuation tasks: the greedy envs', and every episode of a held
        # edge (under ``held_envs`` the sampled ones too: a hold tests the frozen chain and trains nothing)
        testing = act_greedy if held_envs is None else tested_envs(greedy, greedy_targets, b.state.target)
        may_continue = ~jnp.broadcast_to(jnp.asarray(testing, bool), (num_envs,))
        from_s0 = ~may_continue if s0_envs is None else ~may_continue | s0_envs
        action, logp, value, log_probs = learner.act_log_probs(acting, b.obs, edge, k_act, greedy=act_greedy)
        obs, state, info = step_env(k_envs, b.state, action, ctx, may_continue, from_s0)
        if trainable is not None:
            ok = trainable[edge]
            if continuation is not None:
                ok = ok | (info.continuation & continuation[edge])
            info = info.replace(learn=info.learn & ok, record=info.record & ok,
                                rollin_failed=info.rollin_failed & trainable[info.target])
        if frozen is not None:
            info = info.replace(learn=info.learn & ~frozen[edge])
        # the step's policy outputs; the fields a Transition shares with the info (edge, learn, reward,
        # done: the same arrays) are taken from the stacked infos below, so the scan stacks each once
        return EnvBatch(obs=obs, state=state), ((b.obs, action, logp, value, log_probs), info)

    batch, ((obs, action, logp, value, log_probs), infos) = scan_packed(one, batch, (k_act, env_keys), (num_envs,))
    traj = Transition(obs=obs, edge=infos.edge, learn=infos.learn, action=action, logp=logp, value=value,
                      reward=infos.reward, done=infos.done, log_probs=log_probs)
    _, last_value = learner.apply(acting, batch.obs, batch.state.exec_edge)
    return batch, traj, infos, last_value


def tested_envs(greedy: bool | jax.Array | None, greedy_targets: jax.Array | None, target: jax.Array,
                held_envs: jax.Array | None = None) -> jax.Array:
    """bool of ``target``'s shape ([B] or [T, B]): the envs whose episodes act greedily and feed the
    convergence test: the greedy share (``greedy``, bool[B]) and, with ``greedy_targets`` (bool[E]), every
    env whose episode targets one of those edges (a held edge trains on nothing, so each of its episodes
    can be a test episode, and the test window fills ``1 / greedy_fraction`` times faster), or with
    ``held_envs`` (bool[B]) only those envs' (the others keep sampling: ``LSTSConfig.confirm_sampled``)."""
    out = jnp.zeros(target.shape, bool)
    if greedy is not None:
        g = jnp.asarray(greedy, bool)
        out = out | (g if g.ndim == 0 else jnp.broadcast_to(g, target.shape))
    if greedy_targets is not None:
        held = greedy_targets[target]
        out = out | (held if held_envs is None else held & jnp.broadcast_to(held_envs, target.shape))
    return out


def teacher_outcomes(infos: StepInfo, rollin_failures_count: bool = False) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(edge, success, valid), each of the infos' shape: the outcomes a block of steps hands the teacher.

    The finished learning segments, and with ``rollin_failures_count`` each failed roll-in as a failure of
    the episode's target edge (appendix B's eq. 1: an edge's success is measured from S0, prefix included).
    """
    if not rollin_failures_count:
        return infos.edge, infos.success, infos.record
    failed = infos.rollin_failed
    return jnp.where(failed, infos.target, infos.edge), infos.success & ~failed, infos.record | failed


def per_edge_outcomes(
    infos: StepInfo, num_edges: int, rollin_failures_count: bool = False, envs: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """(episodes [E], successes [E]) of the outcomes (``teacher_outcomes``) in a [T, B] block of infos,
    optionally of the envs marked in ``envs`` (bool[B], or per step bool[T, B]) only."""
    edge, success, valid = teacher_outcomes(infos, rollin_failures_count)
    if envs is not None:
        envs = jnp.asarray(envs, bool)
        valid = valid & (envs if envs.ndim == 2 else envs[None, :])
    w = valid.astype(jnp.float32).reshape(-1)
    edge = edge.reshape(-1)
    episodes = edge_sum(w, edge, num_edges)
    successes = edge_sum(w * success.reshape(-1), edge, num_edges)
    return episodes, successes


def per_edge_steps(infos: StepInfo, num_edges: int) -> jax.Array:
    """int32[E]: learning steps spent on each edge in a block of infos (roll-in steps excluded)."""
    w = infos.learn.astype(jnp.int32).reshape(-1)
    return edge_sum(w, infos.edge, num_edges)


def count_iteration(s: S, infos: StepInfo, episodes: jax.Array, steps: int, **fields: Any) -> S:
    """``s`` after one edge-learning iteration: the ``fields`` it produced (key, teacher, learner, envs, nan,
    stats, ...) and the counters every edge curriculum keeps (interactions, roll-in steps, learning steps
    and ``episodes`` (f32[E]) per edge, iteration), ``steps`` env steps of ``infos`` [T, B]."""
    num_edges = episodes.shape[0]
    return s.replace(
        interactions=s.interactions + steps,
        rollin_interactions=s.rollin_interactions + jnp.sum(infos.rollin).astype(jnp.int32),
        edge_interactions=s.edge_interactions + per_edge_steps(infos, num_edges),
        edge_episodes=s.edge_episodes + episodes.astype(jnp.int32),
        iteration=s.iteration + 1,
        **fields,
    )


def learn_iteration(
    learner: PPO,
    task_env: EdgeTaskEnv,
    learner_state: PPOState,
    envs: EnvBatch,
    teacher: teacher_lib.TeacherState,
    ctx: TaskContext,
    k_roll: jax.Array,
    k_upd: jax.Array,
    num_steps: int,
    nan: jax.Array,
    focus: jax.Array | None = None,
    trainable: jax.Array | None = None,
    rollin_failures_count: bool = False,
    greedy: jax.Array | None = None,
    stats: chunk_metrics.ChunkMetrics | None = None,
    frozen: jax.Array | None = None,
    greedy_targets: jax.Array | None = None,
    s0_envs: jax.Array | None = None,
    held_envs: jax.Array | None = None,
    active: jax.Array | None = None,
) -> tuple[EnvBatch, teacher_lib.TeacherState, PPOState, StepInfo, jax.Array, chunk_metrics.ChunkMetrics | None]:
    """One edge-learning iteration shared by the edge curricula (LSTS, DiRL).

    Roll out with only ACTIVE edges trainable (or the given ``trainable`` bool[E]: LSTS's train-on phase
    trains its LEARNED edges), plus, under LSTS^ct, the not yet learned edges that run as continuation
    tasks; record the outcomes in the teacher (time order; ``teacher_outcomes``), take the masked PPO
    update (restricted to the ``focus`` edges if given, see ``PPO.update``), keep the old learner if a
    loss became NaN, and add the update's means to ``stats`` (if given). ``greedy`` (bool[B]): those envs
    act with argmax actions; their steps are counted but are no training data, and only their outcomes go
    to the teacher's ring (the convergence test). ``frozen`` / ``greedy_targets`` / ``s0_envs`` / ``held_envs``: see
    :func:`rollout`; the episodes ``greedy_targets`` makes greedy feed the ring as the greedy share's do.
    ``active`` (bool scalar, from :func:`run_iterations`' guarded loop): False drops the update as a NaN
    does, so the learner comes back unchanged without a select over the whole stack (the caller keeps
    the rest of its state with :func:`hold_inactive`). Returns (envs, teacher, learner_state, infos [T, B],
    nan, stats).
    """
    if trainable is None:
        trainable = teacher.status == teacher_lib.ACTIVE
    continuation = None
    if task_env.config.continue_tasks:
        continuation = (teacher.status == teacher_lib.ACTIVE) | (teacher.status == teacher_lib.INACTIVE)
    envs, traj, infos, last_value = rollout(
        learner, task_env, learner_state.params, envs, ctx, k_roll, num_steps,
        greedy=False if greedy is None else greedy, trainable=trainable, continuation=continuation,
        frozen=frozen, greedy_targets=greedy_targets, s0_envs=s0_envs, held_envs=held_envs,
    )
    edge, success, valid = teacher_outcomes(infos, rollin_failures_count)
    if greedy is not None:
        tested = tested_envs(greedy[None, :], greedy_targets, infos.target, held_envs)
        traj = traj.replace(learn=traj.learn & ~tested)
        valid = valid & tested
    teacher = teacher_lib.record(teacher, edge.reshape(-1), success.reshape(-1), valid.reshape(-1))
    discard = nan if active is None else nan | ~active  # a NaN loss of this update discards it too
    new_learner, metrics = learner.update(learner_state, traj, last_value, k_upd, focus=focus, discard=discard)
    nan = jnp.isnan(metrics["loss"]) | nan
    if stats is not None:
        stats = chunk_metrics.add(stats, metrics, metrics["trained"])
    return envs, teacher, new_learner, infos, nan, stats
