"""MJX Panda envs (model, IK control, semantics, labels, vmap) and the DDPG + HER learner (CPU smoke).

MJX compiles are slow on CPU: each env class is compiled once per session (vmapped reset / step over a
batch of 2), and every test reuses those functions. MJX also steps slowly on CPU (about 15 ms per physics
step beside another test process), so Reach steps at 8 ms (5 substeps per 40 ms control step, the control
step of the default's 20 x 2 ms): its tests are about the arm's control, limits, labels, rewards and resets,
which the physics step does not change. Push keeps the default (at 8 ms a pushed cube tips), and the
default itself is checked without a compile (``test_physics_options_set_the_model_and_reject_bad_values``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs.base import State

from envs_jax import registry
from envs_jax.panda.base import DEFAULT_SUBSTEPS, NEUTRAL_Q, load_model
from envs_jax.panda.push import PandaPush
from envs_jax.panda.push2 import MIN_SEPARATION, PandaPush2
from envs_jax.panda.reach import GOAL_HIGH, GOAL_LOW, PandaReach
from envs_jax.panda.scripted import scripted_push_action
from lsts_jax.agents import ddpg_her
from lsts_jax.agents.replay import Episodes, add_episodes, init_buffer, sample_her

B = 2
TEST_SUBSTEPS = 5  # 8 ms physics steps for the Reach fixture (module docstring)


class Compiled:
    """Batched (leading axis B) reset / step / labels of one env, compiled once.

    The batch runs through ``lax.map`` (a loop over the unbatched function): on CPU, XLA runs vmapped MJX
    ~30x slower than a loop. ``vmap`` itself is checked once, in ``test_step_works_under_vmap``.
    """

    def __init__(self, env):
        self.env = env
        batched = lambda f: jax.jit(lambda *xs: jax.lax.map(lambda x: f(*x), xs))
        self.reset = batched(env.reset)
        self.reset_with = batched(env.reset_with)
        self.step = batched(env.step)
        self.labels = batched(env.labels)


@pytest.fixture(scope="session")
def reach():
    return Compiled(PandaReach(n_substeps=TEST_SUBSTEPS))


@pytest.fixture(scope="session")
def push():
    return Compiled(PandaPush())  # at 8 ms a pushed cube tips (test_scripted_push_gives_pushed_proposition)


@pytest.fixture(scope="session")
def push2():
    return Compiled(PandaPush2())


def keys(seed: int, n: int = B) -> jax.Array:
    return jax.random.split(jax.random.PRNGKey(seed), n)


# ---- model -------------------------------------------------------------------------------------------
def test_models_compile_offline_with_primitive_geometry():
    for scene, nq in (("reach", 7), ("push", 14), ("push2", 21)):
        m = load_model(scene)
        assert (m.nq, m.nu) == (nq, 7)
        assert m.nmesh == 0
        allowed = {
            int(g)
            for g in (
                mujoco.mjtGeom.mjGEOM_PLANE,
                mujoco.mjtGeom.mjGEOM_BOX,
                mujoco.mjtGeom.mjGEOM_CAPSULE,
                mujoco.mjtGeom.mjGEOM_SPHERE,
            )
        }
        assert {int(t) for t in np.unique(m.geom_type)} <= allowed
        # published joint limits
        np.testing.assert_allclose(m.jnt_range[3], [-3.0718, -0.0698])
        np.testing.assert_allclose(m.jnt_range[5], [-0.0175, 3.7525])
    with pytest.raises(ValueError, match="allowed"):
        load_model("nope")


def test_physics_options_set_the_model_and_reject_bad_values():
    env = PandaReach(n_substeps=5, solver_iterations=12)  # no MJX compile: only the host model is read
    assert (env.mj_model.opt.timestep, env.mj_model.opt.iterations) == (0.008, 12)
    default = PandaReach()
    assert default.mj_model.opt.iterations == 4  # the MJCF's
    # the default physics step is panda-gym's 2 ms (at 8 ms a placed cube slides out of its target)
    assert default.n_substeps == DEFAULT_SUBSTEPS == 20 and default.mj_model.opt.timestep == pytest.approx(0.002)
    assert PandaPush2().n_substeps == 20
    with pytest.raises(ValueError, match="solver_iterations must be >= 1"):
        PandaReach(solver_iterations=0)
    with pytest.raises(ValueError, match="n_substeps must be >= 1"):
        PandaReach(n_substeps=0)


def test_neutral_pose_matches_panda_gym_and_points_down(reach):
    s = reach.reset(keys(0))
    np.testing.assert_allclose(s.pipeline_state.qpos[0], NEUTRAL_Q, atol=1e-6)
    ee = np.asarray(s.obs[0, :3])
    np.testing.assert_allclose(ee, [0.0384, 0.0, 0.1974], atol=2e-3)  # panda-gym's initial ee position
    rot = np.asarray(s.pipeline_state.site_xmat[0, reach.env._ee]).reshape(3, 3)
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=1e-3)


def test_registry_and_api(reach):
    env, params = registry.make("panda_reach")
    assert isinstance(env, PandaReach) and params is None
    assert env.observation_size == 12 and env.action_size == 3 and env.propositions == ("reached",)
    assert PandaPush().observation_size == 18 + 6 and PandaPush2().observation_size == 30 + 12
    assert PandaPush2.default_spec == "(p1 ; p2) | (p2 ; p1)"


# ---- reach -------------------------------------------------------------------------------------------
def test_reach_reset_distribution_in_panda_gym_range(reach):
    goals = jax.jit(jax.vmap(lambda k: reach.env._sample_goals(k, None)))(keys(1, 2000))[:, 0]
    assert np.all(goals >= np.asarray(GOAL_LOW) - 1e-6) and np.all(goals <= np.asarray(GOAL_HIGH) + 1e-6)
    np.testing.assert_allclose(goals.mean(0), (np.asarray(GOAL_LOW) + np.asarray(GOAL_HIGH)) / 2, atol=0.02)
    s = reach.reset(keys(2))
    sl = reach.env.goal_slices
    np.testing.assert_array_equal(s.obs[:, sl["desired_goal"]], s.info["desired_goal"])
    np.testing.assert_array_equal(s.obs[:, sl["achieved_goal"]], s.obs[:, :3])
    assert not np.allclose(s.info["desired_goal"][0], s.info["desired_goal"][1])  # vmapped keys differ


def test_scripted_reach_succeeds_with_sparse_reward(reach):
    s = reach.reset(keys(3))
    rewards, dones, labels = [], [], []
    for _ in range(50):
        a = jnp.clip((s.info["desired_goal"] - s.obs[:, :3]) / 0.05, -1.0, 1.0)
        s = reach.step(s, a)
        rewards.append(np.asarray(s.reward))
        dones.append(np.asarray(s.done))
        labels.append(np.asarray(reach.labels(s))[:, 0])
    rewards, dones, labels = map(np.stack, (rewards, dones, labels))
    assert set(np.unique(rewards)) <= {-1.0, 0.0}
    assert rewards[0].tolist() == [-1.0, -1.0]
    assert np.all(rewards[-1] == 0.0) and np.all(dones[-1] == 1.0)
    np.testing.assert_array_equal(labels, rewards == 0.0)
    np.testing.assert_array_equal(dones, rewards == 0.0)
    dist = np.linalg.norm(s.info["desired_goal"] - s.obs[:, :3], axis=-1)
    assert np.all(dist < 0.05)
    # the ee moves at most ~5 cm per 0.04 s step
    assert np.all(np.abs(s.obs[:, 3:6]) < 0.05 / 0.04 * 1.3)


@pytest.mark.slow  # a vmapped MJX compile of its own: over 30 s on a 2-core CPU (vmap of a batch: test_panda_brax_wrap)
def test_step_works_under_vmap():
    """vmap of the step equals the batched step (a property of the step, not of its physics step: at 8 ms,
    a quarter of the default's CPU time)."""
    reach = Compiled(PandaReach(n_substeps=5))
    s = reach.reset(keys(11))
    a = jnp.array([[1.0, -0.5, 0.3], [-0.2, 0.8, -1.0]])
    vs = jax.jit(jax.vmap(reach.env.step))(s, a)
    ms = reach.step(s, a)
    np.testing.assert_allclose(vs.obs, ms.obs, atol=1e-4)
    np.testing.assert_allclose(vs.reward, ms.reward)
    assert not np.allclose(vs.obs[0], vs.obs[1])


def test_joint_limits_respected_under_extreme_actions(reach):
    """Down onto the table (the gripper stops just above it within about 15 steps), then up and back until a
    joint is at its limit (about 35 steps on): the joints never leave their range."""
    s = reach.reset(keys(4))
    lo, hi = np.asarray(reach.env.q_low), np.asarray(reach.env.q_high)
    margin = np.inf
    for a, steps in (([1.0, 1.0, -1.0], 40), ([-1.0, 0.0, 1.0], 40)):
        act = jnp.broadcast_to(jnp.asarray(a), (B, 3))
        for _ in range(steps):
            s = reach.step(s, act)
            q = np.asarray(s.pipeline_state.qpos[:, :7])
            assert np.all(q >= lo - 1e-3) and np.all(q <= hi + 1e-3)
            margin = min(margin, float(np.minimum(q - lo, hi - q).min()))
        assert np.all(np.isfinite(np.asarray(s.obs)))
        assert np.all(np.asarray(s.obs[:, 2]) > -0.01)  # never below the table top
    assert margin < 0.01  # a limit was reached, so the clamp was exercised


# ---- push --------------------------------------------------------------------------------------------
def test_push_reset_distribution_in_panda_gym_range(push):
    obj = jax.vmap(push.env._sample_objects)(keys(5, 2000))[:, 0]
    goal = jax.vmap(lambda k: push.env._sample_goals(k, None))(keys(6, 2000))[:, 0]
    for x in (obj, goal):
        assert np.all(np.abs(x[:, :2]) <= 0.15 + 1e-6) and np.allclose(x[:, 2], 0.02)
        assert np.abs(x[:, :2]).max() > 0.14  # spans the range
    s = push.reset(keys(7))
    assert s.obs.shape == (B, 24)
    np.testing.assert_allclose(s.obs[:, 6:9], s.info["achieved_goal"], atol=1e-6)


def test_scripted_push_gives_pushed_proposition(push):
    objects = jnp.array([[[-0.06, 0.05, 0.02]], [[0.05, -0.06, 0.02]]])
    goals = jnp.array([[[0.07, 0.05, 0.02]], [[0.05, 0.07, 0.02]]])
    s = push.reset_with(objects, goals)
    assert not np.any(push.labels(s))
    ever = np.zeros(B, bool)
    for _ in range(20):  # both cubes reach their targets within about 12 steps
        s = push.step(s, scripted_push_action(s.obs[:, :3], s.obs[:, 6:9], s.info["desired_goal"]))
        lab = np.asarray(push.labels(s))[:, 0]
        np.testing.assert_array_equal(lab, np.asarray(s.reward) == 0.0)
        ever |= lab
    assert ever.all(), np.asarray(s.obs[:, 6:9])
    assert np.all(np.abs(np.asarray(s.obs[:, 8]) - 0.02) < 0.01)  # the cube stayed on the table


# ---- push2 -------------------------------------------------------------------------------------------
def test_push2_reset_separation_and_no_proposition_at_start(push2):
    s = push2.reset(keys(8, B))
    assert not np.any(push2.labels(s))
    # the layout is checked on the sampling functions directly (no extra MJX compile)
    objs = jax.vmap(push2.env._sample_objects)(keys(9, 500))
    goals = jax.vmap(push2.env._sample_goals)(keys(10, 500), objs)
    pts = jnp.concatenate([objs, goals], 1)[..., :2]  # [500, 4, 2]
    d = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1) + np.eye(4) * 9
    # cubes apart, targets apart and away from both cubes
    assert (d.min(axis=(1, 2)) >= MIN_SEPARATION - 1e-6).mean() > 0.99
    assert np.all(np.abs(pts) <= 0.15 + 1e-6)


