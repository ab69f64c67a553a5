"""``lsts table`` compiles the next row in a background thread while the current one runs; the rows' results
are those of compiling each row when it starts."""

from __future__ import annotations

import pytest

from envs_jax.registry import make
from lsts_jax import experiment
from lsts_jax.spec import parse_spec
from tests.test_baselines import _configs


@pytest.fixture(scope="module")
def doorkey():
    env, params = make("doorkey")
    return env, params, parse_spec(env.default_spec)


def _outcome(row):
    return [(e["seed"], e["interactions"], e["converged_at"], e["success_rate"]) for e in row["seeds"]]


def test_background_compile_of_staggered_rows(doorkey, staggered):
    """Fake staggered rows (seed s stops after a few chunks): the second row runs on its precompiled
    programs and gives the first row's outcome, as compiled in the foreground."""
    env, params, spec = doorkey
    seeds = [0, 1, 2]
    for mode in (True, False):
        s = experiment.run_table(env, params, "doorkey", spec, _configs(["gsrs", "scratch"]), seeds,
                                 progress=False, compact_seeds="off", background_compile=mode)
        rows = s["results"]
        assert _outcome(rows["gsrs"]) == _outcome(rows["scratch"])
        assert (rows["scratch"]["background_compile_seconds"] > 0) == mode
        assert rows["gsrs"]["background_compile_seconds"] == 0.0


@pytest.mark.slow
def test_next_row_compiles_in_the_background_with_the_same_results(doorkey, monkeypatch):
    env, params, spec = doorkey
    monkeypatch.setattr(experiment, "plot_curves", lambda *a, **k: None)
    configs = experiment.table_configs(["lsts", "scratch"], "doorkey", "quick", "quick",
                                       {"budget": 4_000, "ppo.num_envs": 8, "ppo.num_steps": 16,
                                        "chunk_iterations": 8})
    runs = {mode: experiment.run_table(env, params, "doorkey", spec, configs, [0], eval_episodes=4, progress=False,
                                       background_compile=mode)
            for mode in (True, False)}
    for algo in ("lsts", "scratch"):
        assert _outcome(runs[True]["results"][algo]) == _outcome(runs[False]["results"][algo])
    bg, serial = runs[True]["results"], runs[False]["results"]
    assert bg["lsts"]["background_compile_seconds"] == 0.0  # the first row compiles in the foreground
    assert bg["scratch"]["background_compile_seconds"] > 0.0
    assert all(r["background_compile_seconds"] == 0.0 for r in serial.values())
