"""MJX Panda tasks with panda-gym's semantics: PandaReach, PandaPush, PandaPush2 (two cubes).

Modules are imported by the registry lazily; ``envs_jax.panda.base`` holds the shared mechanics.
"""
