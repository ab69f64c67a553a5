"""Gridworld mechanics, labels, hand-built starts, BFS edge lengths, JAX transforms, obs, rendering."""

from __future__ import annotations

import functools

import gymnax.wrappers.purerl as purerl
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax import make
from envs_jax.core import NodeStartEnv
from envs_jax.gridworld import grid as g
from envs_jax.gridworld import render, save_trajectory
from envs_jax.gridworld.doorkey import DoorKey
from envs_jax.gridworld.search_rescue import SearchRescue

L, R, F, PICK, DROP, TOG, EXT, RES = range(8)
EAST, SOUTH, WEST, NORTH = range(4)
KEY = jax.random.PRNGKey(0)


@pytest.fixture(scope="module")
def dk():
    env, params = make("doorkey")
    return env, params


@pytest.fixture(scope="module")
def sr():
    """The first ("long") layout, whose cells the mechanics tests below name; ``sr_compact`` is the default."""
    env, params = make("search_rescue", layout="long")
    return env, params


@pytest.fixture(scope="module")
def sr_compact():
    env, params = make("search_rescue")
    assert env.layout == "compact"
    return env, params


def seen_mask(env, *names):
    for n in names:
        assert n in env.propositions
    return jnp.array([p in names for p in env.propositions])


def start(env, params, *names, pos=None, direction=None, carrying=None):
    """A hand-built start, optionally with agent position / heading / carried item overridden."""
    _, s = env.reset_to_props(KEY, params, seen_mask(env, *names))
    if pos is not None:
        s = s.replace(agent_pos=jnp.array(pos, jnp.int32))
    if direction is not None:
        s = s.replace(agent_dir=jnp.int32(direction))
    if carrying is not None:
        s = s.replace(carrying=jnp.int32(carrying))
    return s


@functools.cache
def _scan_fn(env):
    @jax.jit
    def run(state, actions, params):
        def body(s, a):
            _, s2, r, term, _ = env.step_env(KEY, s, a, params)
            return s2, (s2, r, term, env.labels(s2, params))

        return jax.lax.scan(body, state, actions)

    return run


def run_actions(env, params, state, actions):
    """Scan step_env over an action list: (final state, (states, rewards, terminated, labels))."""
    return _scan_fn(env)(state, jnp.asarray(actions, jnp.int32), params)


def cell(state, pos):
    return int(state.grid[pos[1], pos[0]])


# ----------------------------------------------------------------------------------------- Door-Key
def test_doorkey_map_matches_facts(dk):
    env, _ = dk
    grid = np.asarray(env.initial_state(KEY).grid)
    assert grid.shape == (10, 10)
    assert (grid[0] == g.WALL).all() and (grid[9] == g.WALL).all()
    assert (grid[:, 0] == g.WALL).all() and (grid[:, 9] == g.WALL).all()
    assert (grid[5, 2:9] == g.LAVA).all() and grid[5, 1] == g.EMPTY
    assert (grid[3, 2:9] == g.WALL).all() and grid[3, 1] == g.EMPTY
    assert grid[1, 3] == g.DOOR_LOCKED and grid[2, 3] == g.WALL
    assert grid[1, 1] == g.KEY2 and grid[7, 7] == g.KEY1 and grid[1, 7] == g.GOAL
    assert env.start_pos == (1, 7)
    dirs = {int(env.reset(k, env.default_params)[1].agent_dir) for k in jax.random.split(KEY, 32)}
    assert dirs == {0, 1, 2, 3}
    assert env.propositions == ("Key1", "Key2", "Door", "Goal", "Lava")
    assert env.default_spec == "(Key1 | Key2) ; Door ; Goal ensuring !Lava"
    assert env.default_params.max_steps_in_episode == 500 and env.num_actions == 6
    assert isinstance(env, NodeStartEnv)


