"""Your own labelled gridworld from an ASCII layout, in a few lines, on the shared grid mechanics.

::

    from envs_jax.gridworld import from_ascii, carrying, is_open, none_left, standing_on

    env = from_ascii(
        '''
        #######
        #A.D.G#
        #K.#..#
        #######
        ''',
        legend={"K": "key1", "D": "door_locked", "G": "goal"},
        propositions={"Key": carrying("key1"), "Door": is_open("D"), "Goal": standing_on("goal")},
        spec="Key ; Door ; Goal",
        success="Goal",
    )

Layout: one row per line (common indentation and blank lines are stripped), ``A`` = the agent's start
(random heading), characters not in ``legend`` are floor. Legend values are tile names of
:data:`envs_jax.gridworld.grid.TILE_NAMES` (``"wall"``, ``"lava"``, ``"goal"``, ``"door_locked"``,
``"door_closed"``, ``"key1"``, ``"key2"``, ``"extinguisher"``, ``"fire"``, ``"survivor"``) or their integer
codes; ``#`` is a wall unless the legend says otherwise. Propositions are state predicates, in the order
given: :func:`carrying`, :func:`standing_on`, :func:`none_left` (no such tile is left on the map) and
:func:`is_open` (the door drawn with that character is open). The episode terminates with the success
reward 1 - 0.9 t / T when the ``success`` proposition holds (the full-task variant; LSTS itself only uses
the labels), and with reward 0 in lava. The actions are Door-Key's six, plus extinguish and rescue when
the map has fire or survivors. Edge episodes start by roll-in from the start state (``task.start =
"rollin"``, the paper's); hand-built node starts (``reset``) need a subclass with ``reset_to_props``.
"""

from __future__ import annotations

import re
import textwrap
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from envs_jax.gridworld import grid as g
from envs_jax.gridworld.base import GridEnv

__all__ = ["AsciiGridEnv", "Predicate", "carrying", "from_ascii", "is_open", "none_left", "standing_on"]

_PICKABLE = (g.KEY1, g.KEY2, g.EXTINGUISHER)
_DOORS = (g.DOOR_LOCKED, g.DOOR_CLOSED, g.DOOR_OPEN)


def _tile(name: str | int) -> int:
    if isinstance(name, int) and not isinstance(name, bool):
        if not 0 <= name < g.NUM_TILES:
            raise ValueError(f"tile code {name} out of range 0..{g.NUM_TILES - 1}")
        return name
    if name not in g.TILE_NAMES:
        raise ValueError(f"unknown tile {name!r}; allowed: {', '.join(g.TILE_NAMES)}")
    return g.TILE_NAMES.index(name)


@dataclass(frozen=True)
class Predicate:
    """A named state predicate; ``bind(env)`` resolves map positions and returns ``f(state) -> bool``."""

    description: str
    make: Callable[[AsciiGridEnv], Callable[[g.GridState], jax.Array]]

    def bind(self, env: AsciiGridEnv) -> Callable[[g.GridState], jax.Array]:
        """The jittable ``f(state) -> bool`` of this predicate on ``env``'s map."""
        return self.make(env)

    def __repr__(self) -> str:
        return self.description


def carrying(tile: str | int) -> Predicate:
    """The agent carries an object of this tile (``"key1"``, ``"key2"``, ``"extinguisher"``)."""
    code = _tile(tile)
    if code not in _PICKABLE:
        raise ValueError(f"carrying({tile!r}): only {', '.join(g.TILE_NAMES[c] for c in _PICKABLE)} can be carried")
    return Predicate(f"carrying({tile!r})", lambda env: lambda s: s.carrying == code)


def standing_on(tile: str | int) -> Predicate:
    """The agent stands on a cell of this tile (``"goal"``, ``"lava"``, or plain ``"empty"`` floor)."""
    code = _tile(tile)
    return Predicate(f"standing_on({tile!r})", lambda env: lambda s: g.tile_at(s, s.agent_pos) == code)


def none_left(tile: str | int) -> Predicate:
    """No cell of this tile is left on the map (every fire put out, every survivor rescued, ...)."""
    code = _tile(tile)
    return Predicate(f"none_left({tile!r})", lambda env: lambda s: jnp.sum(s.grid == code) == 0)


def is_open(char: str) -> Predicate:
    """The door drawn with ``char`` in the layout is open (every such door, if there are several)."""

    def make(env: AsciiGridEnv):
        cells = env.cells(char)
        if not cells or env.legend_codes.get(char) not in _DOORS:
            raise ValueError(f"is_open({char!r}): the layout has no door drawn with {char!r}")
        xs = jnp.array([c[0] for c in cells])
        ys = jnp.array([c[1] for c in cells])
        return lambda s: jnp.all(s.grid[ys, xs] == g.DOOR_OPEN)

    return Predicate(f"is_open({char!r})", make)


