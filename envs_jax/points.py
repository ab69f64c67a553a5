"""Two 2-D points and their targets with PandaPush2's goal-conditioned interface: toys for DDPG + HER curricula.

They compile in seconds on a CPU, so the tests and ``bench/avoid_reward_toy.py`` exercise the same LSTS +
DDPG/HER program as PandaPush2. A subclass supplies ``reset`` and ``step`` (and ``action_size``); this
base supplies the observation layout (points, points as achieved goals, targets), the per-object goal view,
the sparse reward and the labels p_i = point i within ``RADIUS`` of target i.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs_jax.core import object_goal_view, other_targets

RADIUS = 0.1  # p_i: point i within RADIUS of target i


class TwoPointGoals:
    """Base of the two-point toys: obs = [points (4), achieved goal = points (4), targets (4)]."""

    propositions = ("p1", "p2")
    obs_dim = 4
    goal_slices = {"observation": slice(0, 4), "achieved_goal": slice(4, 8), "desired_goal": slice(8, 12)}

    @staticmethod
    def edge_goal_from_goals(achieved: jax.Array, desired: jax.Array, i: jax.Array | int):
        return object_goal_view(achieved, desired, i, 2)

    @staticmethod
    def edge_context_from_goals(desired: jax.Array, i: jax.Array | int) -> jax.Array:
        return other_targets(desired, i, 2)

    def compute_reward(self, achieved: jax.Array, desired: jax.Array) -> jax.Array:
        return (jnp.linalg.norm(achieved - desired, axis=-1) < RADIUS).astype(jnp.float32) - 1.0

    def state(self, points: jax.Array, targets: jax.Array) -> State:
        """The State of points [2, 2] and targets [2, 2] (zero reward and done: the curriculum decides)."""
        p, g = points.reshape(-1), targets.reshape(-1)
        return State(pipeline_state=None, obs=jnp.concatenate([p, p, g]), reward=jnp.zeros(()),
                     done=jnp.zeros(()), info={})

    def labels(self, s: State, params=None) -> jax.Array:
        p, g = s.obs[:4].reshape(2, 2), s.obs[8:12].reshape(2, 2)
        return jnp.linalg.norm(p - g, axis=-1) < RADIUS
