"""Rows compiled ahead in worker processes (lsts_jax.prewarm): the worker's programs are the row's own, so the
row loads them from the caches; a table that uses workers gives each row the result it gives alone."""

from __future__ import annotations

import os

import jax
import pytest

from envs_jax.registry import make
from lsts_jax import compile_cache, experiment, prewarm, program_cache
from lsts_jax.algorithms import make_algo
from lsts_jax.driver import compile_programs
from lsts_jax.spec import parse_spec
from tests.test_baselines import _configs

SEEDS = [0, 1]


@pytest.fixture
def own_caches(tmp_path, monkeypatch):
    """Fresh XLA and traced-program caches for this test (every program stored), restored afterwards."""
    monkeypatch.delenv(program_cache.ENV_VAR, raising=False)  # the workers inherit the environment
    old = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    xla, programs = str(tmp_path / "xla"), str(tmp_path / "xla-programs")
    os.makedirs(xla)
    jax.config.update("jax_compilation_cache_dir", xla)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    program_cache.set_directory(programs)
    try:
        yield xla, programs
    finally:
        program_cache.set_directory(None)
        jax.config.update("jax_compilation_cache_dir", old[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", old[1])


def _stamps(directory: str) -> dict[str, int]:
    return {n: os.stat(os.path.join(directory, n)).st_mtime_ns for n in os.listdir(directory)}


@pytest.mark.slow  # a worker process's start and compile: over 30 s on a 2-core CPU
def test_a_worker_compiles_the_rows_own_programs(own_caches):
    """A worker process compiles a tiny DiRL^c row; the row's own compile in this process then finds its traced
    programs (no file added or rewritten) and XLA's compiled ones (no new entry)."""
    xla, programs = own_caches
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    config = _configs(["dirl_c"])["dirl_c"]
    settings = prewarm.cache_settings()
    assert settings == (xla, programs, 0.0)
    job = prewarm.WarmJob("dirl_c", config, "doorkey", {}, spec.text, tuple(SEEDS), 4, *settings,
                          environment=prewarm.worker_environment())
    pool = prewarm.WarmPool([job], processes=1)
    seconds = pool.wait("dirl_c")
    pool.close()
    assert seconds is not None and seconds > 0
    assert program_cache.entries(programs) == 2  # the init and the chunk
    before, entries = _stamps(programs), compile_cache.entries(xla)
    assert entries >= 3  # init, chunk and the final evaluation
    algo = make_algo("dirl_c", config, env, params, spec)
    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in SEEDS])
    _, _, _, evaluation = compile_programs(algo, keys, "doorkey", {}, 4)
    evaluation.result(reraise=True)
    assert _stamps(programs) == before
    assert compile_cache.entries(xla) == entries


def test_a_failed_worker_costs_only_its_rows_compile():
    assert prewarm.WarmPool([], processes=2).wait("lsts") is None
    job = prewarm.WarmJob("no_such_algo", None, "doorkey", {}, "Key1", (0,), 4, "/nonexistent", None)
    pool = prewarm.WarmPool([job], processes=1)
    assert pool.wait("no_such_algo") is None
    pool.close()


def test_workers_are_used_only_with_a_cache_and_more_than_one_row(own_caches, monkeypatch):
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    configs = _configs(["scratch", "dirl_c"])
    args = (configs, "doorkey", {}, spec, SEEDS, 4)
    assert experiment._warm_pool(["scratch"], *args, 2, None, False) is None  # one row: nothing to overlap
    assert experiment._warm_pool(["scratch", "dirl_c"], *args, 2, 0, False) is None  # switched off
    jax.config.update("jax_compilation_cache_dir", None)  # the fixture puts it back
    assert prewarm.cache_settings() is None
    assert experiment._warm_pool(["scratch", "dirl_c"], *args, 2, None, False) is None  # no cache to carry them
    with pytest.raises(ValueError, match="--compile-processes must be an integer >= 0"):
        experiment.run_table(env, params, "doorkey", spec, configs, SEEDS, progress=False, rows_at_once=2,
                             compile_processes=-1)
    assert prewarm.worker_environment() in ({}, {"XLA_PYTHON_CLIENT_PREALLOCATE": "false"})
    monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.2")
    assert prewarm.worker_environment() == {}  # the caller's memory choice stands


@pytest.mark.slow
def test_rows_compiled_ahead_give_the_results_of_rows_alone(own_caches, tmp_path):
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    algos = ["scratch", "dirl_c"]
    runs = {n: experiment.run_table(env, params, "doorkey", spec, _configs(algos), SEEDS, out=str(tmp_path / str(n)),
                                    progress=False, eval_episodes=4, rows_at_once=n, compile_processes=n)
            for n in (1, 2)}
    for a in algos:
        alone, ahead = runs[1]["results"][a], runs[2]["results"][a]
        assert [(e["interactions"], e["converged_at"], e["success_rate"]) for e in ahead["seeds"]] == \
               [(e["interactions"], e["converged_at"], e["success_rate"]) for e in alone["seeds"]]
        assert ahead["compiled_ahead_seconds"] > 0 and "compiled_ahead_seconds" not in alone


def test_worker_compiles_are_off_unless_asked_for():
    """On one GPU the rows compiled ahead all start running together and the table was no faster, so a table
    compiles its rows in their own threads unless --compile-processes asks for workers."""
    import inspect

    from lsts_jax.cli import build_parser

    assert build_parser().parse_args(["table", "--rows-at-once", "8"]).compile_processes == 0
    assert inspect.signature(experiment.run_table).parameters["compile_processes"].default == 0
    assert build_parser().parse_args(["table", "--compile-processes", "4"]).compile_processes == 4
