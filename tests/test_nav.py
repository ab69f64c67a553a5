"""Nav (TurtleBot-style) environment: kinematics, walls, keys, lava, goal, labels, camera, batching."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

from envs_jax.core import LabelledEnv, NodeStartEnv
from envs_jax.nav.nav import (
    BACKWARD,
    DROP,
    FORWARD,
    LAYOUTS,
    LEFT,
    PICKUP,
    RAY_CLASSES,
    RIGHT,
    EnvState,
    Layout,
    Nav,
)
from envs_jax.registry import make

FAR = ((2.8, 2.8), (2.8, 0.2))  # keys parked out of the way


def state(pos, heading, keys=FAR, carrying=0, time=0) -> EnvState:
    return EnvState(
        time=jnp.int32(time),
        pos=jnp.asarray(pos, jnp.float32),
        heading=jnp.float32(heading),
        key_pos=jnp.asarray(keys, jnp.float32),
        carrying=jnp.int32(carrying),
    )


@pytest.fixture(scope="module")
def env() -> Nav:
    """The long map: the mechanics and camera tests below place things by its coordinates."""
    return Nav(layout="long")


@pytest.fixture(scope="module")
def params(env):
    return env.default_params


@pytest.fixture(scope="module")
def step(env, params):
    """jit(step_env) without auto-reset, shared by every test (one compile)."""
    f = jax.jit(lambda s, a: env.step_env(jax.random.key(0), s, a, params))
    return lambda s, a: f(s, jnp.int32(a))


@pytest.fixture(scope="module")
def camera(env):
    return jax.jit(env.camera)


@pytest.fixture(scope="module")
def labels(env, params):
    return jax.jit(lambda s: env.labels(s, params))


def test_protocols_spaces_and_registry(env, params):
    assert isinstance(env, LabelledEnv) and isinstance(env, NodeStartEnv)
    assert env.propositions == ("Key1", "Key2", "Goal", "Lava")
    assert env.default_spec == "(Key1 | Key2) ; Goal ensuring !Lava"
    assert params.max_steps_in_episode == 500 and env.num_actions == 6
    assert env.action_space(params).n == 6
    obs, _ = env.reset(jax.random.key(0), params)
    assert obs.shape == env.observation_space(params).shape == (32 * 6 + 2,) and obs.dtype == jnp.float32
    senv, sparams = make("Nav-LSTS-v0", obs_mode="state")
    sobs, _ = senv.reset(jax.random.key(0), sparams)
    assert sobs.shape == senv.observation_space(sparams).shape == (11,)
    assert type(make("nav")[0]) is Nav
    with pytest.raises(ValueError, match="obs_mode.*camera, state"):
        Nav(obs_mode="pixels")


def test_layouts_default_compact_long_and_custom():
    """The default map is the compact one; ``layout="long"`` (``--env-set layout=long``) the first one."""
    from lsts_jax.config import parse_env_options

    assert Nav().layout == LAYOUTS["compact"] != LAYOUTS["long"] == Layout()
    assert make("nav")[0].layout == LAYOUTS["compact"]
    assert make("nav", **parse_env_options("nav", {"layout": "long"}))[0].layout == Layout()
    custom = Layout(start=(1.0, 1.0))
    assert Nav(layout=custom).layout is custom
    with pytest.raises(ValueError, match="layout='wide'.*compact, long"):
        Nav(layout="wide")


@pytest.mark.parametrize("k", [0, 3, 4, 9, 13])
def test_forward_and_backward_move_0p1_along_heading(step, k):
    heading = _wrap(k * math.pi / 8)
    s = state((1.5, 0.7), heading)
    _, s1, *_ = step(s, FORWARD)
    expected = np.array([1.5, 0.7]) + 0.1 * np.array([math.cos(heading), math.sin(heading)])
    np.testing.assert_allclose(s1.pos, expected, atol=1e-6)
    assert float(s1.heading) == pytest.approx(heading, abs=1e-6) and int(s1.time) == 1
    _, s2, *_ = step(s1, BACKWARD)
    np.testing.assert_allclose(s2.pos, [1.5, 0.7], atol=1e-6)


def test_rotations(step):
    s = state((1.5, 0.7), 0.0)
    _, s1, *_ = step(s, LEFT)
    _, s2, *_ = step(state((1.5, 0.7), 0.0), RIGHT)
    assert float(s1.heading) == pytest.approx(math.pi / 8, abs=1e-6)
    assert float(s2.heading) == pytest.approx(-math.pi / 8, abs=1e-6)
    np.testing.assert_array_equal(s1.pos, s.pos)
    for _ in range(16):  # a full turn comes back to the same heading (wrapped)
        s1 = step(s1, LEFT)[1]
    assert float(s1.heading) == pytest.approx(math.pi / 8, abs=1e-5)


@pytest.mark.parametrize(
    "pos,heading,action",
    [
        ((2.85, 0.7), 0.0, FORWARD),
        ((0.15, 0.7), 0.0, BACKWARD),
        ((1.5, 0.12), -math.pi / 2, FORWARD),
        ((1.0, 2.88), math.pi / 4, FORWARD),
    ],
)
def test_walls_block(step, pos, heading, action):
    _, s1, _, terminated, _ = step(state(pos, heading), action)
    np.testing.assert_array_equal(s1.pos, np.asarray(pos, np.float32))
    assert not bool(terminated)


def test_pickup_only_within_radius_and_drop(step, labels):
    near = state((1.5, 0.7), 0.0, keys=((1.5, 0.9), (2.8, 0.2)))  # key 1 at 0.2 m (radius 0.25)
    far = state((1.5, 0.6), 0.0, keys=((1.5, 0.9), (2.8, 0.2)))  # 0.3 m
    assert int(step(far, PICKUP)[1].carrying) == 0
    _, s, *_ = step(near, PICKUP)
    assert int(s.carrying) == 1 and list(np.asarray(labels(s))) == [True, False, False, False]
    # Only one key at a time: key 2 in reach now does not replace key 1.
    both = s.replace(key_pos=s.key_pos.at[1].set(jnp.array([1.6, 0.7])))
    assert int(step(both, PICKUP)[1].carrying) == 1
    # The carried key travels with the robot; drop leaves it where the robot stands.
    for _ in range(3):
        s = step(s, FORWARD)[1]
    np.testing.assert_allclose(s.key_pos[0], s.pos, atol=1e-6)
    _, s, *_ = step(s, DROP)
    assert int(s.carrying) == 0
    np.testing.assert_allclose(s.key_pos[0], [1.8, 0.7], atol=1e-5)
    s = step(s, BACKWARD)[1]
    np.testing.assert_allclose(s.key_pos[0], [1.8, 0.7], atol=1e-5)
    # The nearest of two keys in reach is taken.
    two = state((1.5, 0.7), 0.0, keys=((1.5, 0.9), (1.6, 0.7)))
    assert int(step(two, PICKUP)[1].carrying) == 2


def test_lava_ends_the_episode_with_zero_reward(env, params, step, labels):
    s = state((1.0, 1.3), math.pi / 2, carrying=1, keys=((1.0, 1.3), FAR[1]))
    _, s1, reward, terminated, info = step(s, FORWARD)
    assert bool(terminated) and float(reward) == 0.0 and float(info["discount"]) == 0.0
    assert list(np.asarray(labels(s1))) == [True, False, False, True]
    # The public step auto-resets after the lava step.
    _, s2, r2, term2, trunc2, _ = env.step(jax.random.key(1), s, FORWARD, params)
    assert bool(term2) and not bool(trunc2) and float(r2) == 0.0 and int(s2.time) == 0
    assert not bool(env.labels(s2, params)[3])


def test_goal_needs_a_key(step, labels, params):
    outside = (0.5, 2.25)  # goal box starts at y = 2.3
    _, s, reward, terminated, _ = step(state(outside, math.pi / 2, time=99), FORWARD)
    assert list(np.asarray(labels(s))) == [False, False, True, False]
    assert not bool(terminated) and float(reward) == 0.0
    _, s, reward, terminated, _ = step(
        state(outside, math.pi / 2, keys=(FAR[0], outside), carrying=2, time=99), 0
    )
    assert list(np.asarray(labels(s))) == [False, True, True, False] and bool(terminated)
    assert float(reward) == pytest.approx(1.0 - 0.9 * 100 / params.max_steps_in_episode)


def _pixel_of(env: Nav, offset: float) -> int:
    """The pixel whose ray is closest to ``offset`` radians left of the heading."""
    return int(np.argmin(np.abs(np.asarray(env._ray_offsets) - offset)))


def test_camera_sees_a_key_straight_ahead_in_the_central_pixels(env, camera):
    s = state((1.5, 0.5), math.pi / 2, keys=((1.5, 1.0), FAR[1]))
    cam = np.asarray(camera(s))
    cls = cam[:, :5].argmax(-1)
    key1 = RAY_CLASSES.index("key1")
    assert cls[15] == cls[16] == key1  # the two central pixels of 32
    hit = np.flatnonzero(cls == key1)
    assert set(hit) == set(range(hit.min(), hit.max() + 1)) and 15 - hit.min() == hit.max() - 16  # centred
    assert 2 <= len(hit) <= 10 and cls[0] != key1 and cls[31] != key1  # a 0.2 m disc at 0.5 m: ~23 deg
    assert cam[15, 5] == pytest.approx(1.0 / (1.0 + 0.4), abs=2e-3)  # near edge of the disc at 0.4 m
    # The same key 30 degrees to the left shows up left of centre, in the pixel of that angle.
    a = math.pi / 2 + math.radians(30)
    s = state((1.5, 0.5), math.pi / 2, keys=((1.5 + 0.6 * math.cos(a), 0.5 + 0.6 * math.sin(a)), FAR[1]))
    cls = np.asarray(camera(s))[:, :5].argmax(-1)
    assert cls[_pixel_of(env, math.radians(30))] == key1 and cls[15] != key1 and cls[16] != key1
    assert np.any(cls[:8] == key1) and not np.any(cls[16:] == key1)  # pixel 0 is the leftmost
    # Carried keys are not seen; key 2 has its own channel.
    s = state((1.5, 0.5), math.pi / 2, keys=((1.5, 0.8), (1.5, 1.0)), carrying=1)
    cls = np.asarray(camera(s))[:, :5].argmax(-1)
    assert cls[15] == RAY_CLASSES.index("key2") and not np.any(cls == key1)


def test_camera_sees_walls_lava_and_goal_at_the_right_distance(camera):
    far = ((2.8, 2.8), (2.8, 2.5))
    cam = np.asarray(camera(state((1.5, 0.5), -math.pi / 2, keys=far)))  # facing the bottom wall
    assert np.all(cam[:, 0] == 1.0)
    assert cam[16, 5] == pytest.approx(1.0 / 1.5, abs=2e-3)
    cam = np.asarray(camera(state((1.0, 0.8), math.pi / 2, keys=far)))  # lava starts at y = 1.35
    assert cam[16, 1] == 1.0 and cam[16, 5] == pytest.approx(1.0 / 1.55, abs=2e-3)
    cam = np.asarray(camera(state((0.5, 2.0), math.pi / 2, keys=far)))  # goal box starts at y = 2.3
    assert cam[16, 4] == 1.0 and cam[16, 5] == pytest.approx(1.0 / 1.3, abs=2e-3)
    cam = np.asarray(camera(state((0.5, 2.5), math.pi / 2, keys=far)))  # inside the goal: not occluding
    assert cam[16, 0] == 1.0 and cam[16, 5] == pytest.approx(1.0 / 1.5, abs=2e-3)


def test_observation_vectors(env, params):
    s = state((1.5, 0.5), math.pi / 2, keys=((1.5, 1.0), (2.6, 1.5)), carrying=2)
    obs = np.asarray(env.get_obs(s, params))
    np.testing.assert_array_equal(obs[-2:], [0.0, 1.0])
    np.testing.assert_allclose(obs[:-2].reshape(32, 6), env.camera(s))
    sobs = np.asarray(Nav(obs_mode="state").get_obs(s, params))
    np.testing.assert_allclose(sobs, [0.5, 1 / 6, 0, 1, 0, 0, 1, 0.5, 1 / 3, 2.6 / 3, 0.5], atol=1e-6)


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_reset_and_reset_to_props(layout, params):
    env = Nav(layout=layout)
    lay = env.layout
    obs, s = env.reset(jax.random.key(3), params)
    assert np.all(np.abs(np.asarray(s.pos) - lay.start) <= 0.1 + 1e-6) and int(s.carrying) == 0
    np.testing.assert_allclose(s.heading, lay.start_heading, atol=1e-6)
    seen = jnp.array([[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [1, 0, 1, 0], [0, 1, 1, 0]], bool)
    keys = jax.random.split(jax.random.key(4), len(seen))
    obs, s = jax.jit(jax.vmap(lambda k, q: env.reset_to_props(k, params, q)))(keys, seen)
    assert obs.shape == (5, env.obs_dim)
    lab = np.asarray(jax.vmap(lambda x: env.labels(x, params))(s))
    np.testing.assert_array_equal(lab, np.asarray(seen))  # exactly the seen propositions hold
    np.testing.assert_array_equal(s.carrying, [0, 1, 2, 1, 2])
    goal = ((lay.goal[0] + lay.goal[2]) / 2, (lay.goal[1] + lay.goal[3]) / 2)
    anchors = np.array([lay.start, lay.keys[0], lay.keys[1], goal, goal])
    assert np.all(np.abs(np.asarray(s.pos) - anchors) <= 0.1 + 1e-6)
    np.testing.assert_allclose(s.key_pos[1, 0], s.pos[1], atol=1e-6)  # carried key on the robot
    np.testing.assert_allclose(s.key_pos[1, 1], lay.keys[1], atol=1e-6)  # the other one where it started
    assert np.all(np.asarray(s.time) == 0)


def test_jit_vmap_1024_and_scan(env, params):
    n, steps = 1024, 40
    rp = params.replace(random_heading=True)
    reset = jax.vmap(env.reset, in_axes=(0, None))
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    @jax.jit
    def rollout(key):
        k0, k1 = jax.random.split(key)
        obs, s = reset(jax.random.split(k0, n), rp)

        def body(carry, k):
            s, _ = carry
            ka, ks = jax.random.split(k)
            a = jax.random.randint(ka, (n,), 0, env.num_actions)
            obs, s, r, term, trunc, _ = vstep(jax.random.split(ks, n), s, a, rp)
            return (s, obs), (s.pos, r, term, jax.vmap(lambda x: env.labels(x, rp))(s))

        (s, obs), traj = jax.lax.scan(body, (s, obs), jax.random.split(k1, steps))
        return obs, s, traj

    obs, s, (pos, r, term, lab) = rollout(jax.random.key(0))
    assert obs.shape == (n, env.obs_dim) and pos.shape == (steps, n, 2) and lab.shape == (steps, n, 4)
    assert np.all(np.isfinite(np.asarray(obs)))
    assert np.all((np.asarray(pos) >= 0.1 - 1e-6) & (np.asarray(pos) <= 2.9 + 1e-6))  # never leaves
    assert len(np.unique(np.asarray(s.heading))) > 4  # random headings differ across envs
    assert np.asarray(r).max() <= 1.0 and np.asarray(r).min() >= 0.0
    assert np.asarray(lab)[..., 0].any()  # random walks from the start do pick up key 1


def _grid_paths(env: Nav) -> dict[str, float]:
    """Shortest lava-free paths (metres) on the 0.1 m 4-connected grid of robot centres."""
    lay = env.layout
    xs = np.round(np.arange(0.1, 2.9 + 1e-9, 0.1), 2)
    g = nx.grid_2d_graph(len(xs), len(xs))
    ij = np.stack(np.meshgrid(np.arange(len(xs)), np.arange(len(xs)), indexing="ij"), -1).reshape(-1, 2)
    lava = np.asarray(jax.vmap(env._in_lava)(jnp.asarray(xs[ij], jnp.float32)))
    g.remove_nodes_from([tuple(c) for c in ij[lava].tolist()])

    def cell(p):
        return tuple(int(round((c - 0.1) / 0.1)) for c in p)

    goal = cell(((lay.goal[0] + lay.goal[2]) / 2, lay.goal[1] + 0.05))
    k1, k2, start = cell(lay.keys[0]), cell(lay.keys[1]), cell(lay.start)
    pairs = {"s_k1": (start, k1), "s_k2": (start, k2), "k1_g": (k1, goal), "k2_g": (k2, goal)}
    return {k: nx.shortest_path_length(g, a, b) * 0.1 for k, (a, b) in pairs.items()}


def test_layout_key1_route_is_much_longer():
    """On both maps Key1 -> Goal is far longer than Key2 -> Goal, yet key 1 is the nearer key."""
    compact, long = _grid_paths(Nav(layout="compact")), _grid_paths(Nav(layout="long"))
    assert compact["s_k1"] < compact["s_k2"] and compact["k1_g"] > 2.5 * compact["k2_g"]
    assert compact["s_k2"] + compact["k2_g"] < compact["s_k1"] + compact["k1_g"]  # the Key2 route is shorter
    assert long["s_k1"] < 0.8 and long["k1_g"] > 4.5 and long["k1_g"] > 1.6 * long["k2_g"]
    lay = LAYOUTS["long"]
    assert math.dist(lay.keys[0], (0.5, lay.goal[1])) < 1.4  # yet key 1 is close to the goal as the crow flies


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_render_topdown(env, params, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from envs_jax.nav.render import render_topdown

    _, s = env.reset(jax.random.key(0), params)
    ax = render_topdown(env, s)
    assert len(ax.lines) == env.n_rays and len(ax.patches) >= 6  # rays; arena, lava, goal, 2 keys, robot
    ax.figure.savefig(tmp_path / "nav.png")
    assert (tmp_path / "nav.png").stat().st_size > 1000


def test_lsts_train_cli_smoke_on_nav(tmp_path):
    """`lsts train --env nav` end to end at a tiny size: summary, curves and the nav DAG's four edges."""
    import json

    from lsts_jax.cli import main

    out = tmp_path / "nav"
    rc = main(["train", "--env", "nav", "--seeds", "1", "--set", "budget=1024", "--eval-episodes", "4",
               "--set", "ppo.num_envs=8", "--set", "ppo.num_steps=16", "--set", "ppo.num_minibatches=2",
               "--no-progress", "--no-checkpoint", "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "nav" and summary["spec"] == "(Key1 | Key2) ; Goal ensuring !Lava"
    seed = summary["seeds"][0]
    assert seed["interactions"] >= 1024 and 0.0 <= seed["success_rate"] <= 1.0
    assert (out / "curves.csv").exists() and (out / "curves.png").exists()
    assert not (out / "checkpoints").exists()


def test_nav_quick_preset_is_nav_scoped():
    """nav's quick preset: 64 envs, 8 minibatches, entropy 0.01, budget 2e7 and roll-in failures not counted
    against the learned edge (a frozen ~0.94 greedy prefix would cap the next edge's S0 success at the 0.93
    threshold); Door-Key's quick preset keeps the shared defaults."""
    from lsts_jax.config import load_config

    for algo in ("lsts", "lsts_ct"):
        cfg = load_config(algo, "nav", "quick")
        assert (cfg.ppo.num_envs, cfg.ppo.num_minibatches, cfg.ppo.ent_coef, cfg.budget) == (64, 8, 0.01, 20_000_000)
        assert cfg.rollin_failures_count is False
    assert load_config("lsts", "nav", "paper").rollin_failures_count is False
    assert load_config("lsts", "doorkey", "paper").rollin_failures_count is True
    door = load_config("lsts", "doorkey", "quick")
    assert door.rollin_failures_count is True and door.greedy_fraction == 0.125
    assert (door.ppo.num_envs, door.ppo.num_minibatches, door.ppo.ent_coef, door.budget) == (32, 4, 0.001, 5_000_000)
    assert load_config("lsts", "nav", "quick", {"rollin_failures_count": "true"}).rollin_failures_count is True
