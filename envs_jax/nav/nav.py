"""Continuous navigation with an egocentric 1-D camera: the paper's TurtleBot domain in pure JAX.

A point robot (body radius 0.1 m) drives in a 3 m x 3 m arena with the primitives of the paper's TurtleBot:
0 forward 0.1 m, 1 backward 0.1 m, 2 rotate +pi/8 (left), 3 rotate -pi/8 (right), 4 pick up the nearest
key within ``pickup_radius``, 5 drop the carried key at the robot's position. A move that would take the
body out of the arena is blocked (the robot stays put); lava is not an obstacle but a failure region:
entering it (robot centre inside the lava box) ends the episode with reward 0. At most one key is carried.
The paper publishes no layout; two are ours (``layout=``, metres; x to the right, y up; heading 0 = east).

Default ``layout="compact"``::

    y=3 +------------------------------+
        |                              |
    2.7 | GGGGGG                       |   G  goal     x in [0.1, 0.7], y in [2.1, 2.7]
    2.1 | GGGGGG                       |
    1.65|  gap  LLLLLLLLLLLLLLLLLLLLLLL|   L  lava     x in [0.7, 3.0], y in [1.35, 1.65]
        |   K2  LLLLLLLLLLLLLLLLLLLLLLL|   K2 key 2    (0.35, 1.5): in the only gap, beside the lava
    1.35|       LLLLLLLLLLLLLLLLLLLLLLL|      gap      x in [0.0, 0.7]
        |              K1              |   K1 key 1    (1.5, 1.0): ahead of the start, under the lava
        |         S >                  |   S  start    (0.9, 0.7) facing east
    y=0 +------------------------------+
       x=0                            x=3

Key 1 is 0.67 m ahead of the start (straight line), key 2 about 1 m behind it on the left. Shortest
lava-free paths on a 0.1 m 4-connected grid: start -> key 1 0.9 m, start -> key 2 1.4 m, key 2 -> goal
0.7 m, key 1 -> goal 2.2 m (back through the gap: 3x key 2's). Each edge of the Key2 route is within reach
of an untrained policy: uniformly random primitives, 100 per edge episode, pick up key 2 before key 1 in
about 2 % of episodes from the start and reach the goal from key 2 in about 7 %, while Key1 -> Goal stays
at 0 % (``bench/nav_explore.py``). So, as in Door-Key, LSTS can learn the Key2 route from its first
successes and discard the Key1 -> Goal edge.

``layout="long"`` (the first layout)::

    y=3 +------------------------------+
        | GGGGGG                       |   G  goal     x in [0.2, 0.8], y in [2.3, 2.9]
        | GGGGGG                       |
        |                              |
    1.65|LLLLLLLLLLLLLLLLLLLLLLL       |   L  lava     x in [0.0, 2.3], y in [1.35, 1.65]
        |LLLLLLLLLLLLLLLLLLLLLLL  K2   |   K2 key 2    (2.6, 1.5): inside the only gap, beside the lava
    1.35|LLLLLLLLLLLLLLLLLLLLLLL       |      gap      x in [2.3, 3.0]
        |    K1                        |   K1 key 1    (0.5, 1.05): right below the goal, across the lava
        |                              |
        |    S ^                       |   S  start    (0.5, 0.5) facing north (K1 straight ahead)
    y=0 +------------------------------+
       x=0                            x=3

Shortest lava-free paths on a 0.1 m 8-connected grid: key 1 is 0.6 m from the start, Key1 -> Goal 4.4 m
(about 55 primitives with the turns); key 2 lies 2.5 m from the start along the lava's edge, and from it
the goal is 2.4 m away. Uniformly random primitives never pick up key 2 (0 of 8,192 100-step episodes)
nor reach the goal from it: a learner only gets there by a directed gait it has no signal for.

Observation (``obs_mode="camera"``, default): ``n_rays`` rays spread evenly over ``fov_deg`` centred on
the heading, pixel 0 leftmost; per ray a one-hot of the first thing it hits (wall, lava, key1, key2, goal)
and ``1 / (1 + distance)``; flattened ray-major to float32[n_rays * 6], followed by the carried bits
(carrying key 1, carrying key 2). Lava and goal are seen as opaque boxes, keys as discs of radius 0.1 m;
an object that contains the camera (the goal while standing in it, a key under the robot) is not seen,
and the carried key is not seen. ``obs_mode="state"``: the fully observed vector (x/3, y/3, cos, sin of
the heading, carried one-hot [none, key1, key2], both key positions / 3), float32[11].

Raw reward (for baselines that do not use the specification): ``1 - 0.9 t / T`` on entering the goal
while carrying either key, which ends the episode; 0 otherwise. Propositions (predicates of the current
state): Key1 / Key2 = carrying that key, Goal = robot centre in the goal box, Lava = centre in lava.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from envs_jax.gymnax_api import environment, spaces

FORWARD, BACKWARD, LEFT, RIGHT, PICKUP, DROP = range(6)
#: What a camera ray can hit, in the order of the per-ray one-hot.
RAY_CLASSES = ("wall", "lava", "key1", "key2", "goal")
OBS_MODES = ("camera", "state")
_RAY_FEATURES = len(RAY_CLASSES) + 1
_NO_HIT = jnp.inf


@dataclass(frozen=True)
class Layout:
    """Static geometry of the arena (boxes are (xmin, ymin, xmax, ymax), metres)."""

    size: float = 3.0
    robot_radius: float = 0.1
    key_radius: float = 0.1
    lava: tuple[tuple[float, float, float, float], ...] = ((0.0, 1.35, 2.3, 1.65),)
    goal: tuple[float, float, float, float] = (0.2, 2.3, 0.8, 2.9)
    keys: tuple[tuple[float, float], tuple[float, float]] = ((0.5, 1.05), (2.6, 1.5))
    start: tuple[float, float] = (0.5, 0.5)
    start_heading: float = math.pi / 2


#: The named layouts of ``Nav(layout=...)`` (see the module docstring); ``Layout()`` is the long one.
LAYOUTS: dict[str, Layout] = {
    "compact": Layout(
        lava=((0.7, 1.35, 3.0, 1.65),),
        goal=(0.1, 2.1, 0.7, 2.7),
        keys=((1.5, 1.0), (0.35, 1.5)),
        start=(0.9, 0.7),
        start_heading=0.0,
    ),
    "long": Layout(),
}


@struct.dataclass
class EnvState(environment.EnvState):
    """Robot pose, key positions (a carried key moves with the robot) and what is carried."""

    pos: jax.Array  # float32[2], (x, y) metres
    heading: jax.Array  # float32[], radians in [-pi, pi)
    key_pos: jax.Array  # float32[2, 2]
    carrying: jax.Array  # int32[]: 0 nothing, 1 key 1, 2 key 2


@struct.dataclass
class EnvParams(environment.EnvParams):
    """Per-run dynamics knobs (traced: may differ across vmapped environments)."""

    max_steps_in_episode: int = 500
    step_size: float = 0.1
    turn_angle: float = math.pi / 8
    pickup_radius: float = 0.25
    start_jitter: float = 0.1  # uniform +- on the start x and y (metres)
    random_heading: bool = False  # start facing one of 16 multiples of pi/8 instead of north


def _wrap(angle: jax.Array) -> jax.Array:
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


def _in_box(p: jax.Array, box: jax.Array) -> jax.Array:
    """p float[..., 2], box float[..., 4] -> bool: p inside the closed box."""
    return (
        (p[..., 0] >= box[..., 0])
        & (p[..., 1] >= box[..., 1])
        & (p[..., 0] <= box[..., 2])
        & (p[..., 1] <= box[..., 3])
    )


def _slabs(origin: jax.Array, dirs: jax.Array, boxes: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Ray/box slab test: origin [2], dirs [R, 2], boxes [B, 4] -> (t_near, t_far), each [R, B]."""
    inv = 1.0 / jnp.where(jnp.abs(dirs) < 1e-9, 1e-9, dirs)[:, None, :]  # [R, 1, 2]
    lo = (boxes[None, :, :2] - origin) * inv
    hi = (boxes[None, :, 2:] - origin) * inv
    t_near = jnp.max(jnp.minimum(lo, hi), axis=-1)
    t_far = jnp.min(jnp.maximum(lo, hi), axis=-1)
    return t_near, t_far


