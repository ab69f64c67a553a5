"""The learned policies of a run state, alone: what ``lsts train`` writes to ``policies.msgpack``.

A run state carries much that only training needs: replay rings, target networks, optimiser states, the
env batch. A paper-preset PandaPush2 state of 2 seeds at 304 envs is 1,163 MiB, its policies 8.6 MiB. These
bytes hold every edge's networks (and, for DDPG + HER, the observation / goal normalisers) and the teacher,
which says which edges are learned and hence which chain of policies runs. That is all that evaluating,
rendering (``lsts render``) or rolling out the chain needs, on any machine.

Works for the run states of LSTS (PPO learner) and LSTS + DDPG/HER, with any leading seed axes.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from lsts_jax.agents.ddpg_her import DDPGState
from lsts_jax.agents.ppo import PPOState


def policies_only(learner: PPOState | DDPGState) -> PPOState | DDPGState:
    """The learner without what only training needs (optimiser states; DDPG's target networks)."""
    if isinstance(learner, DDPGState):
        return learner.replace(actor_target=None, critic_target=None, actor_opt=None, critic_opt=None)
    if isinstance(learner, PPOState):
        return learner.replace(opt_state=None)
    raise TypeError(f"no policies to save in a learner of type {type(learner).__name__}")


def to_bytes(state: Any) -> bytes:
    """``state``'s learned policies and teacher as msgpack bytes (see the module docstring)."""
    return serialization.msgpack_serialize({
        "learner": serialization.to_state_dict(policies_only(jax.device_get(state.learner))),
        "teacher": serialization.to_state_dict(jax.device_get(state.teacher)),
    })


def restore(state: Any, data: bytes) -> Any:
    """``state`` with the policies and teacher of ``data`` (:func:`to_bytes`) in place of its own.

    ``state`` must come from the same run configuration with the same leading seed axes, e.g.
    ``jax.vmap(run.init)(keys)``; bytes of other shapes raise a ValueError. DDPG's target networks are set
    to the restored networks; optimiser states, replay rings and env batches stay as ``state`` has them. So
    the result is for evaluation and roll-outs, not for continuing training: a checkpoint does that.
    """
    saved = jax.tree.map(jnp.asarray, serialization.msgpack_restore(data))  # device arrays, as in ``state``
    like = policies_only(state.learner)
    try:
        got = serialization.from_state_dict(like, saved["learner"])
        teacher = serialization.from_state_dict(state.teacher, saved["teacher"])
    except (KeyError, ValueError, TypeError) as e:
        raise ValueError(f"the saved policies are of another learner or run ({e})") from None
    for name, a, b in (("learner", got, like), ("teacher", teacher, state.teacher)):
        if jax.tree.map(np.shape, a) != jax.tree.map(np.shape, b):
            raise ValueError(f"the saved policies' {name} has other shapes than this run's (another config, "
                             "env or number of seeds)")
    if isinstance(got, DDPGState):
        learner = state.learner.replace(actor=got.actor, critic=got.critic, actor_target=got.actor,
                                        critic_target=got.critic, obs_norm=got.obs_norm, goal_norm=got.goal_norm,
                                        updates=got.updates)
    else:
        learner = state.learner.replace(params=got.params, updates=got.updates)
    return state.replace(learner=learner, teacher=teacher)
