"""bench/sr_fire_edge.py: the Fire-edge bench env starts in node q4's world, 4 actions from the fire."""

from __future__ import annotations

import jax
import numpy as np

from bench.sr_fire_edge import START_CELLS, FireStart
from envs_jax.gridworld import grid as g

RIGHT, FORWARD, EXTINGUISH = 1, 2, 6


def test_start_is_q4s_world_with_the_pickup_cells():
    env = FireStart()
    names = env.propositions
    for h, cell in enumerate(START_CELLS):
        state = env.initial_state(jax.random.PRNGKey(0), heading=h)
        assert tuple(int(v) for v in np.asarray(state.agent_pos)) == cell and int(state.agent_dir) == h
        seen = dict(zip(names, np.asarray(env.labels(state)).tolist(), strict=True))
        assert seen == {"Key": False, "Door": True, "Extinguisher": True, "Fire": False, "Rescued": True,
                        "Lava": False}


def test_the_shortest_route_from_west_of_the_extinguisher_puts_the_fire_out():
    env = FireStart()
    params = env.default_params
    state = env.initial_state(jax.random.PRNGKey(0), heading=0)  # (6, 3) facing east
    for action in (RIGHT, FORWARD, FORWARD):
        _, state, _, done, _ = env.step_env(jax.random.PRNGKey(1), state, action, params)
        assert not bool(done)
    assert tuple(int(v) for v in np.asarray(state.agent_pos)) == (6, 5)
    _, state, reward, done, _ = env.step_env(jax.random.PRNGKey(1), state, EXTINGUISH, params)
    assert bool(np.asarray(env.labels(state))[env.propositions.index("Fire")])
    assert int(state.carrying) == g.EXTINGUISHER  # the extinguisher stays in hand
    assert bool(done) and float(reward) > 0  # fire out and every survivor rescued: the whole task
