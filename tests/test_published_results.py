"""Published numbers come from today's code and defaults, or are marked stale.

``bench/stale.py`` rebuilds, for every raw result file in bench/results/ that records a config, the config
today's code builds for the same command; a file with a stale row must be cited in a bench/RESULTS.md
section that says so ("stale" or "to be rerun"), so a default change cannot silently leave a published
number behind.
"""

from __future__ import annotations

import json
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).parents[1]


@pytest.fixture(scope="module")
def rows():
    from bench import stale

    return stale.main(["--results", str(ROOT / "bench" / "results")])


def _sections(text: str) -> list[str]:
    return re.split(r"\n(?=## )", text)


def test_every_result_file_with_a_config_is_checked(rows):
    tables = {r["file"] for r in rows if not r["row"].startswith("run ")}
    assert "doorkey_table.json" in tables  # an lsts table results.json is read row by row
    assert {r["status"] for r in rows} <= {"current", "stale", "unchecked"}
    assert any(r["status"] != "unchecked" for r in rows if r["row"].startswith("run "))  # lsts train runs too
    # a file of runs whose output is an lsts table's results.json is read row by row too
    table_runs = [r for r in rows if r["file"] == "doorkey_table_rows_at_once_h200.json"]
    assert table_runs and all(r["row"].startswith("run ") and ": " in r["row"] for r in table_runs)
    assert {r["status"] for r in table_runs} <= {"current", "stale"}


def test_stale_results_are_marked_stale_in_results_md(rows):
    text = (ROOT / "bench" / "RESULTS.md").read_text()
    stale_files = sorted({r["file"] for r in rows if r["status"] == "stale"})
    unmarked = []
    for name in stale_files:
        cited = [s for s in _sections(text) if name in s]
        assert cited, f"bench/results/{name} is not cited in bench/RESULTS.md"
        if not any(re.search(r"stale|to be rerun", s, re.I) for s in cited):
            unmarked.append(name)
    assert not unmarked, f"stale results not marked stale in bench/RESULTS.md: {unmarked}"


def test_a_changed_default_makes_a_stored_row_stale(rows):
    """The check can fail: a stored row whose config differs in one field is reported with that field."""
    import json

    from bench import stale

    data = json.loads((ROOT / "bench" / "results" / "doorkey_table.json").read_text())
    row = data["results"]["lsts"]
    before = stale.table_staleness(data)["lsts"]
    row["config"]["budget"] = row["config"]["budget"] + 1
    after = stale.table_staleness(data)["lsts"]
    assert "budget" in after and "budget" not in before


def test_result_neutral_fields_do_not_make_a_row_stale():
    """A stored row that differs from today's config only in how the networks are applied is today's result;
    any other difference still counts."""
    from lsts_jax.config import load_config, to_dict
    from lsts_jax.experiment import stale_fields

    cfg = load_config("lsts", "doorkey", "quick")
    row = {"config": json.loads(json.dumps(to_dict(cfg)))}  # as results.json stores it
    row["config"]["ppo"]["network"]["edge_apply"] = "select"
    assert stale_fields(row, cfg) == []
    row["config"]["ppo"]["ent_coef"] = 0.5
    assert stale_fields(row, cfg) == ["ppo.ent_coef"]


def test_a_row_stored_before_a_field_existed_matches_only_that_fields_earlier_value():
    """``ADDED_FIELDS``: a row without ``keep_tested_params`` is today's result while the field is False (the
    earlier behaviour), and stale once a config turns it on."""
    import dataclasses

    from lsts_jax.config import load_config, to_dict
    from lsts_jax.experiment import stale_fields

    cfg = load_config("lsts", "doorkey", "quick")
    row = {"config": json.loads(json.dumps(to_dict(cfg)))}
    del row["config"]["keep_tested_params"]
    assert stale_fields(row, cfg) == []
    assert stale_fields(row, dataclasses.replace(cfg, keep_tested_params=True)) == ["keep_tested_params"]


def test_a_ddpg_row_stored_before_ddpg_dtype_is_current_at_float32():
    import dataclasses

    from lsts_jax.config import load_config, to_dict
    from lsts_jax.experiment import stale_fields

    cfg = load_config("lsts", "panda_push2", "paper")
    row = {"config": json.loads(json.dumps(to_dict(cfg)))}
    del row["config"]["ddpg"]["dtype"]
    assert stale_fields(row, cfg) == []
    bf16 = dataclasses.replace(cfg, ddpg=dataclasses.replace(cfg.ddpg, dtype="bfloat16"))
    assert stale_fields(row, bf16) == ["ddpg.dtype"]


def test_a_changed_env_default_makes_a_stored_run_stale():
    """The env's constructor options are checked too: a Panda run stored before ``env_config`` existed, with
    no ``n_substeps`` set, ran at the old 8 ms step and is stale; one that set it explicitly is not; a
    recorded ``env_config`` is compared as stored."""
    from bench import stale
    from envs_jax.registry import constructor_options

    assert stale.env_staleness("panda_push2", {}, None) == ["env.n_substeps"]
    assert stale.env_staleness("panda_push2", {"n_substeps": 5}, None) == []
    assert stale.env_staleness("doorkey", {}, None) == [] and stale.env_staleness("my_envs:make", {}, None) == []
    recorded = constructor_options("doorkey", {})
    assert stale.env_staleness("doorkey", {}, recorded) == []
    assert stale.env_staleness("doorkey", {}, {**recorded, "max_steps_in_episode": 100}) == [
        "env.max_steps_in_episode"]
