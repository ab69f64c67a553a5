"""The LabelledEnv protocol: what a curriculum needs from an environment, and nothing more.

An environment is labelled when it names its atomic propositions and can say which of them hold in a
state. Everything logic-related (edge tasks, automaton tracking, curricula) is built on top of these two
members by ``lsts_jax``; an environment never knows about specifications.

Two families implement it:

* gymnax environments (gridworlds, navigation): ``reset_env(key, params) -> (obs, state)`` and
  ``step_env(key, state, action, params) -> (obs, state, reward, terminated, info)`` (no auto-reset; the
  public ``step`` of gymnax 1.0 returns 6 values and auto-resets),
* brax-API environments (MJX Panda): ``reset(rng) -> State``, ``step(state, action) -> State``.

Both expose ``propositions`` and ``labels``. A gymnax env's ``get_obs(state, params)`` must be the observation
its ``reset_env`` / ``step_env`` return for that state (gymnax's own contract): the edge-task env observes
only the state each step ends in. An env whose observations are not a function of the state (noise drawn
from the step's key) sets the class attribute ``obs_from_state = False``.

Environments that support the reference run's start mode (``start=reset``: begin an edge episode in a
hand-built state of the edge's source node) also implement ``reset_to_props``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp


@runtime_checkable
class LabelledEnv(Protocol):
    """An environment whose states are labelled with atomic propositions."""

    #: Names of the atomic propositions, in the order of ``labels``' output.
    propositions: tuple[str, ...]

    def labels(self, state: Any, params: Any) -> jax.Array:
        """bool[P]: which propositions hold in ``state`` (a pure function of the current state)."""
        ...


@runtime_checkable
class NodeStartEnv(LabelledEnv, Protocol):
    """A labelled environment that can start an episode in a hand-built state of a DAG node."""

    def reset_to_props(self, key: jax.Array, params: Any, seen: jax.Array) -> tuple[Any, Any]:
        """Return ``(obs, state)`` of a typical state reached after the propositions in ``seen``.

        ``seen`` is bool[P]: the union of the propositions along the path q0 -> node (for Door-Key node q3
        reached via Key2: {Key2, Door}). Used for the reference run's start mode (agent placed at the
        source object, item already carried); must be jittable and vmappable.
        """
        ...


def proposition_index(env: LabelledEnv, name: str) -> int:
    """Index of proposition ``name`` in ``env.propositions``; clear error naming the allowed values."""
    try:
        return env.propositions.index(name)
    except ValueError:
        raise ValueError(
            f"proposition {name!r} is not labelled by {type(env).__name__}; "
            f"allowed: {', '.join(env.propositions)}"
        ) from None


def object_goal_view(achieved: jax.Array, desired: jax.Array, i: jax.Array | int, dim: int):
    """(object i's achieved goal, object i's target) from goals that concatenate several objects'
    ``dim``-D goals (``[..., n * dim]``); ``i`` may be traced. The goal view of an edge whose proposition is
    "object i at its target": multi-object goal-conditioned envs use it for ``edge_goal_from_goals``."""
    a = achieved.reshape(achieved.shape[:-1] + (-1, dim))
    d = desired.reshape(desired.shape[:-1] + (-1, dim))
    idx = jnp.broadcast_to(jnp.asarray(i, jnp.int32), a.shape[:-2])[..., None, None]
    return jnp.take_along_axis(a, idx, -2)[..., 0, :], jnp.take_along_axis(d, idx, -2)[..., 0, :]


def other_targets(desired: jax.Array, i: jax.Array | int, dim: int) -> jax.Array:
    """The targets of every object but i, in object order (``[..., (n - 1) * dim]``); ``i`` may be traced.

    The context of an edge whose proposition is "object i at its target": its goal view carries target i
    (relabelled by HER), and this carries the targets it is not relabelled towards, so that a constraint on
    another object ("the cube placed first stays within 0.05 m of its target") is a function of the
    policy's input, as it is for panda-gym's policy, which sees the whole desired goal."""
    d = desired.reshape(desired.shape[:-1] + (-1, dim))
    n = d.shape[-2]
    j = jnp.arange(n - 1, dtype=jnp.int32)
    idx = j + (j >= jnp.asarray(i, jnp.int32)[..., None]).astype(jnp.int32)  # skip object i
    idx = jnp.broadcast_to(idx, d.shape[:-2] + (n - 1,))[..., None]
    return jnp.take_along_axis(d, idx, -2).reshape(d.shape[:-2] + ((n - 1) * dim,))
