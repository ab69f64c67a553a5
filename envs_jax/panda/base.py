"""Shared MJX mechanics of the Panda tasks: scene loading, end-effector control, observations, goals.

End-effector control is differential inverse kinematics, not a mocap weld: every 0.04 s control step the
target ``ee + 0.05 * action`` (z clipped at the table, as panda-gym does) and a fixed "gripper pointing
down" orientation are turned into joint position targets by one damped-least-squares step with the MJX
site Jacobian (6 x 7), plus a null-space pull towards the neutral posture (the arm is redundant). The
targets are clipped to the joint limits and turned into joint velocity commands (target - q) / 0.04 s,
which the stiff velocity servos of ``assets/panda.xml`` track (implicit integration keeps them stable). Why
not a weld: a weld adds six constraint rows to every solver iteration and drags the arm through joint
limits by constraint forces; the IK route is what panda-gym does (PyBullet IK + position control),
keeps the solver small, and respects the limits by construction.

Goal-conditioned layout (for HER): ``state.obs = concat(observation, achieved_goal, desired_goal)``;
``env.goal_slices`` names the three slices, ``state.info`` holds ``achieved_goal`` / ``desired_goal`` too,
and ``env.compute_reward`` / ``env.goal_success`` are pure functions of (achieved, desired), so a learner
can relabel goals without the simulator. Goals live in the simulator's mocap bodies (the visible
markers), so the physics state is the single source of truth for labels.

Brax's training wrappers apply (``brax.envs.wrappers.training.wrap``): ``step`` updates a copy of the
incoming ``state.info`` and ``state.metrics`` instead of rebuilding them, so the keys the wrappers add
survive ``jit`` and ``lax.scan``. The env keeps no step counter of its own: ``info["steps"]`` and the time
limit belong to brax's ``EpisodeWrapper`` (``episode_length``, here ``EPISODE_LENGTH``), and a learner
that runs the bare env counts steps itself. After brax's auto-reset ``info``'s goal entries still describe
the finished episode for one step (as for every brax env: the wrapper resets ``obs`` and the physics
state); read goals from ``obs`` (``goal_slices``) or the physics state.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

ASSETS = os.path.join(os.path.dirname(__file__), "assets")

#: panda-gym's neutral joint values (7 arm joints; the fingers are welded closed).
NEUTRAL_Q = np.array([0.00, 0.41, 0.00, -1.85, 0.00, 2.26, 0.79], dtype=np.float32)
CTRL_DT = 0.04  # panda-gym control period
#: Physics steps per control step: 20 (2 ms), panda-gym's. At 8 ms (5) a control step costs 3.8x less, but a
#: cube that has just reached its target slides out of it in 8-36 % of scripted pushes (0-3 % at 2 ms), which
#: PandaPush2's "the first cube stays placed" cannot survive, and Reach and Push need 1.3-1.8x the env steps.
DEFAULT_SUBSTEPS = 20
EPISODE_LENGTH = 50  # panda-gym's TimeLimit
ACTION_SCALE = 0.05  # metres per control step at |action| = 1
DISTANCE_THRESHOLD = 0.05  # success distance
OBJECT_HALF = 0.02  # 4 cm cubes
MAX_JOINT_SPEED = 2.5  # rad/s, below the servos' ctrlrange (2.6) and the Panda's limits (2.2 .. 2.6)
TABLE_CENTRE = np.array([0.0, 0.0, 0.0], dtype=np.float32)  # panda-gym samples around the origin


def quat_to_euler(q: jax.Array) -> jax.Array:
    """Roll, pitch, yaw (x-y-z, as PyBullet's getEulerFromQuaternion) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw], axis=-1)


def goal_distance(achieved: jax.Array, desired: jax.Array) -> jax.Array:
    """Per-object distance: goals of shape [..., 3 * n] -> [..., n]."""
    diff = (achieved - desired).reshape(achieved.shape[:-1] + (-1, 3))
    return jnp.linalg.norm(diff, axis=-1)


def load_model(scene: str) -> mujoco.MjModel:
    """The compiled MjModel of one shipped scene (``reach``, ``push`` or ``push2``); no downloads."""
    path = os.path.join(ASSETS, f"{scene}.xml")
    if not os.path.exists(path):
        raise ValueError(f"unknown Panda scene {scene!r}; allowed: reach, push, push2")
    return mujoco.MjModel.from_xml_path(path)


class PandaEnv(Env):
    """A Panda task on MJX with panda-gym's semantics; subclasses pick the scene and the goals.

    Subclasses set ``scene``, ``n_objects`` and ``propositions`` and implement ``_sample_goals`` /
    ``_sample_objects`` and ``_achieved`` (which point must reach which target).
    """

    scene: str = "reach"
    n_objects: int = 0
    n_targets: int = 1
    propositions: tuple[str, ...] = ()
    default_spec: str = ""
    default_params = None

    def __init__(
        self, n_substeps: int = DEFAULT_SUBSTEPS, ik_damping: float = 0.05, null_gain: float = 0.1,
        rot_gain: float = 1.0, solver_iterations: int | None = None,
    ):
        """``n_substeps`` physics steps per 0.04 s control step (20: 2 ms, panda-gym's and the default, see
        :data:`DEFAULT_SUBSTEPS`; 5: 8 ms, 3.8x cheaper per control step); ``solver_iterations``: the
        constraint solver's iterations (None: the MJCF's 4)."""
        if n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
        if ik_damping <= 0:
            raise ValueError(f"ik_damping must be > 0, got {ik_damping}")
        if solver_iterations is not None and solver_iterations < 1:
            raise ValueError(f"solver_iterations must be >= 1 (or None: the MJCF's), got {solver_iterations}")
        mj = load_model(self.scene)
        mj.opt.timestep = CTRL_DT / n_substeps
        if solver_iterations is not None:
            mj.opt.iterations = solver_iterations
        self.mj_model = mj
        self.n_substeps = n_substeps
        self.ik_damping = float(ik_damping)
        self.null_gain = float(null_gain)
        self.rot_gain = float(rot_gain)
        self.episode_length = EPISODE_LENGTH
        self.distance_threshold = DISTANCE_THRESHOLD
        self._m = mjx.put_model(mj)
        self._ee = mj.site("ee").id
        self._hand = mj.body("hand").id
        arm = [mj.joint(f"joint{i}") for i in range(1, 8)]
        if [int(j.qposadr[0]) for j in arm] != list(range(7)):
            raise AssertionError("the arm's joints must come first in the scene")
        self.q_low = jnp.asarray(mj.jnt_range[:7, 0], jnp.float32)
        self.q_high = jnp.asarray(mj.jnt_range[:7, 1], jnp.float32)
        self._obj_qadr = [int(mj.joint(f"object{i + 1}").qposadr[0]) for i in range(self.n_objects)]
        self._obj_vadr = [int(mj.joint(f"object{i + 1}").dofadr[0]) for i in range(self.n_objects)]
        self._obj_body = [mj.body(f"object{i + 1}").id for i in range(self.n_objects)]
        self._mocap = [int(mj.body(f"target{i + 1}").mocapid[0]) for i in range(self.n_targets)]
        d0 = mujoco.MjData(mj)
        d0.qpos[:7] = NEUTRAL_Q
        mujoco.mj_forward(mj, d0)
        self._rot_down = jnp.asarray(d0.site_xmat[self._ee].reshape(3, 3), jnp.float32)
        self._ee_neutral = np.array(d0.site_xpos[self._ee], np.float32)
        self._d0 = mjx.put_data(mj, d0)
        self._qpos0 = jnp.asarray(d0.qpos, jnp.float32)

    # ---- brax Env API --------------------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        """Length of ``state.obs``: observation + achieved goal + desired goal."""
        return self.obs_dim + 2 * self.goal_size

    @property
    def action_size(self) -> int:
        """3: end-effector displacement (x, y, z), scaled by 5 cm per step."""
        return 3

    @property
    def backend(self) -> str:
        """The physics backend name (``mjx``), as brax envs report it."""
        return "mjx"

    @property
    def dt(self) -> float:
        """Control period in seconds (0.04, panda-gym's)."""
        return CTRL_DT

    @property
    def goal_size(self) -> int:
        """Length of a goal vector: 3 per target."""
        return 3 * self.n_targets

    @property
    def obs_dim(self) -> int:
        """Size of the ``observation`` part (panda-gym's ``observation`` key)."""
        return 6 + 12 * self.n_objects

    @property
    def goal_slices(self) -> dict[str, slice]:
        """Where ``observation``, ``achieved_goal`` and ``desired_goal`` lie in ``state.obs``."""
        o, g = self.obs_dim, self.goal_size
        return {
            "observation": slice(0, o),
            "achieved_goal": slice(o, o + g),
            "desired_goal": slice(o + g, o + 2 * g),
        }

    def reset(self, rng: jax.Array) -> State:
        """A fresh episode: objects and goals sampled as in panda-gym, arm at the neutral pose."""
        k_obj, k_goal = jax.random.split(rng)
        objects = self._sample_objects(k_obj)
        return self.reset_with(objects, self._sample_goals(k_goal, objects))

    def reset_with(self, objects: jax.Array, goals: jax.Array) -> State:
        """The arm at panda-gym's neutral pose, cube i resting at ``objects[i]`` (upright, at rest) and
        target i at ``goals[i]``: a hand-built start state (tests, node starts of edge tasks). Pure."""
        objects = jnp.asarray(objects, jnp.float32).reshape(self.n_objects, 3)
        goals = jnp.asarray(goals, jnp.float32).reshape(self.n_targets, 3)
        qpos = self._qpos0
        for i, adr in enumerate(self._obj_qadr):
            qpos = qpos.at[adr : adr + 3].set(objects[i])
            qpos = qpos.at[adr + 3 : adr + 7].set(jnp.array([1.0, 0.0, 0.0, 0.0]))
        mocap = self._d0.mocap_pos.at[jnp.array(self._mocap)].set(goals)
        d = self._d0.replace(
            qpos=qpos, qvel=jnp.zeros_like(self._d0.qvel), mocap_pos=mocap, ctrl=jnp.zeros_like(self._d0.ctrl)
        )
        d = self._refresh(d)
        zero = jnp.zeros(())
        return self._make_state(d, zero, zero)

    def step(self, state: State, action: jax.Array) -> State:
        """One 0.04 s control step: IK towards ee + 0.05 * action, physics substeps, obs, reward, labels."""
        d = state.pipeline_state
        action = jnp.clip(action, -1.0, 1.0)
        target = d.site_xpos[self._ee] + ACTION_SCALE * action
        target = target.at[2].set(jnp.maximum(target[2], 0.0))
        d = d.replace(ctrl=self.joint_velocity_command(d, target))
        d = jax.lax.fori_loop(0, self.n_substeps, lambda _, x: mjx.step(self._m, x), d)
        d = self._refresh(d)
        achieved, desired = self._achieved(d), self._desired(d)
        success = jnp.all(goal_distance(achieved, desired) < self.distance_threshold)
        reward = self.compute_reward(achieved, desired)
        return self._make_state(d, reward, success.astype(jnp.float32), info=state.info, metrics=state.metrics)

    # ---- goals, rewards, labels ----------------------------------------------------------------------
    def goal_success(self, achieved: jax.Array, desired: jax.Array) -> jax.Array:
        """bool[...]: every object (or the end effector) within 0.05 m of its target."""
        return jnp.all(goal_distance(achieved, desired) < self.distance_threshold, axis=-1)

    def compute_reward(self, achieved: jax.Array, desired: jax.Array) -> jax.Array:
        """panda-gym's sparse reward: 0 on success, else -1 (pure, for HER relabelling)."""
        return self.goal_success(achieved, desired).astype(jnp.float32) - 1.0

    def labels(self, state: State, params: Any = None) -> jax.Array:
        """bool[P]: proposition i holds when point i is within 0.05 m of target i."""
        d = state.pipeline_state
        return goal_distance(self._achieved(d), self._desired(d)) < self.distance_threshold

    # ---- mechanics -----------------------------------------------------------------------------------
    def ee_pos(self, d: mjx.Data) -> jax.Array:
        """End-effector (grip site) position in world coordinates."""
        return d.site_xpos[self._ee]

    def ee_vel(self, d: mjx.Data) -> jax.Array:
        """End-effector linear velocity (site Jacobian times joint velocities)."""
        jacp, _ = mjx.jac(self._m, d, d.site_xpos[self._ee], self._hand)
        return d.qvel @ jacp

    def ik_targets(self, d: mjx.Data, target: jax.Array) -> jax.Array:
        """Joint position targets that move the end effector to ``target``, gripper down (DLS IK)."""
        ee = d.site_xpos[self._ee]
        rot = d.site_xmat[self._ee].reshape(3, 3)
        jacp, jacr = mjx.jac(self._m, d, ee, self._hand)
        jac = jnp.concatenate([jacp[:7].T, jacr[:7].T], axis=0)  # [6, 7]
        err_rot = 0.5 * jnp.sum(jnp.cross(rot.T, self._rot_down.T), axis=0)
        err = jnp.concatenate([target - ee, self.rot_gain * err_rot])
        jjt = jac @ jac.T + self.ik_damping**2 * jnp.eye(6)
        pinv = jac.T @ jnp.linalg.inv(jjt)  # [7, 6]
        q = d.qpos[:7]
        null = (jnp.eye(7) - pinv @ jac) @ (self.null_gain * (jnp.asarray(NEUTRAL_Q) - q))
        return jnp.clip(q + pinv @ err + null, self.q_low, self.q_high)

    def joint_velocity_command(self, d: mjx.Data, target: jax.Array) -> jax.Array:
        """Joint velocities that reach the IK targets in one control period, scaled down as a whole (the
        direction of motion kept) so that no joint exceeds the Panda's speed limit."""
        qdot = (self.ik_targets(d, target) - d.qpos[:7]) / CTRL_DT
        return qdot * jnp.minimum(1.0, MAX_JOINT_SPEED / jnp.max(jnp.abs(qdot)))

    def _refresh(self, d: mjx.Data) -> mjx.Data:
        """Positions, frames and com quantities of the current qpos (mjx.step leaves them one step old)."""
        return mjx.com_pos(self._m, mjx.kinematics(self._m, d))

    def object_pos(self, d: mjx.Data) -> jax.Array:
        """[n_objects, 3] cube centres."""
        return d.xpos[jnp.array(self._obj_body, jnp.int32)] if self.n_objects else jnp.zeros((0, 3))

    def _desired(self, d: mjx.Data) -> jax.Array:
        return d.mocap_pos[jnp.array(self._mocap)].reshape(-1)

    def _achieved(self, d: mjx.Data) -> jax.Array:
        if self.n_objects == 0:
            return d.site_xpos[self._ee]
        return self.object_pos(d).reshape(-1)

    def _observation(self, d: mjx.Data) -> jax.Array:
        parts = [d.site_xpos[self._ee], self.ee_vel(d)]
        for i in range(self.n_objects):
            qa, va = self._obj_qadr[i], self._obj_vadr[i]
            quat = d.qpos[qa + 3 : qa + 7]
            rot = d.xmat[self._obj_body[i]]
            parts += [
                d.qpos[qa : qa + 3],
                quat_to_euler(quat),
                d.qvel[va : va + 3],
                rot @ d.qvel[va + 3 : va + 6],
            ]
        return jnp.concatenate(parts)

    def _make_state(
        self, d: mjx.Data, reward: jax.Array, done: jax.Array, info: dict | None = None, metrics: dict | None = None
    ) -> State:
        """The State of ``d``. The env's own ``info`` keys (goals, ``is_success``) are written over a copy of
        the incoming ``info``, so keys that wrappers added (brax's ``steps``, ``truncation``, ``first_obs``,
        ``first_pipeline_state``, ...) pass through unchanged and the pytree keeps its structure across
        steps, as ``lax.scan`` carries need."""
        achieved, desired = self._achieved(d), self._desired(d)
        obs = jnp.concatenate([self._observation(d), achieved, desired])
        own = {
            "achieved_goal": achieved,
            "desired_goal": desired,
            "is_success": self.goal_success(achieved, desired).astype(jnp.float32),
        }
        info = {**(info or {}), **own}
        return State(pipeline_state=d, obs=obs, reward=reward, done=done, metrics=dict(metrics or {}), info=info)

    # ---- sampling (panda-gym ranges) -----------------------------------------------------------------
    def _sample_objects(self, key: jax.Array) -> jax.Array:
        return jnp.zeros((self.n_objects, 3))

    def _sample_goals(self, key: jax.Array, objects: jax.Array) -> jax.Array:
        raise NotImplementedError

    # ---- rendering (optional, needs a GL context) ------------------------------------------------------
    def render(
        self, trajectory: list[State] | State, height: int = 240, width: int = 320, camera: str | int = -1
    ) -> list[np.ndarray]:
        """RGB frames of a list of (unbatched) states, or of a State whose leaves have a leading time axis.

        Uses ``mujoco.Renderer`` (set ``MUJOCO_GL=egl`` headless); raises if no GL context exists.
        """
        if isinstance(trajectory, State):
            n = int(trajectory.obs.shape[0])
            trajectory = [jax.tree.map(lambda x, i=i: x[i], trajectory) for i in range(n)]
        renderer = mujoco.Renderer(self.mj_model, height=height, width=width)
        data = mujoco.MjData(self.mj_model)
        frames = []
        for s in trajectory:
            d = s.pipeline_state
            data.qpos[:] = np.asarray(d.qpos)
            data.qvel[:] = np.asarray(d.qvel)
            data.mocap_pos[:] = np.asarray(d.mocap_pos)
            mujoco.mj_forward(self.mj_model, data)
            renderer.update_scene(data, camera=camera)
            frames.append(renderer.render().copy())
        renderer.close()
        return frames


def sample_separated(
    key: jax.Array,
    n: int,
    low: jax.Array,
    high: jax.Array,
    min_dist: float,
    avoid: jax.Array | None = None,
    tries: int = 16,
) -> jax.Array:
    """n points ~ U(low, high), pairwise >= min_dist apart and from ``avoid`` (static-shape rejection).

    Each point takes the first of ``tries`` candidates that is far enough (the last one if none is, which
    happens with negligible probability for the ranges used here).
    """
    placed = jnp.zeros((0, low.shape[-1])) if avoid is None else avoid
    out = []
    for k in jax.random.split(key, n):
        cand = jax.random.uniform(k, (tries, low.shape[-1]), minval=low, maxval=high)
        if placed.shape[0]:
            dist = jnp.linalg.norm(cand[:, None, :2] - placed[None, :, :2], axis=-1).min(axis=1)
            ok = dist >= min_dist
            idx = jnp.where(ok.any(), jnp.argmax(ok), tries - 1)
        else:
            idx = 0
        p = cand[idx]
        out.append(p)
        placed = jnp.concatenate([placed, p[None]])
    return jnp.stack(out)
