"""Success of the whole specification: the learned policy chain run from S0 (appendix section B).

Each evaluation episode starts in S0 and executes the learned edge policies along the learned path
q0 -> ... -> F in order (the same roll-in machinery that training uses, with the last path edge as the
target); it succeeds when an accepting node is reached. Each segment has the edge budget T.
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


@struct.dataclass
class EvalResult:
    success_rate: jax.Array  # f32: fraction of episodes that reached an accepting node
    episodes: jax.Array  # i32
    path: jax.Array  # i32[N-1]: edge ids along the learned path, -1 padded
    interactions: jax.Array  # i32: env steps the evaluation took (not part of the training count)


def make_evaluator(
    env: Any, env_params: Any, arrays: SpecArrays, task: TaskConfig, learner: PPO, episodes: int = 100,
    greedy: bool = False,
):
    """A jittable ``evaluate(params, teacher_state, key) -> EvalResult`` over ``episodes`` episodes."""
    if episodes < 1:
        raise ValueError(f"eval episodes must be >= 1, got {episodes}")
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
