"""brax's own training wrappers (vmap, episode, auto-reset) on a Panda env, under jit and lax.scan.

One env of the batch: on CPU, XLA runs vmapped MJX about ten times slower per env than a batch of one, and
the wrappers' batch axis is exercised all the same. One physics substep per control step keeps the compile
short; the test is about the State plumbing, not the physics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.wrappers.training import wrap

from envs_jax.panda.push import PandaPush

EPISODE = 50
STEPS = 200


def test_brax_wrap_resets_and_steps_panda_push_in_a_scan():
    env = wrap(PandaPush(n_substeps=1), episode_length=EPISODE, action_repeat=1)
    s0 = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 1))
    wrapper_keys = {"first_obs", "first_pipeline_state", "steps", "truncation", "episode_done", "episode_metrics"}
    assert wrapper_keys | {"achieved_goal", "desired_goal", "is_success"} <= set(s0.info)

    def rollout(s):
        def body(s, k):
            s = env.step(s, jax.random.uniform(k, (1, 3), minval=-1.0, maxval=1.0))
            return s, (s.info["steps"], s.info["truncation"], s.done, s.obs, s.info["first_obs"])

        return jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(1), STEPS))

    final, (steps, trunc, done, obs, first_obs) = jax.jit(rollout)(s0)
    assert set(final.info) == set(s0.info)
    steps, trunc, done = (np.asarray(x)[:, 0] for x in (steps, trunc, done))
    # the episode counter is brax's alone (the env adds none of its own): 1, 2, ... restarting after done
    prev_done = np.concatenate([[True], done[:-1] > 0])
    expected = np.where(prev_done, 1, np.concatenate([[0], steps[:-1]]) + 1)
    np.testing.assert_array_equal(steps, expected)
    assert steps.max() == EPISODE and int((trunc > 0).sum()) >= 1
    assert np.all(steps[trunc > 0] == EPISODE)  # truncation only at the time limit
    assert np.all(done[steps >= EPISODE] > 0)
    # auto-reset: the stored first observation survives every step and is what a done step returns
    np.testing.assert_array_equal(np.asarray(first_obs), np.broadcast_to(s0.obs, first_obs.shape))
    np.testing.assert_array_equal(np.asarray(obs)[done > 0], np.broadcast_to(s0.obs, obs.shape)[done > 0])
    assert np.all(np.isfinite(np.asarray(obs)))
    assert not np.array_equal(np.asarray(obs)[0], np.asarray(s0.obs))  # the arm did move
    assert float(jnp.abs(final.info["episode_metrics"]["length"]).max()) <= EPISODE