def test_push2_labels_and_edge_goal(push2):
    env = push2.env
    cubes = jnp.array([[[0.0, 0.1, 0.02], [0.0, -0.1, 0.02]], [[0.1, 0.1, 0.02], [-0.1, -0.1, 0.02]]])
    targets = jnp.array([[[0.0, 0.13, 0.02], [0.1, -0.1, 0.02]], [[-0.1, 0.1, 0.02], [-0.1, -0.07, 0.02]]])
    s = push2.reset_with(cubes, targets)
    np.testing.assert_array_equal(push2.labels(s), [[True, False], [False, True]])
    np.testing.assert_array_equal(
        env.goal_success(s.info["achieved_goal"], s.info["desired_goal"]), [False, False]
    )
    for i in (0, 1):
        a, d = jax.vmap(lambda st, i=i: env.edge_goal(st, i))(s)
        np.testing.assert_allclose(a, cubes[:, i], atol=1e-6)
        np.testing.assert_allclose(d, targets[:, i], atol=1e-6)
        np.testing.assert_array_equal(env.compute_reward(a, d) == 0.0, push2.labels(s)[:, i])
    # a traced, per-sample edge index
    a, d = env.edge_goal_from_goals(s.info["achieved_goal"], s.info["desired_goal"], jnp.array([1, 0]))
    np.testing.assert_allclose(a, jnp.stack([cubes[0, 1], cubes[1, 0]]), atol=1e-6)
    np.testing.assert_allclose(d, jnp.stack([targets[0, 1], targets[1, 0]]), atol=1e-6)
    # the edge context of cube i is the other cube's target, for a traced index too
    for i in (0, 1):
        np.testing.assert_allclose(env.edge_context_from_goals(s.info["desired_goal"], i), targets[:, 1 - i],
                                   atol=1e-6)
    c = env.edge_context_from_goals(s.info["desired_goal"], jnp.array([1, 0]))
    np.testing.assert_allclose(c, jnp.stack([targets[0, 0], targets[1, 1]]), atol=1e-6)
    sl = env.goal_slices
    assert (sl["observation"].stop, sl["desired_goal"].stop) == (30, 42)