def test_doorkey_key2_route_labels_and_reward(dk):
    env, params = dk
    s0 = start(env, params, direction=NORTH)
    # up column x=1, pick Key2 at (1,1), step onto its cell, face the door, unlock it, walk to the goal
    actions = [F] * 5 + [PICK, F, R, F, TOG] + [F] * 5
    final, (states, rewards, terms, labels) = run_actions(env, params, s0, actions)
    lab = np.asarray(labels)
    k2 = [False] * 5 + [True] * 10
    door = [False] * 9 + [True] * 6
    goal = [False] * 14 + [True]
    np.testing.assert_array_equal(lab[:, 0], False)  # Key1 never
    np.testing.assert_array_equal(lab[:, 1], k2)
    np.testing.assert_array_equal(lab[:, 2], door)
    np.testing.assert_array_equal(lab[:, 3], goal)
    np.testing.assert_array_equal(lab[:, 4], False)
    np.testing.assert_array_equal(np.asarray(states.agent_pos[4]), [1, 2])
    assert cell(jax.tree.map(lambda x: x[5], states), (1, 1)) == g.EMPTY  # the key left the floor
    np.testing.assert_array_equal(np.asarray(final.agent_pos), [7, 1])
    np.testing.assert_array_equal(np.asarray(terms), goal)
    np.testing.assert_allclose(np.asarray(rewards[:-1]), 0.0)
    assert float(rewards[-1]) == pytest.approx(1 - 0.9 * 15 / 500)
    # the public gymnax step auto-resets when the goal is reached
    pre = jax.tree.map(lambda x: x[-2], states)
    obs, s_next, r, term, trunc, info = env.step(KEY, pre, F, params)
    assert bool(term) and not bool(trunc) and float(r) == pytest.approx(1 - 0.9 * 15 / 500)
    np.testing.assert_array_equal(np.asarray(s_next.agent_pos), env.start_pos)
    assert int(s_next.time) == 0 and cell(s_next, (1, 1)) == g.KEY2


def test_door_unlocks_only_with_a_key(dk):
    env, params = dk
    s = start(env, params, pos=(2, 1), direction=EAST)
    s1, (_, _, _, lab) = run_actions(env, params, s, [TOG, F])
    assert cell(s1, (3, 1)) == g.DOOR_LOCKED and not bool(lab[-1][2])
    np.testing.assert_array_equal(np.asarray(s1.agent_pos), [2, 1])  # a locked door blocks
    s2 = s.replace(carrying=jnp.int32(g.KEY1))  # either key opens it
    s2, (st, _, _, lab) = run_actions(env, params, s2, [TOG, TOG, F, TOG, F])
    assert [int(st.grid[i, 1, 3]) for i in range(5)] == [
        g.DOOR_OPEN, g.DOOR_CLOSED, g.DOOR_CLOSED, g.DOOR_OPEN, g.DOOR_OPEN,
    ]
    np.testing.assert_array_equal(np.asarray(st.agent_pos[2]), [2, 1])  # a closed door blocks
    np.testing.assert_array_equal(np.asarray(s2.agent_pos), [3, 1])  # an open door does not
    assert int(s2.carrying) == g.KEY1  # Door-Key keeps the key (MiniGrid)


def test_lava_ends_episode_with_zero_reward(dk):
    env, params = dk
    s = start(env, params, direction=NORTH)
    s1, (_, rewards, terms, lab) = run_actions(env, params, s, [F, R, F, L, F])
    np.testing.assert_array_equal(np.asarray(s1.agent_pos), [2, 5])
    np.testing.assert_array_equal(np.asarray(terms), [False] * 4 + [True])
    np.testing.assert_array_equal(np.asarray(lab[:, 4]), [False] * 4 + [True])
    np.testing.assert_allclose(np.asarray(rewards), 0.0)


def test_second_key_pickup_fails_and_drop(dk):
    env, params = dk
    s = start(env, params, pos=(1, 2), direction=NORTH, carrying=g.KEY1)
    s1, (st, _, _, lab) = run_actions(env, params, s, [PICK, DROP, R, DROP, L, PICK])
    first = jax.tree.map(lambda x: x[0], st)
    assert int(first.carrying) == g.KEY1 and cell(first, (1, 1)) == g.KEY2  # hands full: no pickup
    second = jax.tree.map(lambda x: x[1], st)
    assert int(second.carrying) == g.KEY1  # cannot drop onto the key
    assert cell(s1, (2, 2)) == g.KEY1 and cell(s1, (1, 1)) == g.EMPTY and int(s1.carrying) == g.KEY2
    np.testing.assert_array_equal(np.asarray(lab[:, :2]), [[1, 0], [1, 0], [1, 0], [0, 0], [0, 0], [0, 1]])


