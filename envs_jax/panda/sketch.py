"""GL-free pictures of the Panda scenes: a top and a side view drawn with matplotlib from the MJX state.

mujoco's renderer (``PandaEnv.render``) needs an OpenGL context (EGL, OSMesa or a display), which CPU
machines and many GPU containers lack. A sketch needs none. It shows the table, the arm as the polyline
of its link origins, the grip site, the cubes (4 cm squares) and their targets (rings of the 5 cm success
radius, filled while the proposition holds), in the x-y plane (from above) and the x-z plane (from the
side): enough to see which cube a chain pushes and whether the first one stays placed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

LINKS = ("link0", "link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand")
COLOURS = ("tab:red", "tab:blue", "tab:green")
TABLE = ((-0.85, 0.25), (-0.35, 0.35))  # panda-gym's table top (table.xml): x range, y range
CUBE_HALF = 0.02


def _arrays(env: Any, state: Any) -> dict[str, np.ndarray]:
    d = state.pipeline_state
    mj = env.mj_model
    ids = [mj.body(n).id for n in LINKS]
    return {
        "arm": np.asarray(d.xpos)[ids],
        "ee": np.asarray(env.ee_pos(d)),
        "cubes": np.asarray(env.object_pos(d)).reshape(-1, 3),
        "goals": np.asarray(state.obs[env.goal_slices["desired_goal"]]).reshape(-1, 3),
        "labels": np.asarray(env.labels(state)).reshape(-1),
    }


def draw(env: Any, state: Any, axes: tuple[Any, Any], title: str | None = None) -> None:
    """Draw one (unbatched) state on two matplotlib axes: (top view, side view)."""
    from matplotlib.patches import Circle, Rectangle

    a = _arrays(env, state)
    top, side = axes
    (x0, x1), (y0, y1) = TABLE
    top.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.85", zorder=0))
    side.add_patch(Rectangle((x0, -0.05), x1 - x0, 0.05, color="0.85", zorder=0))
    for ax, (i, j), names in ((top, (0, 1), ("x", "y")), (side, (0, 2), ("x", "z"))):
        ax.plot(a["arm"][:, i], a["arm"][:, j], "-o", color="0.35", lw=3, ms=3, zorder=2)
        ax.plot([a["arm"][-1, i], a["ee"][i]], [a["arm"][-1, j], a["ee"][j]], "-", color="0.35", lw=2, zorder=2)
        ax.plot(a["ee"][i], a["ee"][j], "k+", ms=9, mew=2, zorder=4)
        for k, goal in enumerate(a["goals"]):
            colour = COLOURS[k % len(COLOURS)]
            held = bool(a["labels"][k]) if k < a["labels"].shape[0] else False
            ax.add_patch(Circle((goal[i], goal[j]), env.distance_threshold, fill=held, alpha=0.35 if held else 1,
                                edgecolor=colour, facecolor=colour, lw=1.5, zorder=1))
        for k, cube in enumerate(a["cubes"]):
            colour = COLOURS[k % len(COLOURS)]
            ax.add_patch(Rectangle((cube[i] - CUBE_HALF, cube[j] - CUBE_HALF), 2 * CUBE_HALF, 2 * CUBE_HALF,
                                   color=colour, zorder=3))
        ax.set_xlim(-0.95, 0.35)
        ax.set_ylim(*((-0.6, 0.6) if names[1] == "y" else (-0.06, 1.1)))
        ax.set_aspect("equal")
        ax.set_xlabel(f"{names[0]} (m)")
        ax.set_ylabel(f"{names[1]} (m)")
        ax.tick_params(labelsize=6)
        ax.xaxis.label.set_size(7)
        ax.yaxis.label.set_size(7)
    top.set_title("from above", fontsize=8)
    side.set_title("from the side", fontsize=8)
    if title:
        top.figure.suptitle(title, fontsize=9)


def sketch_frames(env: Any, states: list[Any], titles: list[str] | None = None) -> list[np.ndarray]:
    """RGB uint8 frames (one figure per state, top and side view side by side) of unbatched states."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.0), dpi=80)  # off pyplot: any backend (a notebook's, a headless one) is fine
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    frames = []
    for t, s in enumerate(states):
        for ax in axes:
            ax.clear()
        draw(env, s, tuple(axes), titles[t] if titles else None)
        fig.tight_layout()
        canvas.draw()
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    return frames
