"""Pure-JAX MiniGrid-style gridworlds: shared mechanics (grid.py), Door-Key, Search-and-Rescue.

``DoorKey`` and ``SearchRescue`` are gymnax ``Environment`` subclasses with ``propositions``, ``labels``
and ``reset_to_props``; ``render`` / ``save_trajectory`` draw states on the host.
"""

from envs_jax.gridworld.base import EnvParams, GridEnv
from envs_jax.gridworld.doorkey import DoorKey
from envs_jax.gridworld.grid import GridState
from envs_jax.gridworld.render import render, save_trajectory
from envs_jax.gridworld.search_rescue import SearchRescue

__all__ = ["DoorKey", "EnvParams", "GridEnv", "GridState", "SearchRescue", "render", "save_trajectory"]
