"""RGB rendering of gridworld states (numpy, on the host) and GIF / PNG-strip trajectories.

Works for every map of :mod:`envs_jax.gridworld` because tile codes are global. Colours: wall grey,
lava orange, goal green, locked door solid yellow with a black keyhole, closed door yellow outline with
a handle, open door a thin yellow frame, key 1 blue, key 2 yellow, extinguisher red canister, fire red
flame, survivor purple figure, agent red triangle pointing along its heading with the carried item as a
small square at its centre.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from envs_jax.gridworld import grid as g

_BLACK = (0, 0, 0)
_GRID_LINE = (40, 40, 40)
_COLOURS = {
    g.WALL: (100, 100, 100),
    g.LAVA: (255, 128, 0),
    g.GOAL: (0, 200, 0),
    g.KEY1: (40, 110, 255),
    g.KEY2: (240, 210, 0),
    g.EXTINGUISHER: (220, 20, 20),
    g.FIRE: (255, 40, 0),
    g.SURVIVOR: (170, 60, 220),
}
_DOOR = (240, 210, 0)
_AGENT = (255, 0, 0)


def _uv(ts: int) -> tuple[np.ndarray, np.ndarray]:
    c = (np.arange(ts) + 0.5) / ts
    return np.meshgrid(c, c, indexing="xy")  # u = x (column), v = y (row), both in (0, 1)


@functools.lru_cache(maxsize=8)
def _tiles(ts: int) -> np.ndarray:
    """uint8 [NUM_TILES, ts, ts, 3]: one picture per tile code."""
    u, v = _uv(ts)
    out = np.zeros((g.NUM_TILES, ts, ts, 3), np.uint8)
    edge = (u < 1.0 / ts) | (v < 1.0 / ts)
    out[:, edge] = _GRID_LINE
    for code in (g.WALL, g.LAVA, g.GOAL):
        out[code] = _COLOURS[code]
    frame = (u < 0.1) | (u > 0.9) | (v < 0.1) | (v > 0.9)
    out[g.DOOR_LOCKED] = _DOOR
    out[g.DOOR_LOCKED][(np.abs(u - 0.5) < 0.08) & (np.abs(v - 0.55) < 0.2)] = _BLACK
    out[g.DOOR_CLOSED][frame | ((np.abs(u - 0.75) < 0.07) & (np.abs(v - 0.5) < 0.07))] = _DOOR
    out[g.DOOR_OPEN][(u < 0.08) | (u > 0.92)] = _DOOR
    for code in (g.KEY1, g.KEY2):
        ring = ((u - 0.5) ** 2 + (v - 0.28) ** 2) < 0.17**2
        shaft = (np.abs(u - 0.5) < 0.07) & (v > 0.3) & (v < 0.85)
        teeth = (u > 0.5) & (u < 0.72) & (((v > 0.6) & (v < 0.68)) | ((v > 0.76) & (v < 0.84)))
        out[code][ring | shaft | teeth] = _COLOURS[code]
    canister = (np.abs(u - 0.5) < 0.17) & (v > 0.3) & (v < 0.9)
    nozzle = (np.abs(u - 0.6) < 0.12) & (v > 0.15) & (v < 0.3)
    out[g.EXTINGUISHER][canister | nozzle] = _COLOURS[g.EXTINGUISHER]
    out[g.EXTINGUISHER][(np.abs(u - 0.5) < 0.17) & (np.abs(v - 0.55) < 0.05)] = (255, 255, 255)
    flame = (v > 0.15) & (v < 0.9) & (np.abs(u - 0.5) < 0.4 * (v - 0.15) / 0.75)
    out[g.FIRE][flame] = _COLOURS[g.FIRE]
    out[g.FIRE][flame & (v > 0.55) & (np.abs(u - 0.5) < 0.12)] = (255, 220, 0)
    head = ((u - 0.5) ** 2 + (v - 0.25) ** 2) < 0.14**2
    body = (np.abs(u - 0.5) < 0.2) & (v > 0.42) & (v < 0.9)
    out[g.SURVIVOR][head | body] = _COLOURS[g.SURVIVOR]
    return out


@functools.lru_cache(maxsize=8)
def _agent_masks(ts: int) -> np.ndarray:
    """bool [4, ts, ts]: the agent triangle for headings east, south, west, north."""
    u, v = _uv(ts)
    east = (u > 0.15) & (u < 0.85) & (np.abs(v - 0.5) < 0.4 * (0.85 - u) / 0.7)
    return np.stack([east, east.T, east[:, ::-1], east.T[::-1, :]])


def _unbatch(state: Any) -> Any:
    return jax.tree.map(np.asarray, state)


def render(state: g.GridState, params: Any = None, tile_size: int = 16) -> np.ndarray:
    """uint8 [H * tile_size, W * tile_size, 3] picture of one (unbatched) state."""
    del params  # the picture depends on the state only
    s = _unbatch(state)
    if s.grid.ndim != 2:
        raise ValueError(f"render expects one state (grid [H, W]), got grid shape {s.grid.shape}")
    ts = int(tile_size)
    h, w = s.grid.shape
    img = _tiles(ts)[s.grid.astype(np.int64)]  # [H, W, ts, ts, 3]
    x, y = int(s.agent_pos[0]), int(s.agent_pos[1])
    cell = img[y, x].copy()
    cell[_agent_masks(ts)[int(s.agent_dir)]] = _AGENT
    carried = int(s.carrying)
    if carried != g.EMPTY:
        lo, hi = int(ts * 0.38), max(int(ts * 0.62), int(ts * 0.38) + 2)
        cell[lo:hi, lo:hi] = _COLOURS.get(carried, (255, 255, 255))
    img[y, x] = cell
    return img.transpose(0, 2, 1, 3, 4).reshape(h * ts, w * ts, 3)


def _frames(states_or_frames: Any, tile_size: int) -> list[np.ndarray]:
    if isinstance(states_or_frames, np.ndarray) and states_or_frames.ndim == 4:
        return list(states_or_frames)
    if isinstance(states_or_frames, g.GridState):
        s = _unbatch(states_or_frames)
        if s.grid.ndim == 2:
            return [render(s, tile_size=tile_size)]
        n = s.grid.shape[0]
        return [render(jax.tree.map(lambda a, i=i: a[i], s), tile_size=tile_size) for i in range(n)]
    if isinstance(states_or_frames, Sequence) and len(states_or_frames) > 0:
        return [
            render(f, tile_size=tile_size) if isinstance(f, g.GridState) else np.asarray(f, np.uint8)
            for f in states_or_frames
        ]
    raise ValueError("save_trajectory needs a non-empty list of states or frames, or a stacked GridState")


def save_trajectory(
    states_or_frames: Any, path: str | Path, tile_size: int = 16, fps: float = 4.0
) -> Path:
    """Write a trajectory as an animated GIF (``.gif``) or a horizontal PNG strip (``.png``).

    ``states_or_frames``: a list of states, a stacked ``GridState`` (leading time axis, as ``lax.scan``
    returns it), or RGB frames (list or uint8 [T, H, W, 3]).
    """
    from PIL import Image

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".png"):
        raise ValueError(f"path must end in .gif or .png, got {path.name!r}")
    frames = _frames(states_or_frames, tile_size)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        images = [Image.fromarray(f) for f in frames]
        images[0].save(
            path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
        )
    else:
        gap = np.full((frames[0].shape[0], 2, 3), 255, np.uint8)
        strip = [x for f in frames for x in (f, gap)][:-1]
        Image.fromarray(np.concatenate(strip, axis=1)).save(path)
    return path
