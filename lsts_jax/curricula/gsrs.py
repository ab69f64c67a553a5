"""GSRS: PPO on the full task with potential-based reward shaping on the automaton state.

Shaping F(q, q') = gamma * Phi(q') - Phi(q) with Phi(q) = -scale * hops_to_accept(q) / h_max (h_max = the
largest finite hop distance; nodes with no path to F get h_max + 1). Phi grows towards F and is 0 on F.
F is added at every step, terminal ones included (Phi(q') is *not* zeroed at episode end: zeroing would pay
-Phi(q) > 0 for dying in lava, a bonus for failing). The reported success is the unshaped task's.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from lsts_jax.curricula.scratch import FullTaskConfig, FullTaskRun
from lsts_jax.spec import NO_PATH, SpecArrays, SpecGraph


def potential(arrays: SpecArrays, scale: float = 1.0) -> jax.Array:
    """f32[N]: Phi(q) = -scale * hops_to_accept(q) / h_max (0 on accepting nodes)."""
    hops = arrays.hops_to_accept
    finite = hops < NO_PATH
    h_max = jnp.maximum(jnp.max(jnp.where(finite, hops, 0)), 1)
    hops = jnp.where(finite, hops, h_max + 1)
    return -scale * hops.astype(jnp.float32) / h_max.astype(jnp.float32)


def shaping_reward(phi: jax.Array, node: jax.Array, next_node: jax.Array, gamma: float) -> jax.Array:
    """gamma * Phi(q') - Phi(q) for every env of the batch."""
    return gamma * phi[next_node] - phi[node]


class GSRSRun(FullTaskRun):
    """PPO on the full task with potential-based shaping from the spec automaton (GSRS baseline)."""
    def __init__(self, config: FullTaskConfig, env: Any, env_params: Any, spec: SpecGraph):
        super().__init__(config, env, env_params, spec)
        self.phi = potential(self.arrays, config.shaping_scale)

    def shaping(self, node: jax.Array, next_node: jax.Array) -> jax.Array:
        """Potential-based shaping reward gamma * phi(next_node) - phi(node)."""
        return shaping_reward(self.phi, node, next_node, self.config.ppo.gamma)


def make_run(config: FullTaskConfig, env: Any, env_params: Any, spec: SpecGraph) -> GSRSRun:
    """Build (and jit) the GSRS program for this configuration, env and specification."""
    return GSRSRun(config, env, env_params, spec)
