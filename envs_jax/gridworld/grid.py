"""Grid mechanics shared by every gridworld map, written once (MiniGrid semantics, branch-free JAX).

The world is a small int8 array of tile codes ``grid[y, x]`` plus the agent's position, heading and
carried object. Objects on the floor (keys, extinguisher, survivors, fire) are tiles, and a door's state
is its tile code, so one step only rewrites the single cell in front of the agent: every action is a
``jnp.where`` over the same few scalars, which ``vmap`` turns into cheap selects (no Python per step).

Semantics (MiniGrid's, ``minigrid.minigrid_env.MiniGridEnv.step``):

* 0 left / 1 right: turn 90 degrees; headings 0 east, 1 south, 2 west, 3 north.
* 2 forward: move unless the cell in front blocks; empty floor, open doors, goal and lava can be entered
  (entering lava ends the episode, reward 0); walls, closed or locked doors, and objects block.
* 3 pickup: take the pickable object in front (key 1, key 2, extinguisher) if the hands are empty; one
  object at a time, so a key must be dropped before another is picked up.
* 4 drop: put the carried object onto the empty floor cell in front.
* 5 toggle: open a closed door, close an open one; a locked door unlocks and opens only while a key is
  carried (either key opens it, as in the reference run). ``consume_key=True`` makes the key vanish when
  it unlocks a door (Search-and-Rescue uses this, so the hands are free afterwards).
* 6 extinguish (optional action set): the fire in front disappears if the extinguisher is carried.
* 7 rescue (optional action set): the survivor in front is rescued (the tile disappears) if the hands are
  empty: helping a survivor out needs both hands.

The agent's own cell keeps its tile (goal or lava stay visible under the agent); the agent never stands on
a blocking tile, and maps have wall borders, so the cell in front is always inside the grid.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment

# Tile codes (int8), shared by all maps; a carried object is stored by its tile code (0 = nothing).
EMPTY, WALL, LAVA, GOAL = 0, 1, 2, 3
DOOR_LOCKED, DOOR_CLOSED, DOOR_OPEN = 4, 5, 6
KEY1, KEY2, EXTINGUISHER, FIRE, SURVIVOR = 7, 8, 9, 10, 11
NUM_TILES = 12
TILE_NAMES = (
    "empty", "wall", "lava", "goal", "door_locked", "door_closed", "door_open",
    "key1", "key2", "extinguisher", "fire", "survivor",
)

# Actions.
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, EXTINGUISH, RESCUE = range(8)
ACTION_NAMES = ("left", "right", "forward", "pickup", "drop", "toggle", "extinguish", "rescue")

#: (dx, dy) per heading: 0 east, 1 south, 2 west, 3 north (MiniGrid's DIR_TO_VEC).
DIR_VEC = jnp.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=jnp.int32)

_WALKABLE = jnp.zeros(NUM_TILES, bool).at[jnp.array([EMPTY, LAVA, GOAL, DOOR_OPEN])].set(True)
_PICKABLE = jnp.zeros(NUM_TILES, bool).at[jnp.array([KEY1, KEY2, EXTINGUISHER])].set(True)


@struct.dataclass
class GridState(environment.EnvState):
    """One gridworld state; ``agent_pos`` is (x, y) with x the column, ``grid`` is indexed [y, x]."""

    agent_pos: jax.Array  # int32[2]
    agent_dir: jax.Array  # int32, 0 east, 1 south, 2 west, 3 north
    carrying: jax.Array  # int32 tile code of the carried object, 0 = nothing
    grid: jax.Array  # int8[H, W] tile codes
    terminated: jax.Array  # bool: goal reached / lava entered / whole task done in this state


def parse_map(rows: tuple[str, ...], legend: dict[str, int]) -> tuple:
    """Text map -> (int8 grid [H, W], {char: [(x, y), ...]}); chars not in ``legend`` are floor."""
    import numpy as np

    h, w = len(rows), len(rows[0])
    if any(len(r) != w for r in rows):
        raise ValueError(f"map rows must all have width {w}")
    grid = np.zeros((h, w), np.int8)
    where: dict[str, list[tuple[int, int]]] = {}
    for y, row in enumerate(rows):
        for x, ch in enumerate(row):
            grid[y, x] = legend.get(ch, EMPTY)
            where.setdefault(ch, []).append((x, y))
    return grid, where


def front_pos(state: GridState) -> jax.Array:
    """(x, y) of the cell the agent faces."""
    return state.agent_pos + DIR_VEC[state.agent_dir]


def apply_action(state: GridState, action: jax.Array, *, consume_key: bool = False) -> GridState:
    """One MiniGrid transition of the grid, agent and inventory (no time, reward or termination)."""
    action = jnp.asarray(action, jnp.int32)
    fpos = front_pos(state)
    fx, fy = fpos[0], fpos[1]
    tile = state.grid[fy, fx].astype(jnp.int32)
    carrying = state.carrying
    empty_hands = carrying == EMPTY
    has_key = (carrying == KEY1) | (carrying == KEY2)

    # Heading.
    turn = jnp.where(action == LEFT, 3, jnp.where(action == RIGHT, 1, 0))
    new_dir = (state.agent_dir + turn) % 4

    # Position.
    move = (action == FORWARD) & _WALKABLE[tile]
    new_pos = jnp.where(move, fpos, state.agent_pos)

    # The cell in front and the inventory.
    pick = (action == PICKUP) & _PICKABLE[tile] & empty_hands
    drop = (action == DROP) & (tile == EMPTY) & ~empty_hands
    unlock = (action == TOGGLE) & (tile == DOOR_LOCKED) & has_key
    open_ = (action == TOGGLE) & (tile == DOOR_CLOSED)
    close = (action == TOGGLE) & (tile == DOOR_OPEN)
    douse = (action == EXTINGUISH) & (tile == FIRE) & (carrying == EXTINGUISHER)
    rescue = (action == RESCUE) & (tile == SURVIVOR) & empty_hands

    new_tile = jnp.where(pick | douse | rescue, EMPTY, tile)
    new_tile = jnp.where(drop, carrying, new_tile)
    new_tile = jnp.where(unlock | open_, DOOR_OPEN, new_tile)
    new_tile = jnp.where(close, DOOR_CLOSED, new_tile)
    new_carrying = jnp.where(pick, tile, jnp.where(drop, EMPTY, carrying))
    if consume_key:
        new_carrying = jnp.where(unlock, EMPTY, new_carrying)

    grid = state.grid.at[fy, fx].set(new_tile.astype(state.grid.dtype))
    return state.replace(agent_pos=new_pos, agent_dir=new_dir, carrying=new_carrying, grid=grid)


def tile_at(state: GridState, pos: jax.Array) -> jax.Array:
    """Tile code (int32) at (x, y)."""
    return state.grid[pos[1], pos[0]].astype(jnp.int32)


def success_reward(time: jax.Array, max_steps: int) -> jax.Array:
    """MiniGrid's reward on success, 1 - 0.9 t / T (t = steps taken including this one)."""
    return 1.0 - 0.9 * (time.astype(jnp.float32) / max_steps)


