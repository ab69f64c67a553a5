"""Search-and-Rescue's last good-order edge, q4 -Fire-> q7, as an env of its own: a PPO preset's test bench.

Why: on the whole spec LSTS reaches that edge only after about 1e6 interactions (the four edges before it);
started in q4's world, a preset's effect on the edge shows within a few 1e5 interactions. The world is the
one after Key, Door, Rescued and Extinguisher (key consumed, door open, survivors rescued, extinguisher
carried); the agent stands where the Extinguisher edge's pickup leaves it, chosen by the start heading h:
h = 0 west of the extinguisher's cell facing east, 1 north of it facing south, 2 east of it facing west,
3 on the cell itself facing north (the hand-built start, ``reset_to_props``).

Usage (a ``module:attr`` env gets the shared quick preset, so set this env's preset values by hand)::

    lsts train --env bench.sr_fire_edge:FireStart --spec "Fire ensuring !Lava" --algo lsts --seeds 1 \\
        --set budget=4e5 --set ppo.ent_coef=0.01 --set ppo.lr=3e-4 --set ppo.gamma=0.95 --out runs/fire
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs_jax.gridworld import grid as g
from envs_jax.gridworld.base import random_heading
from envs_jax.gridworld.search_rescue import SearchRescue

#: (x, y) of the agent for start heading 0..3 (the heading is kept: east, south, west, north)
START_CELLS = ((6, 3), (7, 2), (8, 3), (7, 3))

__all__ = ["FireStart", "START_CELLS"]


class FireStart(SearchRescue):
    """SearchRescue whose start (and every auto-reset) is node q4's world; see the module docstring."""

    def initial_state(self, key: jax.Array, heading: jax.Array | None = None) -> g.GridState:
        """q4's world; the start heading picks one of ``START_CELLS``."""
        h = random_heading(key) if heading is None else jnp.asarray(heading, jnp.int32)
        state = super().initial_state(key, heading=h)
        grid = state.grid
        for x, y in (self.key_pos, self.extinguisher_pos, *self.survivor_pos):
            grid = grid.at[y, x].set(jnp.int8(g.EMPTY))
        x, y = self.door_pos
        grid = grid.at[y, x].set(jnp.int8(g.DOOR_OPEN))
        pos = jnp.asarray(START_CELLS, jnp.int32)[h]
        return state.replace(agent_pos=pos, carrying=jnp.int32(g.EXTINGUISHER), grid=grid)