def test_walls_and_objects_block(dk):
    env, params = dk
    s = start(env, params, direction=WEST)
    s1, (st, _, _, _) = run_actions(env, params, s, [F, F, R] + [F] * 7)
    np.testing.assert_array_equal(np.asarray(st.agent_pos[1]), [1, 7])  # wall at (0, 7)
    np.testing.assert_array_equal(np.asarray(s1.agent_pos), [1, 2])  # Key2 on (1, 1) blocks too
    s2, _ = run_actions(env, params, start(env, params, pos=(8, 8), direction=SOUTH), [F, L, F])
    np.testing.assert_array_equal(np.asarray(s2.agent_pos), [8, 8])  # walls at (8, 9) and (9, 8)


def test_doorkey_reset_to_props_states(dk):
    env, params = dk
    s = start(env, params, "Key2")
    assert tuple(np.asarray(s.agent_pos)) == (1, 1) and int(s.carrying) == g.KEY2
    assert cell(s, (1, 1)) == g.EMPTY and cell(s, (7, 7)) == g.KEY1
    s = start(env, params, "Key1")
    assert tuple(np.asarray(s.agent_pos)) == (7, 7) and int(s.carrying) == g.KEY1
    assert cell(s, (7, 7)) == g.EMPTY and cell(s, (1, 1)) == g.KEY2
    s = start(env, params, "Key1", "Door")
    assert tuple(np.asarray(s.agent_pos)) == (4, 1) and cell(s, (3, 1)) == g.DOOR_OPEN
    np.testing.assert_array_equal(np.asarray(env.labels(s, params)), [1, 0, 1, 0, 0])
    s = start(env, params)
    np.testing.assert_array_equal(np.asarray(s.grid), np.asarray(env.initial_state(KEY).grid))
    # jittable and vmappable over keys and masks
    masks = jnp.array([[0, 0, 0, 0, 0], [0, 1, 0, 0, 0], [1, 0, 0, 0, 0], [0, 1, 1, 0, 0]], bool)
    keys = jax.random.split(KEY, 4)
    obs, sb = jax.jit(jax.vmap(env.reset_to_props, in_axes=(0, None, 0)))(keys, params, masks)
    np.testing.assert_array_equal(np.asarray(sb.agent_pos), [[1, 7], [1, 1], [7, 7], [4, 1]])
    labels = jax.vmap(env.labels, in_axes=(0, None))(sb, params)
    np.testing.assert_array_equal(np.asarray(labels), np.asarray(masks))
    assert obs.shape == (4, 10, 10, 16)
    with pytest.raises(ValueError, match="seen must be bool"):
        env.reset_to_props(KEY, params, jnp.zeros(3, bool))


# ----------------------------------------------------------------------------------- BFS edge lengths
@functools.cache
def _expand_fn(env):
    """Jitted successors of a padded batch of states under every action: (states [N, A], labels [N, A, P])."""
    acts = jnp.arange(env.num_actions)
    params = env.default_params

    def one(s):
        def by_action(a):
            _, s2, _, _, _ = env.step_env(KEY, s, a, params)
            return s2, env.labels(s2, params)

        return jax.vmap(by_action)(acts)

    return jax.jit(jax.vmap(one))


