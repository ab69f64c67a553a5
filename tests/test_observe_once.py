"""The edge-task and full-task envs observe each step's end state once; the observations are those of the
stepped-or-reset selection that gymnax's auto-reset makes (``tasks.observes_state``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax import make
from lsts_jax import teacher as teacher_lib
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import EdgeTaskEnv, FullTaskEnv, TaskConfig, make_context, observes_state

B, STEPS = 8, 40


def _edge_env(name, start, once, **env_options):
    env, params = make(name, **env_options)
    arrays = parse_spec(env.default_spec).arrays_for(env.propositions)
    tcfg = teacher_lib.TeacherConfig()
    task_env = EdgeTaskEnv(env, params, arrays, TaskConfig(edge_budget=12, start=start, continue_tasks=True), tcfg)
    task_env.observe_once = once
    teacher = teacher_lib.init(arrays, tcfg)
    teacher = teacher_lib.on_learned(teacher, jnp.int32(0), arrays, tcfg)  # a roll-in route exists
    return task_env, make_context(teacher, arrays, jnp.int32(int(arrays.edge_src.shape[0]) - 1))


def _trace(task_env, ctx):
    reset = jax.vmap(task_env.reset, in_axes=(0, None))
    step = jax.vmap(task_env.step, in_axes=(0, 0, 0, None))

    def one(carry, k):
        obs, state = carry
        k_a, k_s = jax.random.split(k)
        action = jax.random.randint(k_a, (B,), 0, task_env.num_actions)
        obs, state, info = step(jax.random.split(k_s, B), state, action, ctx)
        return (obs, state), (obs, info.episode_done)

    obs, state = reset(jax.random.split(jax.random.PRNGKey(0), B), ctx)
    keys = jax.random.split(jax.random.PRNGKey(1), STEPS)
    _, (obs_seq, done) = jax.jit(lambda o, s: jax.lax.scan(one, (o, s), keys))(obs, state)
    return np.asarray(obs_seq), np.asarray(done)


@pytest.mark.parametrize("name, start, options", [
    ("doorkey", "rollin", {}), ("nav", "reset", {}),
    pytest.param("doorkey", "reset", {}, marks=pytest.mark.slow),
    pytest.param("search_rescue", "reset", {}, marks=pytest.mark.slow),
    pytest.param("nav", "rollin", {"obs_mode": "state"}, marks=pytest.mark.slow),
])
def test_edge_env_observes_the_selected_state_once(name, start, options):
    once_env, ctx = _edge_env(name, start, True, **options)
    assert observes_state(once_env.env)
    both_env, _ = _edge_env(name, start, False, **options)
    once, done = _trace(once_env, ctx)
    both, _ = _trace(both_env, ctx)
    assert done.any(), "the trace must cross auto-resets"
    np.testing.assert_array_equal(once, both)


def test_full_task_env_observes_the_selected_state_once():
    env, params = make("doorkey")
    arrays = parse_spec(env.default_spec).arrays_for(env.propositions)
    out = {}
    for once in (True, False):
        full = FullTaskEnv(env, params, arrays, budget=10)
        full.observe_once = once

        def one(carry, k, full=full):
            obs, state = carry
            k_a, k_s = jax.random.split(k)
            action = jax.random.randint(k_a, (B,), 0, full.num_actions)
            obs, state, _, done, _ = jax.vmap(full.step)(jax.random.split(k_s, B), state, action)
            return (obs, state), (obs, done)

        start = jax.vmap(full.reset)(jax.random.split(jax.random.PRNGKey(0), B))
        _, out[once] = jax.lax.scan(one, start, jax.random.split(jax.random.PRNGKey(1), STEPS))
    assert np.asarray(out[True][1]).any()
    np.testing.assert_array_equal(np.asarray(out[True][0]), np.asarray(out[False][0]))


def test_an_env_with_state_free_observations_opts_out():
    env, _ = make("doorkey")

    class Noisy(type(env)):
        obs_from_state = False

    assert observes_state(env) and not observes_state(Noisy())


def test_step_split_is_step_with_its_key_split_beforehand():
    """The rollout splits every step's keys before its scan and calls ``step_split``; that is ``step`` bit for
    bit (the same obs, state and info), so the hoisting changes no result."""
    task_env, ctx = _edge_env("doorkey", "rollin", True)
    obs, state = jax.vmap(task_env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), B), ctx)
    step = jax.jit(jax.vmap(task_env.step, in_axes=(0, 0, 0, None)))
    step_split = jax.jit(jax.vmap(task_env.step_split, in_axes=(0, 0, 0, None)))
    keys = jax.random.split(jax.random.PRNGKey(1), STEPS)
    for t in range(STEPS):
        action = jax.random.randint(jax.random.fold_in(keys[t], 7), (B,), 0, task_env.num_actions)
        env_keys = jax.random.split(keys[t], B)
        a = step(env_keys, state, action, ctx)
        b = step_split(jax.vmap(lambda k: jax.random.split(k, 3))(env_keys), state, action, ctx)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(x, y)
        obs, state, _ = a
