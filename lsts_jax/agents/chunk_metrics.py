"""Learner metrics of one chunk, kept inside the jitted program: per edge, the mean over the chunk's updates.

A learner computes its losses at every update; summing them per edge in the run state (reset at the start of
each chunk by ``curricula.common.run_iterations``) lets the host read the chunk's means once after the
chunk, with no per-step host callback. ``lsts_jax.metrics`` writes them to metrics.csv / TensorBoard.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

#: what each learner reports, in metrics.csv's column order
PPO_METRICS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")
DDPG_METRICS = ("actor_loss", "critic_loss", "q_mean")
DQN_METRICS = ("td_loss",)
ORDER = PPO_METRICS + DDPG_METRICS + DQN_METRICS


@struct.dataclass
class ChunkMetrics:
    """Running sums of each metric per edge and how many updates trained each edge, since the chunk began."""

    sums: dict[str, jax.Array]  # name -> f32[E]
    count: jax.Array  # f32[E]: updates that trained the edge in this chunk


def init(names: Sequence[str], num_edges: int) -> ChunkMetrics:
    """Zeroed sums for ``names`` over ``num_edges`` edges (the learner's edge stack)."""
    return ChunkMetrics(sums={n: jnp.zeros(num_edges, jnp.float32) for n in names},
                        count=jnp.zeros(num_edges, jnp.float32))


def reset(m: ChunkMetrics) -> ChunkMetrics:
    """The same metrics, zeroed: a new chunk begins."""
    return jax.tree.map(jnp.zeros_like, m)


def add(m: ChunkMetrics, values: Mapping[str, jax.Array], trained: jax.Array) -> ChunkMetrics:
    """Add one update's per-edge ``values`` ([E] each; anything, NaN included, where not ``trained``)."""
    trained = jnp.asarray(trained, bool)
    sums = {k: s + jnp.where(trained, jnp.asarray(values[k], jnp.float32), 0.0) for k, s in m.sums.items()}
    return ChunkMetrics(sums=sums, count=m.count + trained.astype(jnp.float32))


def means(m: ChunkMetrics) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """On the host: ({name: mean per edge}, count per edge), any leading (seed) axes kept; NaN where count is 0."""
    count = np.asarray(m.count)
    with np.errstate(invalid="ignore", divide="ignore"):
        return {k: np.where(count > 0, np.asarray(v) / count, np.nan) for k, v in m.sums.items()}, count
