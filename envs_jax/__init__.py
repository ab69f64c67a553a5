"""Pure-JAX labelled environments (gridworlds, MJX Panda, continuous navigation).

Nothing in this package knows about LSTS: an environment only exposes its atomic propositions and a
labelling function ``labels(state, params) -> bool[P]``.

``import envs_jax`` also registers the Gymnasium ids ``lsts/DoorKey-v0``, ``lsts/SearchRescue-v0`` and
``lsts/Nav-v0`` (``register_gymnasium``; gymnasium comes with gymnax), so ``gymnasium.make("lsts/DoorKey-v0")``
works after it, and ``gymnasium.make("envs_jax:lsts/DoorKey-v0")`` works without it.

``labelled(env, propositions, labels_fn)`` turns any gymnax environment into a labelled one (imported on
first use, like every environment module); ``registry.resolve`` finds an env by name or ``"module:attr"``.
"""

from typing import Any

from envs_jax.registry import list_envs, make, register_gymnasium, resolve

__all__ = ["make", "list_envs", "register_gymnasium", "resolve", "labelled"]

try:
    register_gymnasium()
except ImportError:  # gymnasium is a dependency of gymnax >= 1.0; without it there is nothing to register
    pass


def __getattr__(name: str) -> Any:
    if name == "labelled":  # envs_jax.labelling imports jax and gymnax: only when asked for
        from envs_jax.labelling import labelled

        return labelled
    raise AttributeError(f"module 'envs_jax' has no attribute {name!r}")