class AsciiGridEnv(GridEnv):
    """A gridworld built by :func:`from_ascii` (a gymnax env with ``propositions`` and ``labels``)."""

    def __init__(
        self,
        layout: tuple[str, ...],
        legend: Mapping[str, int],
        propositions: Mapping[str, Predicate],
        spec: str = "",
        success: str | None = None,
        consume_key: bool = False,
        env_name: str = "Custom-LSTS-v0",
        obs_mode: str = "onehot",
        max_steps_in_episode: int = 500,
    ):
        # Per-instance map and tables (GridEnv reads them as class-level attributes; instances shadow them).
        self.MAP = tuple(layout)
        self.LEGEND = dict(legend)
        self.legend_codes = dict(legend)
        used = set(self.LEGEND.values())
        doors = set(_DOORS) if used & set(_DOORS) else set()
        self.OBS_TILES = tuple(sorted({g.EMPTY} | used | doors))
        self.OBS_CARRIED = tuple(c for c in _PICKABLE if c in used)
        self.NUM_ACTIONS = 8 if used & {g.FIRE, g.SURVIVOR} else 6
        self.CONSUME_KEY = bool(consume_key)
        self._env_name = env_name
        super().__init__(obs_mode=obs_mode, max_steps_in_episode=max_steps_in_episode)
        self.propositions = tuple(propositions)
        self.predicates = dict(propositions)
        self.default_spec = spec
        if success is not None and success not in self.propositions:
            raise ValueError(f"success={success!r} is not one of the propositions {self.propositions}")
        self.success = success
        self._fns = [p.bind(self) for p in propositions.values()]
        if spec:
            from_spec_props = _spec_atoms(spec)
            missing = sorted(from_spec_props - set(self.propositions))
            if missing:
                raise ValueError(f"spec {spec!r} names {missing}, which are not among the propositions")

    @property
    def name(self) -> str:
        """The name given to ``from_ascii``."""
        return self._env_name

    def labels(self, state: g.GridState, params: Any = None) -> jax.Array:
        """bool[P]: every proposition's predicate on ``state``, in ``propositions`` order."""
        return jnp.stack([f(state) for f in self._fns])

    def _outcome(self, state: g.GridState) -> tuple[jax.Array, jax.Array]:
        lava = g.tile_at(state, state.agent_pos) == g.LAVA
        if self.success is None:
            return lava, jnp.zeros((), bool)
        done = self._fns[self.propositions.index(self.success)](state) & ~lava
        return done | lava, done


def _spec_atoms(text: str) -> set[str]:
    """Atom names of a spec text (envs_jax does not import the spec compiler; it checks names only)."""
    return set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", text)) - {"X", "G", "ensuring"}


def _layout_rows(layout: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    if isinstance(layout, str):
        rows = [r.rstrip() for r in textwrap.dedent(layout).splitlines()]
        rows = [r for r in rows if r.strip()]
    else:
        rows = list(layout)
    if not rows:
        raise ValueError("the layout is empty")
    width = max(len(r) for r in rows)
    if any(len(r) != width for r in rows):
        raise ValueError(f"layout rows must all have the same width ({width}); got widths {[len(r) for r in rows]}")
    return tuple(rows)


def from_ascii(
    layout: str | tuple[str, ...] | list[str],
    legend: Mapping[str, str | int],
    propositions: Mapping[str, Predicate],
    spec: str = "",
    success: str | None = None,
    consume_key: bool = False,
    name: str = "Custom-LSTS-v0",
    obs_mode: str = "onehot",
    max_steps_in_episode: int = 500,
) -> AsciiGridEnv:
    """Build a labelled gridworld from an ASCII layout (see the module docstring for the conventions).

    ``spec`` becomes ``env.default_spec``; ``success`` names the proposition that ends an episode with the
    success reward. Errors (ragged rows, no start ``A``, unknown tiles, open borders, a spec naming unknown
    propositions) are raised here, on the host.
    """
    rows = _layout_rows(layout)
    codes = {"#": g.WALL} | {ch: _tile(t) for ch, t in legend.items()}
    if "A" in codes:
        raise ValueError("'A' is the agent's start and cannot be a legend entry")
    n_start = sum(r.count("A") for r in rows)
    if n_start != 1:
        raise ValueError(f"the layout needs exactly one agent start 'A', found {n_start}")
    walls = {ch for ch, c in codes.items() if c == g.WALL}
    border = rows[0] + rows[-1] + "".join(r[0] + r[-1] for r in rows)
    if any(ch not in walls for ch in border):
        raise ValueError("the layout must be enclosed by walls (the cell in front of the agent must exist)")
    if not propositions:
        raise ValueError("give at least one proposition")
    for k, p in propositions.items():
        if not isinstance(p, Predicate):
            raise ValueError(f"proposition {k!r}: expected carrying(...), standing_on(...), none_left(...) or "
                             f"is_open(...), got {p!r}")
    return AsciiGridEnv(rows, codes, propositions, spec=spec, success=success, consume_key=consume_key,
                        env_name=name, obs_mode=obs_mode, max_steps_in_episode=max_steps_in_episode)
