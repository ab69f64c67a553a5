"""Search-and-Rescue (paper appendix F; layout ours, the paper publishes none): 14 x 14, same mechanics.

Default layout ``"compact"``::

       x=0123456789ABCD        (A = 10, B = 11, C = 12, D = 13)
    y=0  ##############     K key (2,2)          D locked door (5,2)     E extinguisher (7,3)
    y=1  #....#.......#     S survivors (6,4), (6,5) in the 1-wide corridor x = 6
    y=2  #.K..D.......#     F fire (6,6) in that corridor, just below the survivors
    y=3  #....#.E.....#     L lava along the detour
    y=4  #....#S#####.#     A agent start (1,6), random heading
    y=5  #....#S#####.#
    y=6  #A...#F#####.#     The hub (y 1..3, x 6..12) is entered through the door. From the hub two
    y=7  #....#.#####.#     ways lead to the fire: the short corridor x = 6, blocked by the survivors,
    y=8  ######.#####.#     and a long lava-lined detour down x = 12, through the snake and up x = 6.
    y=9  ######.#.....#
    y=10 ######.#.LLLL#
    y=11 ######.#.....#
    y=12 ######.......#
    y=13 ##############

``layout="long"`` is the first layout: extinguisher at (11,2), survivors at (6,5), (6,6), fire at (6,10),
lava at (2,4), (3,4) between the start and the key. Its good order has long edges (Rescued ->
Extinguisher 9-11 actions, Extinguisher -> Fire 14-16), whose random-policy success within a 100-step
edge episode is 1.25 % and 0.00 %; the quick preset's PPO never learned them, so LSTS never reached the
accepting node. In ``compact`` the good order's edges are short and the bad order's Fire edge stays long.
The start room has no lava: with lava beside the key (as in ``long``) a random walk dies in it on 31 % of
the Key and 36 % of the Door edge episodes, and a low-entropy policy learned to stand still instead.

Actions: Door-Key's 0 left, 1 right, 2 forward, 3 pickup, 4 drop, 5 toggle, plus 6 extinguish (the fire
in front disappears, only while carrying the extinguisher) and 7 rescue (the survivor in front is
rescued, only with empty hands: helping someone out needs both hands). Survivors and fire block movement.

One object can be carried. The key is consumed when it unlocks the door (``CONSUME_KEY``), so the hands
are free after the door; the extinguisher must be put down (``drop``) before a survivor can be rescued.
This is what makes the orders differ: the survivors stand on the extinguisher -> fire path.

* Good order, rescue first: Door -> Rescued, Rescued -> Extinguisher, then the corridor is free:
  Extinguisher -> Fire.
* Bad order, extinguisher first: Door -> Extinguisher, then Extinguisher -> Fire must either juggle (drop
  the extinguisher, rescue both survivors, pick it up again) or take the lava-lined detour; Fire -> Rescued
  then drops the extinguisher and walks back up the corridor.

Shortest solutions (actions over the 4 start headings from the hand-built starts, BFS over the jitted step
in tests/test_gridworld.py) and the uniformly random policy's success within a 100-step edge episode
under the reach-avoid edge semantics (``python bench/sr_explore.py --episodes 16384 --horizons 100
[--layout long]``):

=========================== ===================== =====================
edge                        compact               long
=========================== ===================== =====================
S0 -> Key                   6-7, 10.0 %           6-8, 4.6 %
Key -> Door                 3-5, 3.5 %            3-5, 3.6 %
Door -> Rescued             4-6, 8.3 %            5-7, 7.2 %
Rescued -> Extinguisher     3-5, 27.9 %           9-11, 1.25 %
Extinguisher -> Fire (good) 5-7, 2.7 %            14-16, 0.00 %
Door -> Extinguisher        3-4, 33.2 %           5-7, 6.9 %
Extinguisher -> Fire (bad)  17-19, 0.00 %         24-26, 0.00 %
Fire -> Rescued             6-8, 12.2 %           9-11, 2.4 %
=========================== ===================== =====================

Propositions (state predicates, ``labels`` order): Key = carrying the key,
Door = the door is open, Extinguisher = carrying the extinguisher, Fire = the fire is out, Rescued = no
survivor is left, Lava = the agent is in lava. The raw reward (full-task variant) is 1 - 0.9 t / T when
the fire is out and every survivor is rescued (the episode then terminates), 0 otherwise; lava
terminates with 0.

Spec (an explicit choice between the two orders)::

    Key ; Door ; ((Rescued ; Extinguisher ; Fire) | (Extinguisher ; Fire ; Rescued)) ensuring !Lava

DAG (minimised position automaton): q0 -Key-> q1 -Door-> q2; good branch q2 -Rescued-> q3 -Extinguisher->
q4 -Fire-> q7; bad branch q2 -Extinguisher-> q5 -Fire-> q6 -Rescued-> q7; accepting {q7} (the two orders'
end nodes merge; edge ids e0..e7 are in this order).

Observations: ``"onehot"`` (default) uint8 [14, 14, 17]: 0 wall, 1 floor, 2 lava, 3 door locked, 4 door
closed, 5 door open, 6 key, 7 extinguisher, 8 fire, 9 survivor, 10 agent, 11-14 heading east/south/
west/north, 15 carrying key, 16 carrying extinguisher. ``"minigrid"`` as in :mod:`.doorkey` (extinguisher
= blue ball, fire = red box, survivor = purple ball: MiniGrid has no such objects).

Hand-built starts (``reset_to_props``): seen props put the world in the state after them (key carried and
removed from the floor; door open and key consumed; survivors rescued; extinguisher carried; fire out),
and the agent where the last of them happened, by priority Fire (on the fire's cell) > Extinguisher (on
its cell) > Rescued (on the first survivor's cell) > Door (just past the door, (6, 2)) > Key (on its
cell) > start; the heading is random.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from envs_jax.gridworld import grid as g
from envs_jax.gridworld.base import EnvParams, GridEnv, as_seen

__all__ = ["SearchRescue", "EnvParams"]

#: The default layout: the good order's edges are short (random-policy success per 100-step edge episode
#: 2.7-28 %, like Door-Key's learnable edges), the bad order's Fire edge long (survivors in the way, 0.00 %),
#: and no lava in the start room (the Key and Door edges' random walks never die).
COMPACT = (
    "##############",
    "#....#.......#",
    "#.K..D.......#",
    "#....#.E.....#",
    "#....#S#####.#",
    "#....#S#####.#",
    "#A...#F#####.#",
    "#....#.#####.#",
    "######.#####.#",
    "######.#.....#",
    "######.#.LLLL#",
    "######.#.....#",
    "######.......#",
    "##############",
)
#: The first layout ("long"): the good order's Rescued -> Extinguisher (9-11 actions) and Extinguisher ->
#: Fire (14-16) edges have random-policy success 1.25 % and 0.00 % per 100-step episode, too rare for the
#: quick preset's PPO: no seed of LSTS learned them.
LONG = (
    "##############",
    "#....#.......#",
    "#.K..D.....E.#",
    "#....#.......#",
    "#.LL.#.#####.#",
    "#....#S#####.#",
    "#A...#S#####.#",
    "#....#.#####.#",
    "######.#####.#",
    "######.#.....#",
    "######F#.LLLL#",
    "######.#.....#",
    "######.......#",
    "##############",
)
LAYOUTS = {"compact": COMPACT, "long": LONG}
MAP = COMPACT
LEGEND = {
    "#": g.WALL, "L": g.LAVA, "D": g.DOOR_LOCKED, "K": g.KEY1,
    "E": g.EXTINGUISHER, "F": g.FIRE, "S": g.SURVIVOR,
}

#: Where a Door start places the agent: just past the door, in the hub.
DOOR_START = (6, 2)


class SearchRescue(GridEnv):
    """Search-and-Rescue as a gymnax environment with labels and hand-built edge starts."""

    MAP = MAP
    LEGEND = LEGEND
    OBS_TILES = (
        g.WALL, g.EMPTY, g.LAVA, g.DOOR_LOCKED, g.DOOR_CLOSED, g.DOOR_OPEN,
        g.KEY1, g.EXTINGUISHER, g.FIRE, g.SURVIVOR,
    )
    OBS_CARRIED = (g.KEY1, g.EXTINGUISHER)
    NUM_ACTIONS = 8
    CONSUME_KEY = True

    propositions = ("Key", "Door", "Extinguisher", "Fire", "Rescued", "Lava")
    default_spec = (
        "Key ; Door ; ((Rescued ; Extinguisher ; Fire) | (Extinguisher ; Fire ; Rescued)) ensuring !Lava"
    )

    def __init__(self, obs_mode: str = "onehot", max_steps_in_episode: int = 500, obs_impl: str = "auto",
                 layout: str = "compact"):
        if layout not in LAYOUTS:
            raise ValueError(f"layout={layout!r} is not supported; allowed: {', '.join(LAYOUTS)}")
        self.layout = layout
        self.MAP = LAYOUTS[layout]
        super().__init__(obs_mode=obs_mode, max_steps_in_episode=max_steps_in_episode, obs_impl=obs_impl)
        self.key_pos = self.cells("K")[0]
        self.door_pos = self.cells("D")[0]
        self.extinguisher_pos = self.cells("E")[0]
        self.fire_pos = self.cells("F")[0]
        self.survivor_pos = tuple(self.cells("S"))

    @property
    def name(self) -> str:
        """Registry id of the env."""
        return "SearchRescue-LSTS-v0"

    def _fire_out(self, state: g.GridState) -> jax.Array:
        # Fire and survivors are fixed objects (nothing moves or creates them; extinguish / rescue only
        # clear their cells), so "none left" reads their map cells instead of counting the whole grid.
        return state.grid[self.fire_pos[1], self.fire_pos[0]] != g.FIRE

    def _rescued(self, state: g.GridState) -> jax.Array:
        left = [state.grid[y, x] == g.SURVIVOR for x, y in self.survivor_pos]
        return ~jnp.any(jnp.stack(left))

    def labels(self, state: g.GridState, params: Any = None) -> jax.Array:
        """bool[6]: Key, Door, Extinguisher, Fire (out), Rescued (all), Lava."""
        door = state.grid[self.door_pos[1], self.door_pos[0]] == g.DOOR_OPEN
        return jnp.stack(
            [
                state.carrying == g.KEY1,
                door,
                state.carrying == g.EXTINGUISHER,
                self._fire_out(state),
                self._rescued(state),
                g.tile_at(state, state.agent_pos) == g.LAVA,
            ]
        )

    def _outcome(self, state: g.GridState) -> tuple[jax.Array, jax.Array]:
        done = self._fire_out(state) & self._rescued(state)
        lava = g.tile_at(state, state.agent_pos) == g.LAVA
        return done | lava, done & ~lava

    def reset_to_props(
        self, key: jax.Array, params: EnvParams, seen: jax.Array
    ) -> tuple[jax.Array, g.GridState]:
        """Hand-built start of the DAG node reached after ``seen`` (see the module docstring)."""
        seen = as_seen(seen, len(self.propositions))
        k, door, ext, fire, rescued = seen[0], seen[1], seen[2], seen[3], seen[4]
        state = self.initial_state(key)
        grid = state.grid

        def clear(grid, cond, pos, tile=g.EMPTY):
            x, y = pos
            return grid.at[y, x].set(jnp.where(cond, jnp.int8(tile), grid[y, x]))

        grid = clear(grid, k | door, self.key_pos)  # carried, or consumed by the door
        grid = clear(grid, door, self.door_pos, g.DOOR_OPEN)
        grid = clear(grid, ext, self.extinguisher_pos)
        grid = clear(grid, fire, self.fire_pos)
        for pos in self.survivor_pos:
            grid = clear(grid, rescued, pos)
        carrying = self._pick([(ext, g.EXTINGUISHER), (k & ~door, g.KEY1)], g.EMPTY).astype(jnp.int32)
        pos = self._pick(
            [
                (fire, self.fire_pos),
                (ext, self.extinguisher_pos),
                (rescued, self.survivor_pos[0]),
                (door, DOOR_START),
                (k, self.key_pos),
            ],
            self.start_pos,
        ).astype(jnp.int32)
        state = state.replace(agent_pos=pos, carrying=carrying, grid=grid)
        return self.get_obs(state), state