def _entered(t_near: jax.Array, t_far: jax.Array) -> jax.Array:
    """Distance to boxes entered ahead of the origin (inf if missed; a box holding the origin is unseen)."""
    return jnp.where((t_near > 0.0) & (t_far >= t_near), t_near, _NO_HIT)


def _circle_hits(origin: jax.Array, dirs: jax.Array, centres: jax.Array, radius: float) -> jax.Array:
    """Distance [R, K] to each disc entered ahead of the origin (inf if missed or containing the origin)."""
    rel = centres - origin  # [K, 2]
    b = jnp.sum(dirs[:, None, :] * rel[None, :, :], axis=-1)  # [R, K]: projection of each centre on each ray
    disc = b**2 - jnp.sum(rel**2, axis=-1) + radius**2
    t = b - jnp.sqrt(jnp.maximum(disc, 0.0))
    return jnp.where((disc >= 0.0) & (t > 0.0), t, _NO_HIT)


class Nav(environment.Environment[EnvState, EnvParams]):
    """TurtleBot-style navigation: two keys, a goal and a lava wall, egocentric ray-cast camera.

    Implements gymnax's ``Environment`` and the LabelledEnv / NodeStartEnv protocols of ``envs_jax.core``.
    """

    propositions: tuple[str, ...] = ("Key1", "Key2", "Goal", "Lava")
    default_spec: str = "(Key1 | Key2) ; Goal ensuring !Lava"

    def __init__(
        self, obs_mode: str = "camera", n_rays: int = 32, fov_deg: float = 90.0, layout: str | Layout = "compact"
    ):
        super().__init__()
        if isinstance(layout, str) and layout not in LAYOUTS:
            raise ValueError(f"Nav: layout={layout!r} is not supported; allowed: {', '.join(LAYOUTS)} or a Layout")
        if obs_mode not in OBS_MODES:
            raise ValueError(f"Nav: obs_mode={obs_mode!r} is not supported; allowed: {', '.join(OBS_MODES)}")
        if not (isinstance(n_rays, int) and n_rays >= 1):
            raise ValueError(f"Nav: n_rays must be a positive int, got {n_rays!r}")
        if not 0.0 < float(fov_deg) < 360.0:
            raise ValueError(f"Nav: fov_deg must be in (0, 360), got {fov_deg!r}")
        self.obs_mode = obs_mode
        self.n_rays = n_rays
        self.fov_deg = float(fov_deg)
        self.layout = LAYOUTS[layout] if isinstance(layout, str) else layout
        # Pixel-centre angles relative to the heading, leftmost (counter-clockwise) first.
        fov = math.radians(self.fov_deg)
        self._ray_offsets = tuple(fov / 2 - (i + 0.5) * fov / n_rays for i in range(n_rays))

    # ----------------------------------------------------------------------------------------- gymnax API
    @property
    def default_params(self) -> EnvParams:
        """The env's default EnvParams."""
        return EnvParams()

    @property
    def name(self) -> str:
        """Registry id of the env."""
        return "Nav-LSTS-v0"

    @property
    def num_actions(self) -> int:
        """Size of the discrete action set (6)."""
        return 6

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        """Discrete action space of 6 actions."""
        return spaces.Discrete(6)

    @property
    def obs_dim(self) -> int:
        """Length of the observation vector (ray features + 2 with the camera, 11 otherwise)."""
        return self.n_rays * _RAY_FEATURES + 2 if self.obs_mode == "camera" else 11

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        """Box of the observation vector."""
        low = 0.0 if self.obs_mode == "camera" else -1.0
        return spaces.Box(low, 1.0, (self.obs_dim,), jnp.float32)

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """Start at the layout's start and heading (a random multiple of pi/8 when ``params.random_heading``)."""
        state = self._start_state(
            key, params, jnp.asarray(self.layout.start, jnp.float32), self._initial_keys(), 0
        )
        return self.get_obs(state, params), state

    def step_env(
        self, key: jax.Array, state: EnvState, action: int | jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        """One motion primitive; no auto-reset (gymnax's public ``step`` adds it)."""
        del key
        lay = self.layout
        action = jnp.asarray(action, jnp.int32)
        # Motion: forward / backward along the heading, blocked when the body would leave the arena.
        sign = jnp.where(action == FORWARD, 1.0, jnp.where(action == BACKWARD, -1.0, 0.0))
        direction = jnp.stack([jnp.cos(state.heading), jnp.sin(state.heading)])
        moved = state.pos + sign * params.step_size * direction
        inside = jnp.all((moved >= lay.robot_radius) & (moved <= lay.size - lay.robot_radius))
        pos = jnp.where(inside, moved, state.pos).astype(jnp.float32)
        turn = jnp.where(action == LEFT, 1.0, jnp.where(action == RIGHT, -1.0, 0.0))
        heading = _wrap(state.heading + turn * params.turn_angle).astype(jnp.float32)
        # Pickup: the nearest free key within the radius, only with empty hands.
        dist = jnp.linalg.norm(state.key_pos - state.pos, axis=-1)
        nearest = jnp.argmin(dist)
        can_pick = (action == PICKUP) & (state.carrying == 0) & (dist[nearest] <= params.pickup_radius)
        carrying = jnp.where(can_pick, nearest + 1, state.carrying)
        carrying = jnp.where(action == DROP, 0, carrying).astype(jnp.int32)
        # A carried key travels with the robot, so dropping leaves it where the robot stands.
        held = (jnp.arange(2) + 1) == carrying
        key_pos = jnp.where(held[:, None], pos, state.key_pos).astype(jnp.float32)
        time = state.time + 1
        state = state.replace(pos=pos, heading=heading, key_pos=key_pos, carrying=carrying, time=time)

        in_lava = self._in_lava(pos)
        success = self._in_goal(pos) & (carrying > 0) & ~in_lava
        reward = jnp.where(success, 1.0 - 0.9 * time / params.max_steps_in_episode, 0.0).astype(jnp.float32)
        terminated = in_lava | success
        info = {"discount": jnp.where(terminated, 0.0, 1.0).astype(jnp.float32)}
        return self.get_obs(state, params), state, reward, terminated, info

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        """The episode ended: in lava, or at the goal while carrying."""
        return self._in_lava(state.pos) | (self._in_goal(state.pos) & (state.carrying > 0))

    def get_obs(
        self, state: EnvState, params: EnvParams | None = None, key: jax.Array | None = None
    ) -> jax.Array:
        """The observation of ``obs_mode`` (see the module docstring for the layout of the vector)."""
        carried = jax.nn.one_hot(state.carrying, 3, dtype=jnp.float32)
        if self.obs_mode == "state":
            size = self.layout.size
            pose = jnp.stack(
                [state.pos[0] / size, state.pos[1] / size, jnp.cos(state.heading), jnp.sin(state.heading)]
            )
            return jnp.concatenate([pose, carried, state.key_pos.reshape(-1) / size]).astype(jnp.float32)
        return jnp.concatenate([self.camera(state).reshape(-1), carried[1:]]).astype(jnp.float32)

    # ------------------------------------------------------------------------------------------- camera
    def ray_angles(self, state: EnvState) -> jax.Array:
        """float32[n_rays]: world angle of each pixel's ray, pixel 0 leftmost."""
        return state.heading + jnp.asarray(self._ray_offsets, jnp.float32)

    def ray_distances(self, state: EnvState) -> jax.Array:
        """float32[n_rays, 5]: distance along each ray to each class of RAY_CLASSES (inf if not hit)."""
        lay = self.layout
        # Rotate the fixed pixel offsets by the heading: two trig calls per state instead of 2 per ray.
        off = jnp.asarray(self._ray_offsets, jnp.float32)
        c, si = jnp.cos(state.heading), jnp.sin(state.heading)
        co, so = jnp.cos(off), jnp.sin(off)
        dirs = jnp.stack([co * c - so * si, so * c + co * si], axis=-1)  # [R, 2]
        origin = state.pos
        # One slab test for every box: [arena, goal, lava...].
        boxes = jnp.asarray(((0.0, 0.0, lay.size, lay.size), lay.goal, *lay.lava), jnp.float32)
        t_near, t_far = _slabs(origin, dirs, boxes)
        wall = t_far[:, 0]  # from inside the arena: where the ray leaves it
        goal = _entered(t_near[:, 1], t_far[:, 1])
        lava = jnp.min(_entered(t_near[:, 2:], t_far[:, 2:]), axis=-1)
        keys = _circle_hits(origin, dirs, state.key_pos, lay.key_radius)  # [R, 2]
        visible = (jnp.arange(2) + 1) != state.carrying
        keys = jnp.where(visible[None, :], keys, _NO_HIT)
        return jnp.stack([wall, lava, keys[:, 0], keys[:, 1], goal], axis=-1)

    def camera(self, state: EnvState) -> jax.Array:
        """float32[n_rays, 6]: per pixel the one-hot of the first class hit and 1 / (1 + distance)."""
        dist = self.ray_distances(state)
        first = jnp.argmin(dist, axis=-1)
        nearest = jnp.min(dist, axis=-1)
        one_hot = jax.nn.one_hot(first, len(RAY_CLASSES), dtype=jnp.float32)
        return jnp.concatenate([one_hot, (1.0 / (1.0 + nearest))[:, None]], axis=-1)

    # --------------------------------------------------------------------------------------- LabelledEnv
    def labels(self, state: EnvState, params: EnvParams | None = None) -> jax.Array:
        """bool[4] in ``propositions`` order: carrying key 1, carrying key 2, in the goal, in lava."""
        return jnp.stack(
            [state.carrying == 1, state.carrying == 2, self._in_goal(state.pos), self._in_lava(state.pos)]
        )

    def reset_to_props(
        self, key: jax.Array, params: EnvParams, seen: jax.Array
    ) -> tuple[jax.Array, EnvState]:
        """A typical state after the propositions in ``seen`` (bool[4], ``propositions`` order).

        Key1 (Key2) seen: the robot stands at that key's spot carrying it (Key2 wins when both are seen,
        key 1 then stays where it started); Goal seen: the robot stands at the goal's centre; nothing seen:
        the ordinary start. Lava is ignored (a failure is never a start). Pose jitter and heading as in
        ``reset_env``; time 0.
        """
        seen = jnp.asarray(seen, bool)
        lay = self.layout
        keys0 = self._initial_keys()
        carrying = jnp.where(seen[1], 2, jnp.where(seen[0], 1, 0)).astype(jnp.int32)
        start = jnp.asarray(lay.start, jnp.float32)
        at_key = jnp.where(carrying > 0, keys0[jnp.maximum(carrying - 1, 0)], start)
        goal = jnp.asarray(lay.goal, jnp.float32)
        centre = jnp.stack([(goal[0] + goal[2]) / 2, (goal[1] + goal[3]) / 2])
        anchor = jnp.where(seen[2], centre, at_key)
        state = self._start_state(key, params, anchor, keys0, carrying)
        return self.get_obs(state, params), state

    # ---------------------------------------------------------------------------------------- internals
    def _initial_keys(self) -> jax.Array:
        return jnp.asarray(self.layout.keys, jnp.float32)

    def _in_lava(self, pos: jax.Array) -> jax.Array:
        return jnp.any(_in_box(pos, jnp.asarray(self.layout.lava, jnp.float32)))

    def _in_goal(self, pos: jax.Array) -> jax.Array:
        return _in_box(pos, jnp.asarray(self.layout.goal, jnp.float32))

    def _start_state(
        self, key: jax.Array, params: EnvParams, anchor: jax.Array, keys: jax.Array, carrying: Any
    ) -> EnvState:
        """Jittered pose around ``anchor`` (kept inside the arena), the carried key moved onto the robot."""
        lay = self.layout
        k_pos, k_head = jax.random.split(key)
        jitter = jax.random.uniform(k_pos, (2,), minval=-1.0, maxval=1.0) * params.start_jitter
        pos = jnp.clip(anchor + jitter, lay.robot_radius, lay.size - lay.robot_radius).astype(jnp.float32)
        random_heading = jax.random.randint(k_head, (), 0, 16) * (jnp.pi / 8)
        heading = _wrap(jnp.where(params.random_heading, random_heading, lay.start_heading)).astype(
            jnp.float32
        )
        carrying = jnp.asarray(carrying, jnp.int32)
        held = (jnp.arange(2) + 1) == carrying
        key_pos = jnp.where(held[:, None], pos, keys).astype(jnp.float32)
        return EnvState(time=jnp.int32(0), pos=pos, heading=heading, key_pos=key_pos, carrying=carrying)
