"""Pure-JAX MiniGrid-style gridworlds: shared mechanics (grid.py), Door-Key, Search-and-Rescue, your own.

``DoorKey`` and ``SearchRescue`` are gymnax ``Environment`` subclasses with ``propositions``, ``labels``
and ``reset_to_props``; ``from_ascii`` builds a new labelled map from an ASCII layout (custom.py);
``render`` / ``save_trajectory`` draw states on the host.
"""

from envs_jax.gridworld.base import EnvParams, GridEnv
from envs_jax.gridworld.custom import AsciiGridEnv, carrying, from_ascii, is_open, none_left, standing_on
from envs_jax.gridworld.doorkey import DoorKey
from envs_jax.gridworld.grid import GridState
from envs_jax.gridworld.render import render, save_trajectory
from envs_jax.gridworld.search_rescue import SearchRescue

__all__ = [
    "AsciiGridEnv",
    "DoorKey",
    "EnvParams",
    "GridEnv",
    "GridState",
    "SearchRescue",
    "carrying",
    "from_ascii",
    "is_open",
    "none_left",
    "render",
    "save_trajectory",
    "standing_on",
]
