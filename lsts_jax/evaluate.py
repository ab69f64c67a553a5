"""Success of the whole specification: the learned policy chain run from S0 (appendix section B).

Each evaluation episode starts in S0 and executes the learned edge policies along the learned path
q0 -> ... -> F in order (the same roll-in machinery that training uses, with the last path edge as the
target); it succeeds when an accepting node is reached. Each segment has the edge budget T.
``chain_episode`` runs one such episode and keeps every env state, for pictures and animations of the chain.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.ppo import PPO
from lsts_jax.curricula.common import reset_batch, rollout
from lsts_jax.spec import SpecArrays
from lsts_jax.tasks import EdgeTaskEnv, TaskConfig, make_context
from lsts_jax.validation import require_positive_int


@struct.dataclass
class EvalResult:
    """Outcome of ``evaluate``: success rate of the policy chain, episodes, learned path, env steps."""
    success_rate: jax.Array  # f32: fraction of episodes that reached an accepting node
    episodes: jax.Array  # i32
    path: jax.Array  # i32[N-1]: edge ids along the learned path, -1 padded
    interactions: jax.Array  # i32: env steps the evaluation took (not part of the training count)


def make_evaluator(
    env: Any, env_params: Any, arrays: SpecArrays, task: TaskConfig, learner: PPO, episodes: int = 100,
    greedy: bool | jax.Array = False,
):
    """A jittable ``evaluate(params, teacher_state, key) -> EvalResult`` over ``episodes`` episodes.

    ``greedy`` may be a traced bool (build the evaluator inside the traced function): ``lsts_jax.driver``
    compiles one evaluation for the sampled and the greedy policy instead of two.
    """
    require_positive_int("eval_episodes", episodes)
    # Evaluation always starts in S0 and never continues past the chain: roll-in semantics, no LSTS^ct.
    eval_task = replace(task, start="rollin", continue_tasks=False)
    task_env = EdgeTaskEnv(env, env_params, arrays, eval_task)
    num_nodes = int(arrays.accepting.shape[0])
    horizon = task.edge_budget * max(num_nodes - 1, 1)

    def evaluate(params: Any, teacher: teacher_lib.TeacherState, key: jax.Array) -> EvalResult:
        path = teacher_lib.learned_path(teacher, arrays)
        last = jnp.max(jnp.where(path >= 0, jnp.arange(path.shape[0]), -1))
        target = jnp.where(last >= 0, path[jnp.maximum(last, 0)], 0)
        ctx = make_context(teacher, arrays, target)
        k_reset, k_roll = jax.random.split(key)
        batch = reset_batch(task_env, k_reset, ctx, episodes)
        _, traj, infos, _ = rollout(learner, task_env, params, batch, ctx, k_roll, horizon, greedy=greedy)
        # Only each env's first episode counts.
        first_done = jnp.cumsum(infos.episode_done, axis=0) == 1
        first = infos.episode_done & first_done
        accepted = jnp.any(first & infos.accepted, axis=0)
        ran = jnp.argmax(first, axis=0) + 1
        ok = teacher.done
        return EvalResult(
            success_rate=jnp.where(ok, jnp.mean(accepted.astype(jnp.float32)), 0.0),
            episodes=jnp.int32(episodes),
            path=path,
            interactions=jnp.sum(ran).astype(jnp.int32),
        )

    return evaluate


@struct.dataclass
class ChainEpisode:
    """One evaluation episode of the policy chain, step by step (arrays of a fixed horizon H)."""

    initial: Any  # env state in S0, before the first step
    states: Any  # env states after each step, leading axis H (valid up to ``length``)
    edge: jax.Array  # i32[H]: the edge whose policy acted at each step
    length: jax.Array  # i32: steps until the episode ended (H if it did not end)
    accepted: jax.Array  # bool: the episode reached an accepting node (the whole spec holds)
    success: jax.Array  # bool: the target edge's segment (the chain's last edge, or ``edge``) succeeded


def chain_episode(
    env: Any, env_params: Any, arrays: SpecArrays, task: TaskConfig, learner: PPO, params: Any,
    teacher: teacher_lib.TeacherState, key: jax.Array, greedy: bool = False, edge: int | jax.Array | None = None,
) -> ChainEpisode:
    """One episode of the learned policy chain from S0, as ``make_evaluator`` runs it, with every env state.

    ``params`` / ``teacher`` are one seed's (unbatched) learner parameters and teacher state. Before the
    spec is learned there is no chain: the episode then runs edge 0's policy, as the evaluator does. Frames
    for an animation: ``[initial] + states[:length]`` (e.g. ``envs_jax.gridworld.save_trajectory``).
    ``edge``: an episode of that edge instead, as training runs it (roll-in along the learned edges to its
    source, then its own policy until it succeeds or its budget runs out); ``success`` says how it ended.
    """
    eval_task = replace(task, start="rollin", continue_tasks=False)
    task_env = EdgeTaskEnv(env, env_params, arrays, eval_task)
    num_nodes = int(arrays.accepting.shape[0])
    horizon = task.edge_budget * max(num_nodes - 1, 1)
    params, teacher = jax.tree.map(jnp.asarray, (params, teacher))  # host (numpy) copies are fine too
    path = teacher_lib.learned_path(teacher, arrays)
    last = jnp.max(jnp.where(path >= 0, jnp.arange(path.shape[0]), -1))
    target = jnp.where(last >= 0, path[jnp.maximum(last, 0)], 0) if edge is None else jnp.asarray(edge, jnp.int32)
    ctx = make_context(teacher, arrays, target)
    k_reset, k_run = jax.random.split(key)
    obs, state = task_env.reset(k_reset, ctx)
    acting = learner.rollout_params(params)

    def one(carry, k):
        obs, state = carry
        k_act, k_step = jax.random.split(k)
        action, _, _ = learner.act(acting, obs[None], state.exec_edge[None], k_act, greedy=greedy)
        # The env state right after the step, before EdgeTaskEnv's auto-reset at an episode end (same key
        # split as EdgeTaskEnv.step, so it is the state that step judged).
        k_env = jax.random.split(k_step, 3)[0]
        _, after, _, _, _ = env.step_env(k_env, state.env, action[0], env_params)
        obs2, state2, info = task_env.step(k_step, state, action[0], ctx)
        won = info.done & info.success & (info.edge == target)
        return (obs2, state2), (after, info.edge, info.episode_done, info.accepted, won)

    _, (states, edges, done, accepted, won) = jax.lax.scan(one, (obs, state), jax.random.split(k_run, horizon))
    ended = jnp.any(done)
    first = jnp.argmax(done)
    return ChainEpisode(
        initial=state.env,
        states=states,
        edge=edges,
        length=jnp.where(ended, first + 1, horizon).astype(jnp.int32),
        accepted=ended & accepted[first],
        success=ended & won[first],
    )