def test_push2_sketch_draws_the_cubes_and_fills_the_held_target(push2):
    """The GL-free picture (envs_jax.panda.sketch): cube 1 on its target fills the red ring, cube 2 on its
    target the blue one (same states as above: env 0 has p1, env 1 has p2)."""
    from envs_jax.panda.sketch import sketch_frames

    cubes = jnp.array([[[0.0, 0.1, 0.02], [0.0, -0.1, 0.02]], [[0.1, 0.1, 0.02], [-0.1, -0.1, 0.02]]])
    targets = jnp.array([[[0.0, 0.13, 0.02], [0.1, -0.1, 0.02]], [[-0.1, 0.1, 0.02], [-0.1, -0.07, 0.02]]])
    s = push2.reset_with(cubes, targets)
    states = [jax.tree.map(lambda x, i=i: x[i], s) for i in range(2)]
    frames = sketch_frames(push2.env, states)
    assert len(frames) == 2 and frames[0].shape == frames[1].shape and frames[0].shape[2] == 3

    def near(frame, rgb):  # pixels of one matplotlib colour, ring or filling
        return int((np.abs(frame.astype(int) - np.array(rgb)).sum(-1) < 60).sum())

    red, blue = (214, 39, 40), (31, 119, 180)
    assert near(frames[0], red) > 0 and near(frames[0], blue) > 0  # both cubes drawn
    pale = lambda c: tuple(int(217 - 0.35 * (217 - v)) for v in c)  # a filled ring: alpha 0.35 on the table
    assert near(frames[0], pale(red)) > near(frames[1], pale(red))
    assert near(frames[1], pale(blue)) > near(frames[0], pale(blue))


