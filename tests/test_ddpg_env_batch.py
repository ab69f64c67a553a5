"""DDPG + HER driver: ``env_batch="map"`` (a loop over single envs, for MJX on CPU) equals ``"vmap"``."""

from __future__ import annotations

from dataclasses import replace

import jax
import numpy as np
import pytest

from lsts_jax.agents import ddpg_her
from tests.test_panda import SMALL, PointGoal


def test_map_batching_gives_the_vmap_rollouts():
    cfg = replace(SMALL, hidden=(16,), num_envs=3)
    agent = ddpg_her.init(jax.random.PRNGKey(1), 2, 2, 2, 1, cfg)
    out = {}
    for mode in ("vmap", "map"):
        trainer = ddpg_her.make_trainer(PointGoal(), replace(cfg, env_batch=mode))
        out[mode] = jax.device_get(trainer.rollout(agent, jax.random.PRNGKey(0), 3, True))
    flat_v, flat_m = jax.tree.leaves(out["vmap"]), jax.tree.leaves(out["map"])
    assert len(flat_v) == len(flat_m)
    for a, b in zip(flat_v, flat_m, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6)


def test_env_batch_is_validated():
    with pytest.raises(ValueError, match="ddpg.env_batch"):
        ddpg_her.DDPGHERConfig(env_batch="pmap")


def test_seed_vmapped_driver_evaluates_only_on_evaluation_cycles():
    """With seeds vmapped, the evaluation stays a conditional (a batched predicate would run its episodes in
    every cycle) and the metrics are those of the seeds run one by one."""
    cfg = replace(SMALL, hidden=(16,), num_envs=2, n_batches=2, batch_size=16, eval_envs=4, eval_every=2,
                  buffer_episodes=16)
    trainer = ddpg_her.make_trainer(PointGoal(), cfg, seeds=2)
    carry = trainer.init(jax.random.PRNGKey(0))
    assert " conditional(" in trainer.run.lower(carry, 4).compile().as_text()
    _, m = trainer.run(carry, 4)
    ev = np.asarray(m["eval_success"])  # [seeds, cycles]
    assert np.isnan(ev[:, 0::2]).all() and not np.isnan(ev[:, 1::2]).any()
    one = ddpg_her.make_trainer(PointGoal(), cfg)
    for i, k in enumerate(jax.random.split(jax.random.PRNGKey(0), 2)):
        _, mi = one.run(one.init(k), 4)
        np.testing.assert_allclose(np.asarray(mi["eval_success"]), ev[i], rtol=1e-6)
        np.testing.assert_allclose(np.asarray(mi["critic_loss"]), np.asarray(m["critic_loss"])[i], rtol=1e-4)


def test_bfloat16_layers_keep_float32_parameters_and_outputs():
    """``ddpg.dtype=bfloat16`` computes the dense layers in bfloat16 (a GPU speed setting); parameters,
    actions, Q-values and the losses stay float32 and the learner still trains."""
    cfg = replace(SMALL, hidden=(16,), num_envs=2, n_batches=2, batch_size=16, eval_envs=0, buffer_episodes=16,
                  dtype="bfloat16")
    trainer = ddpg_her.make_trainer(PointGoal(), cfg)
    carry, m = trainer.run(trainer.init(jax.random.PRNGKey(0)), 3)
    assert all(x.dtype == np.float32 for x in jax.tree.leaves(carry.agent.actor))
    loss = np.asarray(m["critic_loss"])
    assert loss.dtype == np.float32 and np.isnan(loss[0]) and np.isfinite(loss[1:]).all()  # cycle 0 collects only
    acts = ddpg_her.policy(carry.agent, np.zeros((3, 4), np.float32), np.zeros(3, np.int32))
    assert acts.dtype == np.float32
    with pytest.raises(ValueError, match="ddpg.dtype must be one of"):
        ddpg_her.DDPGHERConfig(dtype="float16")


def _driver(n: int = 2, n_eval: int = 4, eval_every: int = 1):
    cfg = replace(SMALL, hidden=(16,), num_envs=n, n_batches=2, batch_size=16, eval_envs=n_eval,
                  eval_every=eval_every, buffer_episodes=16)
    return cfg, ddpg_her.make_trainer(PointGoal(), cfg)


def test_cycle_zero_only_collects_and_evaluation_episodes_stay_out_of_the_ring():
    """A cycle learns on what is stored, then collects: cycle 0 leaves the policy as initialised. The
    evaluation episodes share the cycle's rollout but never reach the ring, the normalisers or env_steps."""
    cfg, trainer = _driver()
    T = PointGoal.episode_length
    carry = trainer.init(jax.random.PRNGKey(0))
    one, m1 = trainer.run(carry, 1)
    for a, b in zip(jax.tree.leaves(carry.agent.actor), jax.tree.leaves(one.agent.actor), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(one.buffer.size[0]) == cfg.num_envs
    assert float(one.agent.obs_norm.count[0]) == cfg.num_envs * (T + 1)
    assert int(m1["env_steps"][0]) == cfg.num_envs * T and int(m1["eval_env_steps"][0]) == 0
    assert np.isnan(np.asarray(m1["critic_loss"][0])) and np.isfinite(np.asarray(m1["eval_success"][0]))
    two, m2 = trainer.run(one, 1)
    changed = [not np.array_equal(np.asarray(a), np.asarray(b))
               for a, b in zip(jax.tree.leaves(one.agent.actor), jax.tree.leaves(two.agent.actor), strict=True)]
    assert any(changed) and int(two.buffer.size[0]) == 2 * cfg.num_envs
    assert int(m2["eval_env_steps"][0]) == cfg.num_envs * T and np.isfinite(np.asarray(m2["critic_loss"][0]))


def test_evaluation_runs_the_deterministic_policy_beside_the_exploring_episodes():
    """On an evaluation cycle one rollout of num_envs + eval_envs episodes runs: the first num_envs explore
    (and are stored), the rest act deterministically; the evaluation's success is theirs."""
    cfg, trainer = _driver(n_eval=16)
    n, n_eval = cfg.num_envs, cfg.eval_envs
    carry = trainer.init(jax.random.PRNGKey(1))
    _, k_roll, _ = jax.random.split(carry.key, 3)  # the cycle's own split
    noisy, _ = trainer.rollout(carry.agent, k_roll, n + n_eval, True)
    greedy, _ = trainer.rollout(carry.agent, k_roll, n + n_eval, False)
    after, m = trainer.run(carry, 1)
    np.testing.assert_allclose(np.asarray(after.buffer.act[0, :n]), np.asarray(noisy.act[:n]), rtol=1e-6)
    env = PointGoal()
    reached = np.asarray(env.compute_reward(greedy.ag[:, 1:], greedy.goal[:, None]) == 0.0).any(1)
    assert 0.0 < reached[n:].mean() < 1.0  # an evaluation that some episodes pass and some fail
    np.testing.assert_allclose(float(m["eval_success"][0]), reached[n:].mean(), rtol=1e-6)
    assert not np.allclose(np.asarray(noisy.act[n:]), np.asarray(greedy.act[n:]))  # the noise is real
