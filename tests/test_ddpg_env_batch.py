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
    assert loss.dtype == np.float32 and np.isfinite(loss).all()
    acts = ddpg_her.policy(carry.agent, np.zeros((3, 4), np.float32), np.zeros(3, np.int32))
    assert acts.dtype == np.float32
    with pytest.raises(ValueError, match="ddpg.dtype must be one of"):
        ddpg_her.DDPGHERConfig(dtype="float16")