@pytest.mark.slow
def test_push2_scripted_push_gives_only_p1(push2):
    cubes = jnp.array([[[-0.06, 0.06, 0.02], [0.05, -0.08, 0.02]]] * B)
    targets = jnp.array([[[0.07, 0.06, 0.02], [-0.1, -0.1, 0.02]]] * B)
    s = push2.reset_with(cubes, targets)
    ever = np.zeros((B, 2), bool)
    for _ in range(50):
        a, d = push2.env.edge_goal_from_goals(s.info["achieved_goal"], s.info["desired_goal"], 0)
        s = push2.step(s, scripted_push_action(s.obs[:, :3], a, d))
        ever |= np.asarray(push2.labels(s))
    assert ever[:, 0].all() and not ever[:, 1].any()


# ---- DDPG + HER --------------------------------------------------------------------------------------
class PointGoal:
    """A 2-D point driven to a goal: the smallest env with the Panda envs' goal layout (fast to compile)."""

    obs_dim, goal_size, action_size, episode_length = 2, 2, 2, 20
    goal_slices = {"observation": slice(0, 2), "achieved_goal": slice(2, 4), "desired_goal": slice(4, 6)}

    def compute_reward(self, achieved, desired):
        return (jnp.linalg.norm(achieved - desired, axis=-1) < 0.1).astype(jnp.float32) - 1.0

    def _state(self, p, g):
        r = self.compute_reward(p, g)
        return State(
            pipeline_state=None,
            obs=jnp.concatenate([p, p, g]),
            reward=r,
            done=r + 1.0,
            info={"is_success": r + 1.0},
        )

    def reset(self, key):
        p, g = jax.random.uniform(key, (2, 2), minval=-1.0, maxval=1.0)
        return self._state(p, g)

    def step(self, s, a):
        return self._state(jnp.clip(s.obs[:2] + 0.15 * jnp.clip(a, -1.0, 1.0), -1.0, 1.0), s.obs[4:])


