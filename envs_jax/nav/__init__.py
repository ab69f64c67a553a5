"""Continuous navigation (the paper's TurtleBot domain): a robot, two keys, a goal and a lava wall."""

from envs_jax.nav.nav import LAYOUTS, EnvParams, EnvState, Layout, Nav

__all__ = ["LAYOUTS", "EnvParams", "EnvState", "Layout", "Nav"]
