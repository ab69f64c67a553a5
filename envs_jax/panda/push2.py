"""PandaPush2: push two cubes to their own targets, in either order (the paper's Panda task, MJX)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs_jax.core import object_goal_view, other_targets
from envs_jax.panda.base import OBJECT_HALF, TABLE_CENTRE, PandaEnv, sample_separated
from envs_jax.panda.push import XY_RANGE

MIN_SEPARATION = 0.07  # > a cube's diagonal (0.057 m) plus margin


class PandaPush2(PandaEnv):
    """Two cubes, two targets on the table; propositions p1 / p2 = cube i within 0.05 m of target i.

    Layout: observation 30-D = ee pos, ee vel, then for cube 1 and cube 2 (pos, euler, lin vel, ang vel);
    achieved goal = (cube 1 pos, cube 2 pos), desired goal = (target 1, target 2), 6-D each. Reset: the
    cubes are >= 0.07 m apart, and each target is >= 0.07 m from both cubes and from the other target, so
    no proposition holds at reset and no target starts occupied. The env's own reward / done are those
    of the whole task (both cubes placed); edge tasks use :meth:`edge_goal` for a goal-conditioned view.
    """

    scene = "push2"
    n_objects = 2
    n_targets = 2
    propositions = ("p1", "p2")
    default_spec = "(p1 ; p2) | (p2 ; p1)"

    def _sample_objects(self, key: jax.Array) -> jax.Array:
        return self._sample_xy(key, None)

    def _sample_goals(self, key: jax.Array, objects: jax.Array) -> jax.Array:
        return self._sample_xy(key, objects)

    def _sample_xy(self, key: jax.Array, avoid: jax.Array | None) -> jax.Array:
        low = jnp.array([-XY_RANGE, -XY_RANGE, OBJECT_HALF]) + TABLE_CENTRE
        high = jnp.array([XY_RANGE, XY_RANGE, OBJECT_HALF]) + TABLE_CENTRE
        return sample_separated(key, 2, low, high, MIN_SEPARATION, avoid=avoid)

    @staticmethod
    def edge_goal_from_goals(achieved: jax.Array, desired: jax.Array, i: jax.Array | int):
        """(cube i position, target i) from the 6-D goals; ``i`` may be traced (0 = p1, 1 = p2)."""
        return object_goal_view(achieved, desired, i, 3)

    @staticmethod
    def edge_context_from_goals(desired: jax.Array, i: jax.Array | int) -> jax.Array:
        """The other cube's target (3-D): what an edge policy of cube i sees besides its goal view."""
        return other_targets(desired, i, 3)

    def edge_goal(self, state: State, i: jax.Array | int) -> tuple[jax.Array, jax.Array]:
        """Goal-conditioned view of the edge whose target proposition is ``p{i+1}``: (achieved, desired).

        Both are 3-D, so one goal-conditioned policy per edge can be trained with HER using
        ``PandaPush.compute_reward``-style relabelling (``env.compute_reward`` works on 3-D goals too).
        """
        return self.edge_goal_from_goals(state.info["achieved_goal"], state.info["desired_goal"], i)