SMALL = ddpg_her.DDPGHERConfig(
    hidden=(64, 64),
    batch_size=128,
    num_envs=8,
    n_batches=20,
    num_cycles=150,
    eval_envs=32,
    eval_every=10,
    buffer_episodes=500,
)


def test_ddpg_her_smoke_learns_point_goal():
    _, metrics = ddpg_her.train(PointGoal(), SMALL, jax.random.PRNGKey(0))
    ev = np.asarray(metrics["eval_success"])
    ev = ev[~np.isnan(ev)]
    assert ev[0] < 0.2 and ev[-5:].mean() > 0.5, ev
    steps = np.asarray(metrics["env_steps"])
    assert steps[-1] == SMALL.num_cycles * SMALL.num_envs * PointGoal.episode_length


def test_config_validation():
    with pytest.raises(ValueError, match="ddpg.polyak"):
        ddpg_her.DDPGHERConfig(polyak=1.5)
    with pytest.raises(ValueError, match="ddpg.batch_size"):
        ddpg_her.DDPGHERConfig(batch_size=0)
    with pytest.raises(ValueError, match="ddpg.hidden"):
        ddpg_her.DDPGHERConfig(hidden=())


def _episodes(key, m, t=5, o=3, g=2, a=2):
    k = jax.random.split(key, 4)
    return Episodes(
        obs=jax.random.normal(k[0], (m, t + 1, o)),
        ag=jax.random.normal(k[1], (m, t + 1, g)),
        goal=jax.random.normal(k[2], (m, g)),
        act=jax.random.uniform(k[3], (m, t, a), minval=-1),
    )


