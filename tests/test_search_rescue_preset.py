"""Search-and-Rescue's quick preset: entropy 0.01, lr 3e-4, gamma 0.95 on this env only.

Why (config.SEARCH_RESCUE_QUICK): at entropy 0.001 the Key edge collapsed onto a no-op; at lr 1e-3 the
actor's tanh units saturated and it gave one action distribution in every state; at gamma 0.99 a no-op in
front of the fire cost too little for the greedy policy to extinguish."""

from __future__ import annotations

import pytest

from lsts_jax.config import QUICK_ENV_OVERRIDES, SEARCH_RESCUE_QUICK, load_config
from lsts_jax.experiment import table_configs

TABLE_ALGOS = ("lsts", "lsts_ct", "dirl_c", "dirl", "scratch")


def test_quick_preset_on_search_rescue_has_entropy_lr_and_gamma():
    assert SEARCH_RESCUE_QUICK == {"ppo.ent_coef": 0.01, "ppo.lr": 3e-4, "ppo.gamma": 0.95}
    assert QUICK_ENV_OVERRIDES["search_rescue"] is SEARCH_RESCUE_QUICK
    cfg = load_config("lsts", "search_rescue", "quick")
    assert (cfg.ppo.ent_coef, cfg.ppo.lr, cfg.ppo.gamma) == (0.01, 3e-4, 0.95)
    # the rest of the quick preset is Door-Key's
    dk = load_config("lsts", "doorkey", "quick")
    assert (cfg.ppo.num_envs, cfg.task.edge_budget, cfg.budget) == (dk.ppo.num_envs, dk.task.edge_budget, dk.budget)


@pytest.mark.parametrize("sizes", ["quick", "paper"])
def test_table_rows_on_search_rescue_get_the_preset_learner(sizes):
    """Every row of the table the README asks for (``lsts table --env search_rescue --preset quick``)."""
    configs = table_configs(list(TABLE_ALGOS), "search_rescue", "quick", sizes, {})
    got = {a: (c.ppo.ent_coef, c.ppo.lr, c.ppo.gamma) for a, c in configs.items()}
    assert got == dict.fromkeys(TABLE_ALGOS, (0.01, 3e-4, 0.95))


def test_door_key_and_other_presets_keep_the_paper_learner():
    """Door-Key's published quick numbers rest on entropy 0.001, lr 1e-3, gamma 0.99; only the quick preset on
    this env changes (nav's has its own entropy)."""
    paper = (0.001, 1e-3, 0.99)
    for env, name in (("doorkey", "quick"), ("search_rescue", "paper")):
        p = load_config("lsts", env, name).ppo
        assert (p.ent_coef, p.lr, p.gamma) == paper
    nav = load_config("lsts", "nav", "quick").ppo
    assert (nav.lr, nav.gamma) == paper[1:]
    dk = table_configs(list(TABLE_ALGOS), "doorkey", "quick", "paper", {})
    assert {a: (c.ppo.ent_coef, c.ppo.lr, c.ppo.gamma) for a, c in dk.items()} == dict.fromkeys(TABLE_ALGOS, paper)


def test_an_explicit_override_still_wins():
    overrides = {"ppo.ent_coef": "0.003", "ppo.lr": "1e-3", "ppo.gamma": "0.99"}
    p = load_config("lsts", "search_rescue", "quick", overrides).ppo
    assert (p.ent_coef, p.lr, p.gamma) == (0.003, 1e-3, 0.99)
