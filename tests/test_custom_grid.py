"""from_ascii: a user-written labelled map (the one notebooks/04_your_own_task uses) behaves as drawn."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax.gridworld import carrying, from_ascii, is_open, none_left, render, standing_on
from envs_jax.gridworld import grid as g
from lsts_jax.spec import parse_spec

L, R, F, PICK, DROP, TOG, EXT, RES = range(8)
EAST, SOUTH, WEST, NORTH = range(4)

LAYOUT = """
    ##########
    #...#G..S#
    #A..D....#
    #K..#....#
    #...###.##
    #E..F...L#
    ##########
"""
SPEC = "((Key ; Door) | (Extinguisher ; Fire)) ; Rescued ; Exit ensuring !Lava"


@pytest.fixture(scope="module")
def env():
    return from_ascii(
        LAYOUT,
        legend={"K": "key1", "D": "door_locked", "E": "extinguisher", "F": "fire", "S": "survivor", "G": "goal",
                "L": "lava"},
        propositions={
            "Key": carrying("key1"), "Door": is_open("D"), "Extinguisher": carrying("extinguisher"),
            "Fire": none_left("fire"), "Rescued": none_left("survivor"), "Exit": standing_on("goal"),
            "Lava": standing_on("lava"),
        },
        spec=SPEC,
        success="Exit",
        consume_key=True,
    )


def run(env, state, actions):
    step = jax.jit(env.step_env)
    out = []
    for a in actions:
        _, state, r, term, _ = step(jax.random.PRNGKey(0), state, jnp.int32(a), env.default_params)
        out.append((dict(zip(env.propositions, np.asarray(env.labels(state)).tolist(), strict=True)),
                    float(r), bool(term)))
    return state, out


def test_map_parsed_as_drawn(env):
    assert (env.width, env.height) == (10, 7)
    assert env.start_pos == (1, 2)
    assert env.num_actions == 8  # fire on the map -> extinguish / rescue actions
    assert env.propositions == ("Key", "Door", "Extinguisher", "Fire", "Rescued", "Exit", "Lava")
    assert env.default_spec == SPEC
    obs, s = env.reset(jax.random.PRNGKey(0), env.default_params)
    assert obs.shape == env.observation_space(env.default_params).shape
    assert int(s.grid[2, 4]) == g.DOOR_LOCKED and int(s.grid[5, 4]) == g.FIRE
    assert not np.asarray(env.labels(s)).any()
    assert render(s, tile_size=4).shape == (7 * 4, 10 * 4, 3)
    spec = parse_spec(env.default_spec)
    spec.validate(env.propositions)
    assert spec.num_edges == 7


def test_key_route_labels_reward_and_termination(env):
    _, s = env.reset(jax.random.PRNGKey(0), env.default_params)
    s = s.replace(agent_dir=jnp.int32(SOUTH))
    s, out = run(env, s, [PICK, L, F, F, TOG, F, F, F, F, F, L, RES, F, L, F, F, F])
    assert out[0][0]["Key"] and not out[0][0]["Door"]
    assert out[4][0]["Door"] and not out[4][0]["Key"]  # consume_key: the key is used up by the door
    assert out[11][0]["Rescued"] and not out[10][0]["Rescued"]
    labels, reward, term = out[-1]
    assert labels["Exit"] and labels["Rescued"] and term and reward > 0.9
    assert not any(t for _, _, t in out[:-1])


def test_fire_route_and_lava(env):
    _, s = env.reset(jax.random.PRNGKey(0), env.default_params)
    s = s.replace(agent_pos=jnp.array([3, 5], jnp.int32), agent_dir=jnp.int32(EAST),
                  carrying=jnp.int32(g.EXTINGUISHER))
    s, out = run(env, s, [EXT, F, F, F, F, F])  # fire out, then walk east into the lava at (8, 5)
    assert out[0][0]["Fire"] and out[0][0]["Extinguisher"]
    assert out[-1][0]["Lava"] and out[-1][2] and out[-1][1] == 0.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(layout="#####\n#A..#\n#...\n#####"), "same width"),
        (dict(layout="####\n#..#\n####"), "exactly one agent start"),
        (dict(layout="####\n#A.D\n####", legend={"D": "door_locked"}), "enclosed by walls"),
        (dict(legend={"K": "gold"}), "unknown tile 'gold'"),
        (dict(propositions={"Goal": standing_on("goal"), "Door": is_open("X")}), "no door drawn with 'X'"),
        (dict(spec="Key ; Goal"), r"names \['Key'\]"),
        (dict(success="Key"), "success='Key'"),
    ],
)
def test_errors_name_the_problem(kwargs, match):
    args = dict(layout="####\n#AG#\n####", legend={"G": "goal"}, propositions={"Goal": standing_on("goal")})
    with pytest.raises(ValueError, match=match):
        from_ascii(**(args | kwargs))


def test_carrying_rejects_unpickable():
    with pytest.raises(ValueError, match="can be carried"):
        carrying("goal")