def test_replay_ring_and_her_relabelling():
    buf = init_buffer(num_edges=2, capacity=3, episode_length=5, obs_size=3, goal_size=2, act_size=2)
    eps = _episodes(jax.random.PRNGKey(0), 4)
    add = jax.jit(add_episodes)
    buf = add(buf, eps, jnp.array([0, 0, 0, 1]), jnp.array([True, True, True, True]))
    assert buf.size.tolist() == [3, 1] and buf.ptr.tolist() == [0, 1]
    np.testing.assert_array_equal(buf.obs[1, 0], eps.obs[3])
    buf2 = add_episodes(
        buf, _episodes(jax.random.PRNGKey(1), 2), edge=jnp.array([0, 1]), valid=jnp.array([True, False])
    )
    assert buf2.size.tolist() == [3, 1] and buf2.ptr.tolist() == [1, 1]  # ring wrapped; invalid dropped
    np.testing.assert_array_equal(buf2.obs[1], buf.obs[1])
    reward_fn = lambda a, g: -(jnp.linalg.norm(a - g, axis=-1) > 0.05).astype(jnp.float32)
    sample = jax.jit(sample_her, static_argnums=(2, 3, 4))
    b = sample(buf, jax.random.PRNGKey(2), 512, 1.0, reward_fn)
    # with future_p = 1 every goal is a later achieved goal of the same edge's episodes
    ags = np.asarray(buf.ag[0, :, 1:]).reshape(-1, 2)
    d = np.linalg.norm(np.asarray(b.goal[0])[:, None] - ags[None], axis=-1).min(1)
    assert np.all(d < 1e-6)
    np.testing.assert_array_equal(b.valid, [True, True])
    assert (np.asarray(b.reward[0]) == 0.0).any()  # the t+1 = future cases get reward 0
    b0 = sample(buf, jax.random.PRNGKey(2), 64, 0.0, reward_fn)
    goals = np.asarray(buf.goal[0])
    assert np.all(np.linalg.norm(np.asarray(b0.goal[0])[:, None] - goals[None], axis=-1).min(1) < 1e-6)


def test_her_reward_is_a_failure_where_the_constraints_break():
    """keep[t] False (e.g. a cube placed earlier knocked off its target): the transition into state t has
    reward -1 whatever the (relabelled) goal; everything else is untouched. Without keep: all True."""
    buf = init_buffer(num_edges=1, capacity=2, episode_length=5, obs_size=3, goal_size=2, act_size=2)
    assert buf.keep.shape == (1, 2, 6) and bool(buf.keep.all())
    eps = _episodes(jax.random.PRNGKey(0), 2)
    keep = np.ones((2, 6), bool)
    keep[:, 4:] = False  # the constraint breaks in state 4 and stays broken
    buf = jax.jit(add_episodes)(buf, eps.replace(keep=jnp.asarray(keep)), jnp.zeros(2, jnp.int32))
    np.testing.assert_array_equal(buf.keep[0], keep)
    reward_fn = lambda a, g: jnp.zeros(a.shape[:-1])  # every goal "reached": only keep can make it -1
    sample = jax.jit(sample_her, static_argnums=(2, 3, 4))
    b = sample(buf, jax.random.PRNGKey(1), 512, 0.8, reward_fn)
    obs = np.asarray(buf.obs[0])  # find each sample's t from its next_obs
    nxt = np.asarray(b.next_obs[0])
    t_next = np.array([np.argwhere(np.all(obs == x, -1))[0, 1] for x in nxt])
    r = np.asarray(b.reward[0])
    np.testing.assert_array_equal(r, np.where(t_next >= 4, -1.0, 0.0))
    assert set(t_next.tolist()) == {1, 2, 3, 4, 5}
    plain = jax.jit(add_episodes)(init_buffer(1, 2, 5, 3, 2, 2), eps, jnp.zeros(2, jnp.int32))
    assert bool(plain.keep.all())
    assert float(sample(plain, jax.random.PRNGKey(1), 64, 0.8, reward_fn).reward.min()) == 0.0


