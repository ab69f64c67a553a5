"""DDPG + HER driver: ``env_batch="map"`` (a loop over single envs, for MJX on CPU) equals ``"vmap"``."""

from __future__ import annotations

from dataclasses import replace

import jax
import numpy as np
import pytest

from lsts_jax.agents import ddpg_her
from tests.test_panda import SMALL, PointGoal


def test_map_batching_gives_the_vmap_run():
    cfg = replace(SMALL, num_cycles=4, eval_every=2, eval_envs=4, n_batches=4, num_envs=3)
    out = {}
    for mode in ("vmap", "map"):
        _, metrics = ddpg_her.train(PointGoal(), replace(cfg, env_batch=mode), jax.random.PRNGKey(0))
        out[mode] = jax.device_get(metrics)
    for k in out["vmap"]:
        np.testing.assert_allclose(out["map"][k], out["vmap"][k], rtol=1e-5, atol=1e-6, err_msg=k)


def test_env_batch_is_validated():
    with pytest.raises(ValueError, match="ddpg.env_batch"):
        ddpg_her.DDPGHERConfig(env_batch="pmap")
