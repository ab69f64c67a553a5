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
import numpy as np
from flax import struct

from envs_jax.gymnax_api import environment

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

# Tiles the agent can enter / pick up, as bit masks over tile codes: ``(mask >> tile) & 1`` is a shift,
# where a table lookup would be a gather per env under vmap.
_WALKABLE_BITS = (1 << EMPTY) | (1 << LAVA) | (1 << GOAL) | (1 << DOOR_OPEN)
_PICKABLE_BITS = (1 << KEY1) | (1 << KEY2) | (1 << EXTINGUISHER)


def _in_set(bits: int, tile: jax.Array) -> jax.Array:
    """tile (int32, 0 <= tile < NUM_TILES) is in the set given as a bit mask."""
    return ((jnp.int32(bits) >> tile) & 1) == 1


def _dir_vec(direction: jax.Array) -> jax.Array:
    """DIR_VEC[direction] without a table lookup: (dx, dy) = (1, 0), (0, 1), (-1, 0), (0, -1)."""
    d = jnp.asarray(direction, jnp.int32)
    dx = (d == 0).astype(jnp.int32) - (d == 2).astype(jnp.int32)
    dy = (d == 1).astype(jnp.int32) - (d == 3).astype(jnp.int32)
    return jnp.stack([dx, dy])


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
    return state.agent_pos + _dir_vec(state.agent_dir)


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
    move = (action == FORWARD) & _in_set(_WALKABLE_BITS, tile)
    new_pos = jnp.where(move, fpos, state.agent_pos)

    # The cell in front and the inventory.
    pick = (action == PICKUP) & _in_set(_PICKABLE_BITS, tile) & empty_hands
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


def obs_minigrid(state: GridState, encoding: jax.Array = MINIGRID_ENCODING) -> jax.Array:
    """MiniGrid's fully observable encoding, uint8 [H, W, 3] indexed [y, x] (MiniGrid's own is [x, y]).

    ``encoding`` (uint8 [NUM_TILES, 3]) maps tile codes to (object, colour, state); a map may recolour its
    objects (Door-Key's ``key_colours="same"``).
    """
    enc = jnp.asarray(encoding)[state.grid.astype(jnp.int32)]
    x, y = state.agent_pos[0], state.agent_pos[1]
    agent = jnp.stack([jnp.uint8(MINIGRID_AGENT), jnp.uint8(0), state.agent_dir.astype(jnp.uint8)])
    return enc.at[y, x].set(agent)


OBS_IMPLS = ("auto", "words", "compare")


def tile_channel_table(tiles: tuple[int, ...]) -> np.ndarray:
    """int8 [NUM_TILES]: the one-hot channel of each tile code (-1 = the tile has no channel)."""
    table = np.full(NUM_TILES, -1, np.int8)
    for i, t in enumerate(tiles):
        table[t] = i
    return table


def _channel_of(values: jax.Array, table: np.ndarray) -> jax.Array:
    """Channel index (int32, -1 = none) of tile codes: a short ``where`` chain over the codes whose
    channel differs from the code itself (branch-free, vectorises; no table gather)."""
    v = values.astype(jnp.int32)
    out = v
    for t in range(NUM_TILES):
        if table[t] != t:
            out = jnp.where(v == t, jnp.int32(table[t]), out)
    return jnp.where(v >= NUM_TILES, -1, out)


def _carried_channel(carrying: jax.Array, nt: int, carried: tuple[int, ...]) -> jax.Array:
    """Channel (int32) of the carried-item plane that is on, -1 when no listed object is carried."""
    ch = jnp.int32(-1)
    for i, c in enumerate(carried):
        ch = jnp.where(carrying == c, jnp.int32(nt + 5 + i), ch)
    return ch