def bfs(env, start_state, target: str, max_depth: int = 60) -> int | None:
    """Fewest actions from ``start_state`` to a state labelled ``target`` (terminal states not expanded).

    Breadth-first over the real jitted ``step_env``: each level is one batched call (padded to a power of
    two to bound recompiles); states are deduplicated on the host by their bytes.
    """
    expand, n_act, t = _expand_fn(env), env.num_actions, env.propositions.index(target)

    def keys(s):
        parts = (s.agent_pos, s.agent_dir[:, None], s.carrying[:, None], s.grid.reshape(len(s.grid), -1))
        flat = np.concatenate([np.asarray(p, np.int32) for p in parts], axis=1)
        return [row.tobytes() for row in flat]

    def take(tree, idx):
        return jax.tree.map(lambda x: x[idx], tree)

    def pad_to(tree, n, size):
        return jax.tree.map(lambda x: np.concatenate([x, np.repeat(x[:1], size - n, 0)]), tree)

    def flatten(tree, n):
        return jax.tree.map(lambda x: np.asarray(x)[:n].reshape((n * n_act,) + x.shape[2:]), tree)

    frontier = jax.tree.map(lambda x: np.asarray(x)[None], start_state)
    visited = set(keys(frontier))
    for depth in range(1, max_depth + 1):
        n = len(frontier.agent_dir)
        succ, labels = expand(pad_to(frontier, n, 1 << max(4, (n - 1).bit_length())))
        succ = flatten(succ, n)
        if np.asarray(labels)[:n, :, t].any():
            return depth
        keep = np.array(
            [i for i, k in enumerate(keys(succ)) if not succ.terminated[i] and k not in visited], int
        )
        if len(keep) == 0:
            return None
        frontier = take(succ, keep)
        visited.update(keys(frontier))
    return None


def edge_lengths(env, params, seen: tuple[str, ...], target: str) -> list[int]:
    return [bfs(env, start(env, params, *seen, direction=d), target) for d in range(4)]


@pytest.mark.parametrize(
    "seen, target, lo, hi",
    [
        ((), "Key2", 6, 8),
        ((), "Key1", 6, 8),
        (("Key2",), "Door", 2, 4),
        (("Key1",), "Door", 18, 20),
        (("Key2", "Door"), "Goal", 3, 5),
    ],
)
def test_doorkey_bfs_shortest_edges(dk, seen, target, lo, hi):
    env, params = dk
    lengths = edge_lengths(env, params, seen, target)
    assert (min(lengths), max(lengths)) == (lo, hi), lengths


@pytest.mark.slow
@pytest.mark.parametrize(
    "seen, target, lo, hi",
    [
        ((), "Key", 6, 8),
        (("Key",), "Door", 3, 5),
        (("Key", "Door"), "Rescued", 5, 7),
        (("Key", "Door", "Rescued"), "Extinguisher", 9, 11),
        (("Key", "Door", "Rescued", "Extinguisher"), "Fire", 14, 16),
        (("Key", "Door"), "Extinguisher", 5, 7),
        (("Key", "Door", "Extinguisher"), "Fire", 24, 26),
        (("Key", "Door", "Extinguisher", "Fire"), "Rescued", 9, 11),
    ],
)
def test_search_rescue_bfs_all_edges(sr, seen, target, lo, hi):
    """The edge lengths stated in search_rescue's docstring (~40 s in all)."""
    env, params = sr
    lengths = edge_lengths(env, params, seen, target)
    assert (min(lengths), max(lengths)) == (lo, hi), lengths


@pytest.mark.slow
@pytest.mark.parametrize(
    "seen, target, lo, hi",
    [
        ((), "Key", 6, 7),
        (("Key",), "Door", 3, 5),
        (("Key", "Door"), "Rescued", 4, 6),
        (("Key", "Door", "Rescued"), "Extinguisher", 3, 5),
        (("Key", "Door", "Rescued", "Extinguisher"), "Fire", 5, 7),
        (("Key", "Door"), "Extinguisher", 3, 4),
        (("Key", "Door", "Extinguisher"), "Fire", 17, 19),
        (("Key", "Door", "Extinguisher", "Fire"), "Rescued", 6, 8),
    ],
)
def test_search_rescue_compact_bfs_all_edges(sr_compact, seen, target, lo, hi):
    """The default layout's edge lengths (search_rescue's docstring table): the good order's short."""
    env, params = sr_compact
    lengths = edge_lengths(env, params, seen, target)
    assert (min(lengths), max(lengths)) == (lo, hi), lengths


