"""GSRS: PPO on the full task with potential-based reward shaping on the automaton state.

Shaping F(q, q') = gamma * Phi(q') - Phi(q) with Phi(q) = -scale * hops_to_accept(q) / h_max (h_max = the
largest finite hop distance; nodes with no path to F get h_max + 1). Phi grows towards F and is 0 on F.
The reported success is the unshaped task's.

At the step that ends an episode, ``shaping_terminal`` chooses Phi(q'):

* ``"keep"`` (the appendix's formula as written): Phi(q') as on any step. Over an
  episode the shaping then adds gamma^T Phi(q_T) - Phi(q_0), which with Phi <= 0 pays for ending late and
  near F, and every step in q pays (1 - gamma) |Phi(q)| for staying alive. On Door-Key that living bonus
  wins: the policy learns to stop, avoid the lava and time out (``bench/gsrs_probe.py``; bench/RESULTS.md,
  Findings).
* ``"zero"`` (default): Phi = 0 after the episode (Ng, Harada and Russell 1999), the policy-invariant
  form. The shaping's discounted return is -Phi(q_0) for every episode, so it changes no policy's value;
  dying pays the same -Phi(q) at once that living would pay later.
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


def shaping_reward(phi: jax.Array, node: jax.Array, next_node: jax.Array, gamma: float,
                   done: jax.Array | None = None) -> jax.Array:
    """gamma * Phi(q') - Phi(q) for every env of the batch; Phi(q') = 0 where ``done`` (if given) is True."""
    after = phi[next_node] if done is None else jnp.where(done, 0.0, phi[next_node])
    return gamma * after - phi[node]


class GSRSRun(FullTaskRun):
    """PPO on the full task with potential-based shaping from the spec automaton (GSRS baseline)."""

    name = "gsrs"

    def __init__(self, config: FullTaskConfig, env: Any, env_params: Any, spec: SpecGraph):
        super().__init__(config, env, env_params, spec)
        self.phi = potential(self.arrays, config.shaping_scale)

    def shaping(self, node: jax.Array, next_node: jax.Array, done: jax.Array) -> jax.Array:
        """Potential-based shaping reward gamma * phi(next_node) - phi(node) (phi = 0 after the episode
        with ``shaping_terminal="zero"``)."""
        zero_after = done if self.config.shaping_terminal == "zero" else None
        return shaping_reward(self.phi, node, next_node, self.config.ppo.gamma, zero_after)


def make_run(config: FullTaskConfig, env: Any, env_params: Any, spec: SpecGraph) -> GSRSRun:
    """Build the GSRS program for this configuration, env and specification."""
    return GSRSRun(config, env, env_params, spec)