def obs_onehot(
    state: GridState, tiles: tuple[int, ...], carried: tuple[int, ...], impl: str = "auto"
) -> jax.Array:
    """uint8 [H, W, len(tiles) + 5 + len(carried)]: tile one-hots, agent, 4 headings, carried planes.

    Channel ``i < len(tiles)`` is 1 where the cell holds ``tiles[i]``; then the agent channel and the
    four heading channels (east, south, west, north), which are 1 only at the agent's cell (whose own
    tile channel stays on); then one whole plane per ``carried`` object, all ones while it is carried.

    Every cell is one channel index ``c`` (a ``where`` chain on its tile code) and the carried item one
    more, so the observation is ``(lane == c) | (lane == carried)`` per cell; the agent's single cell is
    written afterwards with ``dynamic_update_slice``. Two equal-valued implementations (``impl``):

    * ``"words"`` (the default, ``"auto"``): the 16 bytes of a cell are built as four uint32 words,
      ``1 << 8 (c % 4)`` in word ``c // 4``, and the result is bitcast to bytes. XLA:CPU vectorises this
      loop over cells (AVX2/AVX-512); the byte-wise compare below compiles to scalar code there, ~3x
      slower. On an H100 it is 2.5x faster too (1.04e9 vs 4.0e8 Door-Key steps/s at 2^18 envs: word
      stores instead of byte stores). Channel counts that are not a multiple of 4 are padded and sliced.
    * ``"compare"``: the direct uint8 compare, one elementwise kernel that writes each byte once.
    """
    if impl not in OBS_IMPLS:
        raise ValueError(f"obs impl {impl!r} is not supported; allowed: {', '.join(OBS_IMPLS)}")
    if impl == "auto":
        impl = "words"
    h, w = state.grid.shape
    nt, n_ch = len(tiles), len(tiles) + 5 + len(carried)
    table = tile_channel_table(tiles)
    cell = _channel_of(state.grid.reshape(h * w, 1), table)  # [H*W, 1]
    carry = _carried_channel(state.carrying, nt, carried)
    x, y = state.agent_pos[0], state.agent_pos[1]
    here = _channel_of(state.grid[y, x], table)
    heading = nt + 1 + state.agent_dir.astype(jnp.int32)
    if impl == "compare":
        lane = jax.lax.broadcasted_iota(jnp.int32, (h * w, n_ch), 1)
        obs = ((lane == cell) | (lane == carry)).astype(jnp.uint8)
        lane1 = lane[:1]
        agent = (lane1 == here) | (lane1 == carry) | (lane1 == nt) | (lane1 == heading)
        obs = jax.lax.dynamic_update_slice(obs, agent.astype(jnp.uint8), (y * w + x, 0))
        return obs.reshape(h, w, n_ch)
    n_words = -(-n_ch // 4)
    word = jax.lax.broadcasted_iota(jnp.uint32, (h * w, n_words), 1)

    def bit(ch: jax.Array, word: jax.Array) -> jax.Array:
        """The uint32 word ``word`` of a one-hot byte vector with a 1 at channel ``ch`` (-1: none)."""
        ch = ch.astype(jnp.uint32)  # -1 -> 0xFFFFFFFF, whose word index matches nothing
        return jnp.where(ch >> 2 == word, jnp.left_shift(jnp.uint32(1), (ch & 3) << 3), jnp.uint32(0))

    words = bit(cell, word) | bit(carry, word)
    word1 = word[:1]
    agent = bit(here, word1) | bit(carry, word1) | bit(jnp.int32(nt), word1) | bit(heading, word1)
    words = jax.lax.dynamic_update_slice(words, agent, (y * w + x, 0))
    obs = jax.lax.bitcast_convert_type(words, jnp.uint8).reshape(h, w, n_words * 4)
    return obs if n_words * 4 == n_ch else obs[..., :n_ch]


def onehot_channel_names(tiles: tuple[int, ...], carried: tuple[int, ...]) -> tuple[str, ...]:
    """Names of the one-hot channels, in order (for docs and tests)."""
    heads = ("agent", "heading_east", "heading_south", "heading_west", "heading_north")
    return (
        tuple(TILE_NAMES[t] for t in tiles) + heads + tuple(f"carrying_{TILE_NAMES[c]}" for c in carried)
    )
