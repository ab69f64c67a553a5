"""``ppo.flat_adam``: Adam's moments as one flat vector per edge give the per-leaf update to float round-off,
keep an edge without data bit-identical, and run the LSTS program (its focus update and rollback)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax import make
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPO, PPOConfig, Transition
from lsts_jax.curricula import lsts
from lsts_jax.spec import parse_spec
from tests.test_lsts import TINY

T, B, OBS, E = 4, 8, 5, 3
BASE = PPOConfig(num_envs=B, num_steps=T, update_epochs=2, num_minibatches=2, network=NetworkConfig(hidden=8))


def _batch(key, edges):
    ko, kr, ka = jax.random.split(key, 3)
    return Transition(
        obs=jax.random.normal(ko, (T, B, OBS)),
        edge=jnp.broadcast_to(jnp.asarray(edges), (T, B)),
        learn=jnp.ones((T, B), bool),
        action=jax.random.randint(ka, (T, B), 0, 3),
        logp=jnp.full((T, B), -1.1),
        value=jnp.zeros((T, B)),
        reward=jax.random.uniform(kr, (T, B)),
        done=jnp.zeros((T, B), bool),
    )


def _learners():
    return {flat: PPO(dataclasses.replace(BASE, flat_adam=flat), num_actions=3, num_edges=E) for flat in (False, True)}


def _edge(tree, e):
    return jax.tree.leaves(jax.tree.map(lambda x: x[e], tree))


@pytest.mark.parametrize("focus", [None, 1])
def test_flat_adam_updates_as_the_per_leaf_adam_does(focus):
    learners = _learners()
    first = _batch(jax.random.PRNGKey(1), [0, 1, 2, 0, 1, 2, 0, 1])
    second = _batch(jax.random.PRNGKey(2), [1, 1, 2, 2, 1, 1, 2, 2])
    second = second.replace(learn=second.edge == 1)  # data for edge 1 only; edge 2 rolls in
    out = {}
    for flat, learner in learners.items():
        state = learner.init(jax.random.PRNGKey(0), jnp.zeros((OBS,)))
        update = jax.jit(learner.update)
        state, _ = update(state, first, jnp.zeros(B), jax.random.PRNGKey(3))  # moments non-zero everywhere
        kwargs = {} if focus is None else {"focus": jnp.array([focus])}
        new, metrics = update(state, second, jnp.zeros(B), jax.random.PRNGKey(4), **kwargs)
        out[flat] = state, new, metrics
    (_, per_leaf, m0), (before, flat_new, m1) = out[False], out[True]
    for a, b in zip(jax.tree.leaves(per_leaf.params), jax.tree.leaves(flat_new.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m0["loss"], m1["loss"], rtol=1e-5)
    # edges 0 and 2 had no training data: parameters and moments bit-identical
    for e in (0, 2):
        for tree in ("params", "opt_state"):
            for a, b in zip(_edge(getattr(before, tree), e), _edge(getattr(flat_new, tree), e), strict=True):
                assert np.array_equal(a, b), (e, tree)
    assert not all(np.array_equal(a, b) for a, b in zip(_edge(before.params, 1), _edge(flat_new.params, 1),
                                                       strict=True))


def test_flat_adam_keeps_two_moment_vectors_per_edge():
    states = {flat: learner.init(jax.random.PRNGKey(0), jnp.zeros((OBS,))) for flat, learner in _learners().items()}
    leaves = {flat: [x for x in jax.tree.leaves(st.opt_state) if x.ndim > 1] for flat, st in states.items()}
    assert len(leaves[False]) == 2 * len(jax.tree.leaves(states[False].params))
    assert [x.shape[0] for x in leaves[True]] == [E, E] and all(x.ndim == 2 for x in leaves[True])


def test_the_lsts_program_runs_with_flat_adam():
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    cfg = dataclasses.replace(TINY, ppo=dataclasses.replace(TINY.ppo, flat_adam=True), chunk_iterations=2)
    run = lsts.make_run(cfg, env, params, spec)
    state = jax.jit(run.chunk)(run.init(jax.random.PRNGKey(0)))
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(state.learner.params))
    assert int(state.learner.updates) > 0


def test_flat_adam_minibatch_steps_execute_fewer_ops():
    """With ``flat_adam`` the epochs carry one flat parameter vector per edge, so a minibatch step's update,
    moments and edge selections are one array each: the compiled update executes fewer XLA ops (what a
    launch-bound GPU pays for; ``bench.profile_train.executed_ops`` counts them)."""
    from bench.profile_train import executed_ops

    batch = _batch(jax.random.PRNGKey(1), [0, 1, 2, 0, 1, 2, 0, 1])
    ops = {}
    for flat, learner in _learners().items():
        state = learner.init(jax.random.PRNGKey(0), jnp.zeros((OBS,)))
        hlo = jax.jit(learner.update).lower(state, batch, jnp.zeros(B), jax.random.PRNGKey(3)).compile().as_text()
        ops[flat] = executed_ops(hlo)["ops_per_call"]
    assert ops[True] < 0.9 * ops[False], ops
