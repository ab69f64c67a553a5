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
