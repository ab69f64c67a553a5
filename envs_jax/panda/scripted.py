"""A scripted pusher for PandaPush / PandaPush2: the env tests' check that a push gives p, and diagnostics.

It is a hand-written controller, not a learner: fly above and behind the cube (seen from its target),
descend, push along cube -> target, stop when the cube is within 1 cm.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def scripted_push_action(ee: jax.Array, obj: jax.Array, goal: jax.Array, push_step: float = 0.03) -> jax.Array:
    """Go behind the cube (seen from the goal) above it, descend, push along cube -> goal.

    ``push_step``: metres per 0.04 s step while pushing (0.03: 0.75 m/s; the action's full scale is 0.05).
    """
    to_goal = goal[:, :2] - obj[:, :2]
    dist = jnp.linalg.norm(to_goal, axis=-1, keepdims=True)
    u = to_goal / jnp.maximum(dist, 1e-6)
    behind = obj[:, :2] - 0.045 * u
    off = jnp.linalg.norm(ee[:, :2] - behind, axis=-1, keepdims=True)
    aligned = off < 0.02
    low = ee[:, 2:3] < 0.05
    # not aligned: rise first (if low), then fly over to the point behind the cube
    fly = jnp.where(
        low & ~aligned,
        jnp.concatenate([ee[:, :2], jnp.full_like(dist, 0.08)], -1),
        jnp.concatenate([behind, jnp.full_like(dist, 0.08)], -1),
    )
    descend = jnp.concatenate([behind, jnp.full_like(dist, 0.02)], -1)
    pushing = jnp.concatenate([ee[:, :2] + push_step * u, jnp.full_like(dist, 0.02)], -1)
    target = jnp.where(aligned & (ee[:, 2:3] > 0.03), descend, jnp.where(aligned, pushing, fly))
    target = jnp.where(dist < 0.01, ee, target)
    return jnp.clip((target - ee) / 0.05, -1.0, 1.0)
