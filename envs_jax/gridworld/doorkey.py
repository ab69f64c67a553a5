"""The paper's Door-Key gridworld (lsts_facts.md section 3): 10 x 10, two keys, a locked door, lava.

::

       x=0123456789
    y=0  ##########     # wall   L lava   D locked yellow door (3,1)   G goal (7,1)
    y=1  #H.D...G.#     H Key2 ("hard" key) at (1,1): near lava, short way to the door
    y=2  #..#.....#     E Key1 ("easy" key) at (7,7): near the start, long way to the door
    y=3  #.########     A agent start (1,7), random heading
    y=4  #........#
    y=5  #.LLLLLLL#     the only way up is column x=1 past the lava and through the gap (1,3)
    y=6  #........#
    y=7  #A.....E.#
    y=8  #........#
    y=9  ##########

Actions 0 left, 1 right, 2 forward, 3 pickup, 4 drop, 5 toggle (mechanics: :mod:`.grid`). Reward
1 - 0.9 t / T on reaching the goal, 0 otherwise; the episode terminates on the goal or in lava, and is
truncated after T = ``max_steps_in_episode`` steps (default 500, the full-task budget). Reaching the goal
implies the whole spec (a key, then the door, then the goal), so this raw reward is the full-task variant.

Propositions (state predicates, in ``labels`` order): Key1 / Key2 = carrying that key, Door = the door
is open, Goal = the agent stands on the goal, Lava = the agent stands in lava.
Spec: ``(Key1 | Key2) ; Door ; Goal ensuring !Lava``; DAG q0 -Key1-> q1, q0 -Key2-> q2, q1 -Door-> q3,
q2 -Door-> q3, q3 -Goal-> q4.

Observations (``obs_mode``):

* ``"onehot"`` (default), uint8 [10, 10, 16]: channels 0 wall, 1 floor, 2 lava, 3 goal, 4 door locked,
  5 door closed, 6 door open, 7 key1, 8 key2, 9 agent, 10-13 agent heading east/south/west/north (at the
  agent's cell), 14 carrying key1, 15 carrying key2 (whole planes). Unlike the reference run's raw
  MiniGrid integers, the carried key is visible.
* ``"minigrid"``, uint8 [10, 10, 3] indexed [y, x]: MiniGrid's (object, colour, state) encoding; key 1
  is blue, key 2 and the door yellow, agent cell (10, 0, heading).

``key_colours`` (``minigrid`` only): ``"distinct"`` (default) as above; ``"same"`` makes key 1 yellow too,
as in the reference run: both keys encode identically, and since the encoding has no carried-item field,
neither the carried key nor which key was taken is visible except by its absence from the floor.

Hand-built edge starts (``reset_to_props``, the reference run's start mode). They reproduce the
shortest-solution lengths of lsts_facts.md section 3 (verified by BFS in tests/test_gridworld.py):

* {} -> the normal start (1, 7): Key2 6-8 and Key1 6-8 actions over the 4 headings.
* {Key2} -> on Key2's cell (1, 1) carrying Key2 (Key1 still on the floor): Key2 -> Door 2-4.
* {Key1} -> on Key1's cell (7, 7) carrying Key1; Key2 stays at (1, 1) and blocks that cell, so the way
  to the door goes (1, 2) -> (2, 2) -> (2, 1): Key1 -> Door 18-20 (16-18 if Key2 were gone).
* {Key?, Door} -> door open, agent at (4, 1), the cell just past the door, carrying that key:
  Door -> Goal 3-5 (from the door cell itself it would be 4-6).
* {.., Goal} -> on the goal. Headings are uniform at random in every case.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from envs_jax.gridworld import grid as g
from envs_jax.gridworld.base import EnvParams, GridEnv, as_seen

__all__ = ["DoorKey", "EnvParams"]

MAP = (
    "##########",
    "#H.D...G.#",
    "#..#.....#",
    "#.########",
    "#........#",
    "#.LLLLLLL#",
    "#........#",
    "#A.....E.#",
    "#........#",
    "##########",
)
LEGEND = {"#": g.WALL, "L": g.LAVA, "D": g.DOOR_LOCKED, "G": g.GOAL, "H": g.KEY2, "E": g.KEY1}
KEY_COLOURS = ("distinct", "same")

#: Where a Door start places the agent: just past the door, inside the goal room.
DOOR_START = (4, 1)


class DoorKey(GridEnv):
    """The LSTS Door-Key map as a gymnax environment with labels and hand-built edge starts."""

    MAP = MAP
    LEGEND = LEGEND
    OBS_TILES = (g.WALL, g.EMPTY, g.LAVA, g.GOAL, g.DOOR_LOCKED, g.DOOR_CLOSED, g.DOOR_OPEN, g.KEY1, g.KEY2)
    OBS_CARRIED = (g.KEY1, g.KEY2)
    NUM_ACTIONS = 6

    propositions = ("Key1", "Key2", "Door", "Goal", "Lava")
    default_spec = "(Key1 | Key2) ; Door ; Goal ensuring !Lava"

    def __init__(self, obs_mode: str = "onehot", max_steps_in_episode: int = 500, obs_impl: str = "auto",
                 key_colours: str = "distinct"):
        super().__init__(obs_mode=obs_mode, max_steps_in_episode=max_steps_in_episode, obs_impl=obs_impl)
        if key_colours not in KEY_COLOURS:
            raise ValueError(f"key_colours={key_colours!r} is not supported; allowed: {', '.join(KEY_COLOURS)}")
        if key_colours == "same" and obs_mode != "minigrid":
            raise ValueError("key_colours='same' only changes the minigrid observation; set obs_mode=minigrid "
                             "(the onehot observation has a channel per key)")
        self.key_colours = key_colours
        if key_colours == "same":  # key 1 encodes as key 2: (key, yellow, 0)
            self.minigrid_encoding = g.MINIGRID_ENCODING.at[g.KEY1].set(g.MINIGRID_ENCODING[g.KEY2])
        self.key1_pos = self.cells("E")[0]
        self.key2_pos = self.cells("H")[0]
        self.door_pos = self.cells("D")[0]
        self.goal_pos = self.cells("G")[0]

    @property
    def name(self) -> str:
        """Registry id of the env."""
        return "DoorKey-LSTS-v0"

    def labels(self, state: g.GridState, params: Any = None) -> jax.Array:
        """bool[5]: Key1, Key2 (carried), Door (open), Goal (standing on it), Lava (standing in it)."""
        here = g.tile_at(state, state.agent_pos)
        door = state.grid[self.door_pos[1], self.door_pos[0]] == g.DOOR_OPEN
        return jnp.stack(
            [state.carrying == g.KEY1, state.carrying == g.KEY2, door, here == g.GOAL, here == g.LAVA]
        )

    def _outcome(self, state: g.GridState) -> tuple[jax.Array, jax.Array]:
        here = g.tile_at(state, state.agent_pos)
        goal = here == g.GOAL
        return goal | (here == g.LAVA), goal

    def reset_to_props(
        self, key: jax.Array, params: EnvParams, seen: jax.Array
    ) -> tuple[jax.Array, g.GridState]:
        """Hand-built start of the DAG node reached after ``seen`` (see the module docstring)."""
        seen = as_seen(seen, len(self.propositions))
        k1, k2, door, goal = seen[0], seen[1], seen[2], seen[3]
        state = self.initial_state(key)
        carrying = self._pick([(k2, g.KEY2), (k1, g.KEY1)], g.EMPTY).astype(jnp.int32)
        grid = state.grid
        for held, (x, y) in ((carrying == g.KEY1, self.key1_pos), (carrying == g.KEY2, self.key2_pos)):
            grid = grid.at[y, x].set(jnp.where(held, jnp.int8(g.EMPTY), grid[y, x]))
        dx, dy = self.door_pos
        grid = grid.at[dy, dx].set(jnp.where(door, jnp.int8(g.DOOR_OPEN), grid[dy, dx]))
        pos = self._pick(
            [(goal, self.goal_pos), (door, DOOR_START), (k2, self.key2_pos), (k1, self.key1_pos)],
            self.start_pos,
        ).astype(jnp.int32)
        state = state.replace(agent_pos=pos, carrying=carrying, grid=grid)
        return self.get_obs(state), state