def test_update_leaves_edges_without_data_identical():
    cfg = ddpg_her.DDPGHERConfig(hidden=(16,), batch_size=8, n_batches=2)
    st = ddpg_her.init(jax.random.PRNGKey(0), 3, 2, 2, 2, cfg)
    buf = init_buffer(2, 4, 5, 3, 2, 2)
    eps = _episodes(jax.random.PRNGKey(1), 2)
    buf = jax.jit(add_episodes)(buf, eps, jnp.zeros(2, jnp.int32))
    st = jax.jit(ddpg_her.update_normalizers)(st, eps, jnp.zeros(2, jnp.int32))
    learn = jax.jit(ddpg_her.learn, static_argnums=3)
    new, metrics = learn(st, buf, jax.random.PRNGKey(2), PointGoal().compute_reward)
    for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
        old_l, new_l = jax.tree.leaves(getattr(st, name)), jax.tree.leaves(getattr(new, name))
        assert all(np.array_equal(o[1], n[1]) for o, n in zip(old_l, new_l, strict=True)), name
        if name != "actor_opt" and name != "critic_opt":
            assert any(not np.array_equal(o[0], n[0]) for o, n in zip(old_l, new_l, strict=True)), name
    assert new.updates.tolist() == [2, 0]
    assert np.isnan(metrics["critic_loss"][1]) and np.isfinite(metrics["critic_loss"][0])
    assert float(st.obs_norm.count[0]) == 2 * 6 and float(st.obs_norm.count[1]) == 0.0
    # acting: per-sample edges, deterministic without exploration, in [-1, 1] with it
    obs = jnp.ones((4, 5))
    act = jax.jit(ddpg_her.act)
    a = act(new, obs, jnp.array([0, 1, 0, 1]), jax.random.PRNGKey(3), False)
    np.testing.assert_allclose(a[0], a[2])
    np.testing.assert_allclose(a[1], a[3])
    assert not np.allclose(a[0], a[1])
    ax = act(new, jnp.ones((256, 5)), jnp.zeros(256, jnp.int32), jax.random.PRNGKey(4), True)
    assert np.all(np.abs(ax) <= 1.0) and np.std(np.asarray(ax)) > 0.1


def test_target_every_syncs_inside_the_cycle():
    """target_every >= n_batches is the per-cycle sync (bit-identical to 0); a smaller one syncs more often,
    and a remainder gets the cycle's last sync."""
    base = ddpg_her.DDPGHERConfig(hidden=(16,), batch_size=8, n_batches=4)
    st = ddpg_her.init(jax.random.PRNGKey(0), 3, 2, 2, 1, base)
    buf = init_buffer(1, 4, 5, 3, 2, 2)
    eps = _episodes(jax.random.PRNGKey(1), 2)
    buf = add_episodes(buf, eps, jnp.zeros(2, jnp.int32))
    st = ddpg_her.update_normalizers(st, eps, jnp.zeros(2, jnp.int32))
    reward = PointGoal().compute_reward

    def learn(**kw):
        cfg = dataclasses.replace(base, **kw)
        return ddpg_her.learn(st.replace(config=cfg), buf, jax.random.PRNGKey(2), reward)[0]

    runs = {every: learn(target_every=every) for every in (0, 4, 40, 2, 1)}
    leaves = lambda s: jax.tree.leaves((s.actor, s.critic, s.actor_target, s.critic_target))
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b), strict=True))
    assert same(runs[0], runs[4]) and same(runs[0], runs[40])
    assert ddpg_her.DDPGHERConfig().target_every == 40  # baselines' 40 steps per sync, also when scaled
    # more syncs move the targets further towards the (trained) main networks
    gap = lambda s: sum(float(jnp.sum(jnp.square(t - m))) for t, m in zip(
        jax.tree.leaves(s.critic_target), jax.tree.leaves(s.critic), strict=True))
    moved = lambda s: sum(float(jnp.sum(jnp.square(t - o))) for t, o in zip(
        jax.tree.leaves(s.critic_target), jax.tree.leaves(st.critic_target), strict=True))
    assert moved(runs[1]) > moved(runs[2]) > moved(runs[4]) > 0.0
    assert gap(runs[1]) < gap(runs[4])
    assert runs[1].updates.tolist() == [4]
    # 5 steps every 2: syncs after steps 2, 4 and 5 (the remainder), the same main-network steps as 0
    r5, r0 = learn(n_batches=5, target_every=2), learn(n_batches=5, target_every=0)
    assert r5.updates.tolist() == [5]
    assert not same(r5, r0) and moved(r5) > moved(r0)
    with pytest.raises(ValueError, match="ddpg.target_every"):
        ddpg_her.DDPGHERConfig(target_every=-1)
