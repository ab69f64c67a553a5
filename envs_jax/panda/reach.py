"""PandaReach: move the end effector to a target in the air (panda-gym's PandaReach, MJX)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs_jax.panda.base import TABLE_CENTRE, PandaEnv

GOAL_LOW = jnp.array([-0.15, -0.15, 0.0]) + TABLE_CENTRE
GOAL_HIGH = jnp.array([0.15, 0.15, 0.3]) + TABLE_CENTRE


class PandaReach(PandaEnv):
    """Observation 6-D (ee position, ee velocity); achieved goal = ee position; goal ~ U(GOAL_LOW, GOAL_HIGH).

    Proposition ``reached``: the end effector is within 0.05 m of the goal.
    """

    scene = "reach"
    n_objects = 0
    n_targets = 1
    propositions = ("reached",)
    default_spec = "reached"

    def _sample_goals(self, key: jax.Array, objects: jax.Array) -> jax.Array:
        return jax.random.uniform(key, (1, 3), minval=GOAL_LOW, maxval=GOAL_HIGH)