def test_search_rescue_compact_orders_differ(sr_compact):
    """Default layout: after the rescue the extinguisher is 3 actions away and the fire 5; extinguisher first,
    the survivors block the corridor and the fire is 17 away."""
    env, params = sr_compact
    good = bfs(env, start(env, params, "Key", "Door", "Rescued", "Extinguisher", direction=WEST), "Fire")
    bad = bfs(env, start(env, params, "Key", "Door", "Extinguisher", direction=WEST), "Fire")
    assert (good, bad) == (5, 17)
    assert bfs(env, start(env, params, "Key", "Door", direction=SOUTH), "Rescued") == 4
    assert bfs(env, start(env, params, "Key", "Door", direction=EAST), "Extinguisher") == 3


def test_search_rescue_compact_start_room_has_no_lava(sr_compact):
    """Lava only along the detour, behind the door: the Key and Door edges' episodes cannot end in lava (with
    lava beside the key a random walk died on about a third of them and PPO learned to stand still)."""
    env, _ = sr_compact
    lava = env.cells("L")
    assert lava and all(x > env.door_pos[0] for x, _ in lava), lava


def test_search_rescue_layout_is_validated():
    with pytest.raises(ValueError, match="layout='x' is not supported; allowed: compact, long"):
        SearchRescue(layout="x")


def test_search_rescue_bfs_orders_differ(sr):
    env, params = sr
    good = bfs(env, start(env, params, "Key", "Door", "Rescued", "Extinguisher", direction=WEST), "Fire")
    bad = bfs(env, start(env, params, "Key", "Door", "Extinguisher", direction=WEST), "Fire")
    assert (good, bad) == (14, 26)  # survivors block the corridor until rescued with free hands
    assert bfs(env, start(env, params, "Key", "Door", direction=SOUTH), "Rescued") == 5
    assert bfs(env, start(env, params, "Key", "Door", direction=EAST), "Extinguisher") == 5


# ------------------------------------------------------------------------------------ Search-and-Rescue
def test_search_rescue_map_and_spec(sr):
    env, params = sr
    from lsts_jax.spec import parse_spec

    grid = np.asarray(env.initial_state(KEY).grid)
    assert grid.shape == (14, 14) and env.num_actions == 8
    assert (grid == g.SURVIVOR).sum() == 2 and (grid == g.FIRE).sum() == 1 and (grid == g.KEY1).sum() == 1
    spec = parse_spec(env.default_spec)
    assert set(spec.propositions) <= set(env.propositions)
    assert len(spec.edges) == 8 and len(spec.accepting) == 1  # the two orders' end nodes merge


def test_extinguish_needs_the_extinguisher(sr):
    env, params = sr
    s = start(env, params, "Key", "Door", "Rescued", pos=(6, 9), direction=SOUTH)
    for held in (g.EMPTY, g.KEY1):
        s1, (_, r, term, lab) = run_actions(env, params, s.replace(carrying=jnp.int32(held)), [EXT, F])
        assert cell(s1, (6, 10)) == g.FIRE and not bool(lab[-1][3]) and not bool(term.any())
        np.testing.assert_array_equal(np.asarray(s1.agent_pos), [6, 9])  # fire blocks
    s1, (_, r, term, lab) = run_actions(env, params, s.replace(carrying=jnp.int32(g.EXTINGUISHER)), [EXT])
    assert cell(s1, (6, 10)) == g.EMPTY and bool(lab[-1][3])
    # fire out + everyone rescued = the whole task: terminates with the success reward
    assert bool(term[-1]) and float(r[-1]) == pytest.approx(1 - 0.9 * (int(s.time) + 1) / 500)


def test_rescue_only_adjacent_facing_with_free_hands(sr):
    env, params = sr
    s = start(env, params, "Key", "Door")
    tries = [((6, 4), NORTH, g.EMPTY), ((6, 3), SOUTH, g.EMPTY), ((6, 4), SOUTH, g.EXTINGUISHER)]
    for pos, d, held in tries:  # facing away / not adjacent / hands full
        s1, _ = run_actions(env, params, s.replace(agent_pos=jnp.array(pos), agent_dir=jnp.int32(d),
                                                    carrying=jnp.int32(held)), [RES])
        assert cell(s1, (6, 5)) == g.SURVIVOR and cell(s1, (6, 6)) == g.SURVIVOR
    s1, (_, r, term, lab) = run_actions(env, params, s.replace(agent_pos=jnp.array((6, 4)),
                                                                agent_dir=jnp.int32(SOUTH)), [RES, F, RES])
    np.testing.assert_array_equal(np.asarray(lab[:, 4]), [False, False, True])
    assert cell(s1, (6, 5)) == g.EMPTY and cell(s1, (6, 6)) == g.EMPTY
    assert not bool(term.any()) and float(r.sum()) == 0.0  # the fire still burns


