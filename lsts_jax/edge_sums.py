"""Sums per edge (or per task) id as masked reductions, not scatter-adds.

Why: ``jax.ops.segment_sum`` lowers to a scatter-add. With a handful of bins and a large batch (the PPO
loss's per-edge means over a 131k-sample minibatch whose samples all belong to the one edge being
trained) every update lands on the same few addresses, and a GPU serialises them on atomics: on an H100
ten such scatters took 40 % of an LSTS training call. A comparison with the ids and a reduction over the
batch is a plain fused reduce on every backend, and exact for integer inputs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def edge_sum(x: jax.Array, edge: jax.Array, num_edges: int) -> jax.Array:
    """``out[e] = sum of x where edge == e`` (shape [num_edges], ``x``'s dtype); ``x`` and ``edge`` of one
    shape (flattened); ids outside ``[0, num_edges)`` count nowhere, and a NaN counts only in its own bin."""
    flat_x = jnp.asarray(x).reshape(-1)
    hit = jnp.asarray(edge).reshape(-1)[:, None] == jnp.arange(num_edges, dtype=jnp.int32)[None, :]
    return jnp.sum(jnp.where(hit, flat_x[:, None], jnp.zeros((), flat_x.dtype)), axis=0)