# --------------------------------------------------------------------------------------------- obs
# MiniGrid's (object, colour, state) per tile code. Colours: red 0, green 1, blue 2, purple 3, yellow 4,
# grey 5. MiniGrid has no fire / extinguisher / survivor objects: they reuse box and ball.
MINIGRID_ENCODING = jnp.array(
    [
        [1, 0, 0],  # empty
        [2, 5, 0],  # wall, grey
        [9, 0, 0],  # lava, red
        [8, 1, 0],  # goal, green
        [4, 4, 2],  # door, yellow, locked
        [4, 4, 1],  # door, yellow, closed
        [4, 4, 0],  # door, yellow, open
        [5, 2, 0],  # key 1 ("easy"), blue
        [5, 4, 0],  # key 2 ("hard"), yellow
        [6, 2, 0],  # extinguisher = ball, blue
        [7, 0, 0],  # fire = box, red
        [6, 3, 0],  # survivor = ball, purple
    ],
    dtype=jnp.uint8,
)
MINIGRID_AGENT = 10  # object index of the agent; colour red (0), state = heading


def obs_minigrid(state: GridState) -> jax.Array:
    """MiniGrid's fully observable encoding, uint8 [H, W, 3] indexed [y, x] (MiniGrid's own is [x, y])."""
    enc = MINIGRID_ENCODING[state.grid.astype(jnp.int32)]
    x, y = state.agent_pos[0], state.agent_pos[1]
    agent = jnp.stack([jnp.uint8(MINIGRID_AGENT), jnp.uint8(0), state.agent_dir.astype(jnp.uint8)])
    return enc.at[y, x].set(agent)


def obs_onehot(state: GridState, tiles: tuple[int, ...], carried: tuple[int, ...]) -> jax.Array:
    """uint8 [H, W, len(tiles) + 5 + len(carried)]: tile one-hots, agent, 4 headings, carried planes.

    One int8 comparison of the grid against a per-channel code vector (wide SIMD on CPU, fused by XLA),
    OR-ed with the carried-item flags, then the agent's 5 channels are written into its single cell.
    This is ~2x faster on CPU than building a per-cell bit pattern and several times faster than
    concatenating separately built planes.
    """
    nt, n_ch = len(tiles), len(tiles) + 5 + len(carried)
    # Materialise the state first: else XLA fuses the step's grid update into every output channel.
    state = jax.lax.optimization_barrier(state)
    codes = jnp.array(list(tiles) + [-1] * (n_ch - nt), state.grid.dtype)
    carry_flags = jnp.zeros(n_ch, bool)
    for i, c in enumerate(carried):
        carry_flags = carry_flags.at[nt + 5 + i].set(state.carrying == c)
    obs = ((state.grid[..., None] == codes) | carry_flags).astype(jnp.uint8)
    x, y = state.agent_pos[0], state.agent_pos[1]
    agent = ((jnp.arange(5) == 0) | (jnp.arange(5) == state.agent_dir + 1)).astype(jnp.uint8)
    here = jax.lax.dynamic_slice(obs, (y, x, 0), (1, 1, n_ch))
    here = here.at[0, 0, nt : nt + 5].set(agent)
    return jax.lax.dynamic_update_slice(obs, here, (y, x, 0))


def onehot_channel_names(tiles: tuple[int, ...], carried: tuple[int, ...]) -> tuple[str, ...]:
    """Names of the one-hot channels, in order (for docs and tests)."""
    heads = ("agent", "heading_east", "heading_south", "heading_west", "heading_north")
    return (
        tuple(TILE_NAMES[t] for t in tiles) + heads + tuple(f"carrying_{TILE_NAMES[c]}" for c in carried)
    )
