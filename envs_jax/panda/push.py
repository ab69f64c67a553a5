"""PandaPush: push a 4 cm cube to a target on the table (panda-gym's PandaPush, MJX, gripper blocked)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs_jax.panda.base import OBJECT_HALF, TABLE_CENTRE, PandaEnv

XY_RANGE = 0.15  # object and goal x, y ~ U(-0.15, 0.15) around the table centre


def sample_on_table(key: jax.Array, n: int) -> jax.Array:
    """[n, 3] positions of cubes resting on the table, x, y ~ U(+-XY_RANGE)."""
    xy = jax.random.uniform(key, (n, 2), minval=-XY_RANGE, maxval=XY_RANGE) + TABLE_CENTRE[:2]
    return jnp.concatenate([xy, jnp.full((n, 1), OBJECT_HALF)], axis=1)


class PandaPush(PandaEnv):
    """Observation 18-D (ee pos, ee vel, cube pos, euler, lin vel, ang vel); achieved goal = cube position.

    Object and goal are sampled independently as in panda-gym (the goal lies on the table, z = 0.02).
    Proposition ``pushed``: the cube is within 0.05 m of the goal.
    """

    scene = "push"
    n_objects = 1
    n_targets = 1
    propositions = ("pushed",)
    default_spec = "pushed"

    def _sample_objects(self, key: jax.Array) -> jax.Array:
        return sample_on_table(key, 1)

    def _sample_goals(self, key: jax.Array, objects: jax.Array) -> jax.Array:
        return sample_on_table(key, 1)
