"""Top-down picture of a Nav state with its camera rays, for debugging and notebooks (matplotlib)."""

from __future__ import annotations

from typing import Any

import numpy as np

from envs_jax.nav.nav import RAY_CLASSES, EnvState, Nav

#: Colour of each class of RAY_CLASSES (wall, lava, key1, key2, goal).
COLOURS = ("grey", "orangered", "gold", "deepskyblue", "limegreen")


def render_topdown(env: Nav, state: EnvState, ax: Any = None, rays: bool = True) -> Any:
    """Draw arena, lava, goal, keys, robot and (optionally) each ray up to what it hits; returns the axes."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    if ax is None:
        _, ax = plt.subplots(figsize=(4, 4))
    lay = env.layout
    ax.set_xlim(0, lay.size)
    ax.set_ylim(0, lay.size)
    ax.set_aspect("equal")
    ax.add_patch(Rectangle((0, 0), lay.size, lay.size, fill=False, edgecolor=COLOURS[0], linewidth=3))
    for x0, y0, x1, y1 in lay.lava:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=COLOURS[1]))
    gx0, gy0, gx1, gy1 = lay.goal
    ax.add_patch(Rectangle((gx0, gy0), gx1 - gx0, gy1 - gy0, color=COLOURS[4], alpha=0.6))
    pos, heading = np.asarray(state.pos), float(state.heading)
    carrying = int(state.carrying)
    for i, kp in enumerate(np.asarray(state.key_pos)):
        if carrying != i + 1:
            ax.add_patch(Circle(tuple(kp), lay.key_radius, color=COLOURS[2 + i]))
    if rays:
        dist = np.asarray(env.ray_distances(state))
        cls, d = dist.argmin(-1), dist.min(-1)
        for a, c, r in zip(np.asarray(env.ray_angles(state)), cls, d, strict=True):
            end = pos + r * np.array([np.cos(a), np.sin(a)])
            ax.plot([pos[0], end[0]], [pos[1], end[1]], color=COLOURS[c], linewidth=0.6, alpha=0.7)
    body = COLOURS[1 + carrying] if carrying else "black"
    ax.add_patch(Circle(tuple(pos), lay.robot_radius, facecolor=body, edgecolor="black"))
    ax.arrow(*pos, 0.15 * np.cos(heading), 0.15 * np.sin(heading), width=0.02, color="black")
    ax.set_title(f"t={int(state.time)}  carrying={('nothing', *RAY_CLASSES[2:4])[carrying]}")
    return ax
