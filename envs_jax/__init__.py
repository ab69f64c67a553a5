"""Pure-JAX labelled environments (gridworlds, MJX Panda, continuous navigation).

Nothing in this package knows about LSTS: an environment only exposes its atomic propositions and a
labelling function ``labels(state, params) -> bool[P]``.
"""

from envs_jax.registry import list_envs, make

__all__ = ["make", "list_envs"]
