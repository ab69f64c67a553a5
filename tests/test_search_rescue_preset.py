"""Search-and-Rescue's quick preset: entropy 0.01 on this env only (the Key edge collapsed at 0.001)."""

from __future__ import annotations

import pytest

from lsts_jax.config import QUICK_ENV_OVERRIDES, SEARCH_RESCUE_QUICK, load_config
from lsts_jax.experiment import table_configs

TABLE_ALGOS = ("lsts", "lsts_ct", "dirl_c", "dirl", "scratch")


def test_quick_preset_on_search_rescue_has_entropy_0_01():
    assert SEARCH_RESCUE_QUICK == {"ppo.ent_coef": 0.01}
    assert QUICK_ENV_OVERRIDES["search_rescue"] is SEARCH_RESCUE_QUICK
    cfg = load_config("lsts", "search_rescue", "quick")
    assert cfg.ppo.ent_coef == 0.01
    # the rest of the quick preset is Door-Key's
    dk = load_config("lsts", "doorkey", "quick")
    assert (cfg.ppo.num_envs, cfg.task.edge_budget, cfg.budget) == (dk.ppo.num_envs, dk.task.edge_budget, dk.budget)


@pytest.mark.parametrize("sizes", ["quick", "paper"])
def test_table_rows_on_search_rescue_get_the_preset_entropy(sizes):
    """Every row of the table the README asks for (``lsts table --env search_rescue --preset quick``)."""
    configs = table_configs(list(TABLE_ALGOS), "search_rescue", "quick", sizes, {})
    assert {a: c.ppo.ent_coef for a, c in configs.items()} == dict.fromkeys(TABLE_ALGOS, 0.01)


def test_door_key_and_other_presets_keep_the_paper_entropy():
    """Door-Key's published quick numbers rest on entropy 0.001; only the quick preset on this env changes."""
    assert load_config("lsts", "doorkey", "quick").ppo.ent_coef == 0.001
    assert load_config("lsts", "search_rescue", "paper").ppo.ent_coef == 0.001
    assert {a: c.ppo.ent_coef for a, c in table_configs(list(TABLE_ALGOS), "doorkey", "quick", "paper", {}).items()} \
        == dict.fromkeys(TABLE_ALGOS, 0.001)


def test_an_explicit_override_still_wins():
    assert load_config("lsts", "search_rescue", "quick", {"ppo.ent_coef": "0.003"}).ppo.ent_coef == 0.003