def test_search_rescue_key_consumed_by_door(sr):
    env, params = sr
    s = start(env, params, "Key", pos=(4, 2), direction=EAST)
    assert int(s.carrying) == g.KEY1 and bool(env.labels(s, params)[0])
    s1, (_, _, _, lab) = run_actions(env, params, s, [TOG, F, F])
    assert cell(s1, (5, 2)) == g.DOOR_OPEN and int(s1.carrying) == g.EMPTY
    np.testing.assert_array_equal(np.asarray(lab[0]), [0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(s1.agent_pos), [6, 2])
    s2, _ = run_actions(env, params, start(env, params, "Key", "Door", direction=EAST), [F, F, F, F, PICK])
    assert int(s2.carrying) == g.EXTINGUISHER and cell(s2, (11, 2)) == g.EMPTY


# ------------------------------------------------------------------------------ transforms + wrappers
def test_jit_vmap_scan_4096_with_gymnax_wrappers(dk):
    env, params = dk
    wrapped = purerl.LogWrapper(purerl.FlattenObservationWrapper(env))
    n, steps = 4096, 24

    @jax.jit
    def rollout(key):
        obs, state = jax.vmap(wrapped.reset, in_axes=(0, None))(jax.random.split(key, n), params)

        def body(carry, k):
            state = carry
            ka, ks = jax.random.split(k)
            actions = jax.random.randint(ka, (n,), 0, env.num_actions)
            obs, state, r, term, trunc, info = jax.vmap(wrapped.step, in_axes=(0, 0, 0, None))(
                jax.random.split(ks, n), state, actions, params
            )
            return state, (obs.shape[-1], term, info["returned_episode"])

        state, (dim, term, returned) = jax.lax.scan(body, state, jax.random.split(key, steps))
        return obs, state, term, returned

    obs, state, term, returned = rollout(KEY)
    assert obs.shape == (n, 10 * 10 * 16) and obs.dtype == jnp.uint8
    assert state.env_state.grid.shape == (n, 10, 10)
    assert int(term.sum()) > 0  # random walks fall into the lava row
    np.testing.assert_array_equal(np.asarray(term), np.asarray(returned))
    # after an auto-reset the wrapped env state is back at time 0 where an episode just ended
    assert int(state.env_state.time.max()) <= steps


# -------------------------------------------------------------------------------------- observations
def test_minigrid_obs_values():
    env = DoorKey(obs_mode="minigrid")
    params = env.default_params
    obs, s = env.reset(KEY, params)
    o = np.asarray(obs)
    assert o.shape == (10, 10, 3) and o.dtype == np.uint8
    assert tuple(o[7, 1]) == (10, 0, int(s.agent_dir))  # agent cell (y=7, x=1)
    assert tuple(o[0, 0]) == (2, 5, 0)  # wall, grey
    assert tuple(o[2, 1]) == (1, 0, 0)  # empty
    assert tuple(o[1, 3]) == (4, 4, 2)  # yellow door, locked
    assert tuple(o[1, 1])[0] == 5 and tuple(o[7, 7])[0] == 5 and o[1, 1, 1] != o[7, 7, 1]  # two keys
    assert tuple(o[1, 7]) == (8, 1, 0)  # goal, green
    assert tuple(o[5, 2]) == (9, 0, 0)  # lava, red
    s2 = start(env, params, "Key2", "Door", direction=WEST)
    o2 = np.asarray(env.get_obs(s2))
    assert tuple(o2[1, 3]) == (4, 4, 0) and tuple(o2[1, 4]) == (10, 0, WEST)  # open door, agent at (4,1)
    s3 = s2.replace(grid=s2.grid.at[1, 3].set(g.DOOR_CLOSED))
    assert tuple(np.asarray(env.get_obs(s3))[1, 3]) == (4, 4, 1)
    constants = pytest.importorskip("minigrid.core.constants")
    for name, idx in [("empty", 1), ("wall", 2), ("door", 4), ("key", 5), ("goal", 8), ("lava", 9),
                      ("agent", 10)]:
        assert constants.OBJECT_TO_IDX[name] == idx
    assert constants.STATE_TO_IDX == {"open": 0, "closed": 1, "locked": 2}
    assert constants.COLOR_TO_IDX["yellow"] == 4 and constants.COLOR_TO_IDX["grey"] == 5


def test_onehot_obs_channels(dk, sr):
    env, params = dk
    s = start(env, params, "Key2", direction=SOUTH)
    o = np.asarray(env.get_obs(s)).astype(int)
    ch = {name: i for i, name in enumerate(env.onehot_channels)}
    assert o.shape == (10, 10, 16) and len(ch) == 16
    np.testing.assert_array_equal(o[..., :9].sum(-1), 1)  # exactly one tile channel per cell
    assert o[..., ch["agent"]].sum() == 1 and o[1, 1, ch["agent"]] == 1 and o[1, 1, ch["heading_south"]] == 1
    assert o[..., ch["heading_east"]].sum() == 0
    assert (o[..., ch["carrying_key2"]] == 1).all() and (o[..., ch["carrying_key1"]] == 0).all()
    assert o[7, 7, ch["key1"]] == 1 and o[1, 1, ch["key2"]] == 0 and o[1, 3, ch["door_locked"]] == 1
    env2, params2 = sr
    o2 = np.asarray(env2.reset(KEY, params2)[0])
    assert o2.shape == env2.observation_space(params2).shape == (14, 14, 17)
    ch2 = {name: i for i, name in enumerate(env2.onehot_channels)}
    assert o2[5, 6, ch2["survivor"]] == 1 and o2[10, 6, ch2["fire"]] == 1 and o2[2, 11, ch2["extinguisher"]]


def _take(x, i):
    return x[i]


def _obs_reference(state, tiles, carried):
    """The one-hot observation written the plain way (numpy, one cell at a time) for the tests."""
    grid, (x, y) = np.asarray(state.grid), np.asarray(state.agent_pos)
    nt = len(tiles)
    obs = np.zeros(grid.shape + (nt + 5 + len(carried),), np.uint8)
    for i, t in enumerate(tiles):
        obs[..., i] = grid == t
    for i, c in enumerate(carried):
        obs[..., nt + 5 + i] = int(state.carrying) == c
    obs[y, x, nt] = 1
    obs[y, x, nt + 1 + int(state.agent_dir)] = 1
    return obs


@pytest.mark.parametrize("impl", ["words", "compare"])
def test_onehot_impls_match_reference_on_random_states(dk, sr, impl):
    """Both one-hot implementations equal the plain definition, on arbitrary grids, carried items, poses."""
    for env, _ in (dk, sr):
        h, w = env.height, env.width
        ks = jax.random.split(jax.random.PRNGKey(7), 4)
        n = 24
        grids = jax.random.randint(ks[0], (n, h, w), 0, g.NUM_TILES).astype(jnp.int8)
        pos = jax.random.randint(ks[1], (n, 2), 0, min(h, w))
        dirs = jax.random.randint(ks[2], (n,), 0, 4)
        carrying = jax.random.randint(ks[3], (n,), 0, g.NUM_TILES)
        base = env.initial_state(KEY)
        states = base.replace(grid=grids, agent_pos=pos, agent_dir=dirs, carrying=carrying,
                              time=jnp.zeros(n, jnp.int32), terminated=jnp.zeros(n, bool))
        observe = functools.partial(g.obs_onehot, tiles=env.OBS_TILES, carried=env.OBS_CARRIED, impl=impl)
        obs = jax.jit(jax.vmap(observe))(states)
        assert obs.dtype == jnp.uint8 and obs.shape == (n,) + env.observation_space(None).shape
        for i in range(n):
            s = jax.tree.map(functools.partial(_take, i=i), states)
            np.testing.assert_array_equal(np.asarray(obs[i]), _obs_reference(s, env.OBS_TILES, env.OBS_CARRIED))
    with pytest.raises(ValueError, match="obs_impl"):
        DoorKey(obs_impl="fast")


def test_auto_reset_heading_is_uniform(dk):
    """The auto-reset draws the start heading from a hash of the step key: uniform over the 4 headings."""
    from envs_jax.gridworld.base import hashed_heading

    for keys in (jax.random.split(KEY, 4000), jax.vmap(jax.random.PRNGKey)(jnp.arange(4000))):
        counts = np.bincount(np.asarray(jax.vmap(hashed_heading)(keys)), minlength=4)
        assert counts.min() > 850, counts  # 1000 expected each
    assert int(hashed_heading(jax.random.key(3))) in range(4)  # typed keys too


def test_bad_constructor_args():
    with pytest.raises(ValueError, match="obs_mode"):
        DoorKey(obs_mode="pixels")
    with pytest.raises(ValueError, match="max_steps_in_episode"):
        SearchRescue(max_steps_in_episode=0)
    env, params = make("doorkey", max_steps_in_episode=100)
    assert params.max_steps_in_episode == 100


# ---------------------------------------------------------------------------------------- rendering
def test_render_and_save_trajectory(dk, sr, tmp_path):
    env, params = dk
    s0 = start(env, params, direction=NORTH)
    _, (states, _, _, _) = run_actions(env, params, s0, [F] * 5 + [PICK])
    img = render(s0, params, tile_size=8)
    assert img.shape == (80, 80, 3) and img.dtype == np.uint8
    last = render(jax.tree.map(lambda x: x[-1], states), tile_size=8)
    assert not np.array_equal(img, last)
    tiles = {tuple(img[y * 8 + 4, x * 8 + 4]) for x, y in [(0, 0), (2, 5), (7, 1), (1, 1), (7, 7), (3, 1)]}
    assert len(tiles) == 6  # wall, lava, goal, key2, key1, door all differ
    gif = save_trajectory(states, tmp_path / "traj.gif", tile_size=8)
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 6
    png = save_trajectory([s0, jax.tree.map(lambda x: x[-1], states)], tmp_path / "strip.png", tile_size=8)
    with Image.open(png) as im:
        assert im.size == (2 * 80 + 2, 80)
    env2, params2 = sr
    assert render(env2.reset(KEY, params2)[1], tile_size=4).shape == (56, 56, 3)
    with pytest.raises(ValueError, match=".gif or .png"):
        save_trajectory(states, tmp_path / "x.mp4")


def test_same_key_colours_hide_which_key_is_carried():
    """key_colours="same" (the reference run's): both keys encode as (key, yellow); the observation of
    carrying key 1 differs from carrying key 2 only in which floor cell lost its key."""
    env = DoorKey(obs_mode="minigrid", key_colours="same")
    params = env.default_params
    o = np.asarray(env.reset(KEY, params)[0])
    assert tuple(o[1, 1]) == tuple(o[7, 7]) == (5, 4, 0)
    assert tuple(np.asarray(DoorKey(obs_mode="minigrid").reset(KEY, params)[0])[7, 7]) == (5, 2, 0)
    o1 = np.asarray(env.get_obs(start(env, params, "Key1", direction=SOUTH)))
    o2 = np.asarray(env.get_obs(start(env, params, "Key2", direction=SOUTH)))
    # the held key is nowhere in the observation: one key tile left on the floor in both
    assert int(np.sum(o1[..., 0] == 5)) == int(np.sum(o2[..., 0] == 5)) == 1
    assert tuple(o1[1, 1]) == (5, 4, 0) and tuple(o2[7, 7]) == (5, 4, 0)
    with pytest.raises(ValueError, match="key_colours"):
        DoorKey(key_colours="same")  # onehot has a channel per key
    with pytest.raises(ValueError, match="key_colours"):
        DoorKey(obs_mode="minigrid", key_colours="red")
