"""The public API (``import lsts_jax as L``): exports, the algorithm registry, ``load_config`` and its field docs,
``jax.jit(jax.vmap(algo.run))`` over seeds, and the CLI flags that became config fields."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import lsts_jax as L
from lsts_jax import algorithms
from lsts_jax.config import describe, field_doc, load_config

#: a tiny Door-Key LSTS config: 8 envs x 8 steps per iteration, 2 iterations per chunk, 2048 interactions
TINY = {"ppo.num_envs": 8, "ppo.num_steps": 8, "ppo.num_minibatches": 2, "ppo.update_epochs": 1,
        "ppo.network.hidden": 16, "chunk_iterations": 2, "budget": 2048, "teacher.episodes_per_step": 8}


def test_exports_and_lazy_import():
    for name in ("parse_spec", "SpecError", "make_env", "load_config", "make_algo", "train", "load_run",
                 "Algorithm", "__version__"):
        assert hasattr(L, name), name
    # ``import lsts_jax`` alone loads no JAX (``lsts --help`` stays fast)
    code = "import sys, lsts_jax; assert 'jax' not in sys.modules, 'jax imported'"
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})
    with pytest.raises(AttributeError):
        L.no_such_name  # noqa: B018


def test_public_names_stay_functions_after_their_modules_are_imported():
    """Importing a submodule binds it on the package: no public name may be shadowed by a module of the
    same name (``L.train`` once was, after ``import lsts_jax.train``), in a fresh process."""
    code = ("import importlib, pkgutil, lsts_jax as L\n"
            "for m in pkgutil.iter_modules(L.__path__): importlib.import_module('lsts_jax.' + m.name)\n"
            "import types\n"
            "bad = [n for n in L.__all__ if isinstance(getattr(L, n), types.ModuleType)]\n"
            "assert not bad, bad\n"
            "assert callable(L.train) and L.train.__module__ == 'lsts_jax.driver'")
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})


def test_registry_covers_every_algorithm_and_decides_the_learner():
    assert set(algorithms.ALGOS) == {"lsts", "lsts_ct", "dirl", "dirl_c", "tscl", "qrm", "gsrs", "scratch"}
    assert {a: algorithms.learner_kind(a, "doorkey") for a in algorithms.ALGOS} == {
        "lsts": "ppo", "lsts_ct": "ppo", "dirl": "ppo", "dirl_c": "ppo", "tscl": "ppo", "qrm": "dqn",
        "gsrs": "ppo", "scratch": "ppo"}
    assert algorithms.learner_kind("lsts", "panda_push2") == "ddpg_her"
    assert algorithms.learner_kind("lsts", "PandaPush2-v0") == "ddpg_her"  # registry ids too
    with pytest.raises(ValueError, match="not supported on panda_push2"):
        algorithms.entry("lsts_ct", "panda_push2")
    with pytest.raises(ValueError, match="algo must be one of"):
        algorithms.entry("ppo")
    # the CLI's copy of the names (kept import-free) is the registry's
    from lsts_jax.cli import ALGO_NAMES

    assert ALGO_NAMES == algorithms.ALGOS


def test_load_config_types_overrides_and_scopes():
    for a in algorithms.ALGOS:
        cfg = load_config(a, "doorkey", "quick", {"budget": "60000"})
        assert isinstance(cfg, algorithms.entry(a).config_class) and cfg.budget == 60_000
    assert type(load_config("lsts", "panda_push2")).__name__ == "LSTSHERConfig"
    assert load_config("lsts_ct").task.continue_tasks and not load_config("lsts").task.continue_tasks
    # a shared key reaches every algorithm built from the LSTS base; a scoped one only its own algorithm
    over = {"ppo.ent_coef": "0.02", "gsrs.shaping_terminal": "keep", "edge_interactions": "1000"}
    assert load_config("dirl", overrides=over).ppo.ent_coef == 0.02
    assert load_config("dirl", overrides=over).edge_interactions == 1000
    assert load_config("gsrs", overrides=over).shaping_terminal == "keep"
    assert load_config("scratch", overrides=over).shaping_terminal == "zero"  # the default
    with pytest.raises(ValueError, match="unknown config field 'ppo.lrr'"):
        load_config("lsts", overrides={"ppo.lrr": 1})
    with pytest.raises(ValueError, match="gsrs: .*shaping_terminal"):
        load_config("gsrs", overrides={"gsrs.shaping_terminal": "sometimes"})


def test_every_config_field_has_a_meaning():
    """``lsts config show`` prints a one-line meaning beside every key of every algorithm's config."""
    missing = []
    for env in ("doorkey", "panda_push2"):
        for a in algorithms.ALGOS:
            try:
                cfg = load_config(a, env)
            except ValueError:
                continue  # not supported on this env
            missing += [f"{type(cfg).__name__}.{k}" for k, _, doc in describe(cfg) if not doc.strip()]
    assert not missing, f"config fields without a doc: {sorted(set(missing))}"
    assert "interactions" in field_doc(type(load_config("lsts")), "budget")
    assert dataclasses.is_dataclass(load_config("lsts"))


@pytest.mark.slow  # over 30 s on a 2-core CPU with a cold compilation cache
def test_vmapped_run_equals_single_runs():
    """The whole curriculum is one jittable function of a key: vmapped over 2 seeds it equals 2 single runs."""
    env, env_params = L.make_env("doorkey")
    spec = L.parse_spec(env.default_spec)
    algo = L.make_algo("lsts", L.load_config("lsts", "doorkey", "quick", TINY), env, env_params, spec)
    assert isinstance(algo, L.Algorithm) and algo.learner == "ppo" and algo.name == "lsts"
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    batched = jax.jit(jax.vmap(algo.run))(keys)
    single_fn = jax.jit(algo.run)
    for i in range(2):
        single = single_fn(keys[i])
        assert int(single.interactions) == int(batched.interactions[i]) == 2048
        np.testing.assert_array_equal(np.asarray(single.teacher.status), np.asarray(batched.teacher.status[i]))
        np.testing.assert_array_equal(np.asarray(single.edge_episodes), np.asarray(batched.edge_episodes[i]))
        for a, b in zip(jax.tree.leaves(single.learner.params), jax.tree.leaves(batched.learner.params),
                        strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b[i]), rtol=1e-4, atol=1e-5)
    assert not bool(np.asarray(jax.vmap(algo.running)(batched)).any())


def test_every_algorithm_has_the_protocol():
    env, env_params = L.make_env("doorkey")
    spec = L.parse_spec(env.default_spec)
    for a in algorithms.ALGOS:
        algo = L.make_algo(a, load_config(a), env, env_params, spec)
        assert isinstance(algo, L.Algorithm), a
        assert algo.name == a and algo.learner == algorithms.learner_kind(a)
        assert algorithms.config_of(algo) == load_config(a)  # TSCL too, which runs as an LSTS config
        assert set(algo.eval_modes) <= {False, True} and algo.eval_modes
    with pytest.raises(ValueError, match="needs a DiRLConfig"):
        L.make_algo("dirl", load_config("lsts"), env, env_params, spec)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "lsts_jax.cli", *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})


@pytest.mark.parametrize("args, instead", [
    (["train", "--budget", "3e6"], "--set budget=3e6"),
    (["train", "--start", "reset"], "--set task.start=reset"),
    (["table", "--quick", "--dirl-k", "1000"], "--set edge_interactions=1000"),
    (["table", "--quick", "--eval-budget", "1e7"], "--set train_until=1e7"),
    (["table", "--quick", "--full-task-envs", "64"], "--set scratch.ppo.num_envs=64"),
    (["table", "--quick", "--dirl-envs", "64"], "--set dirl.ppo.num_envs=64"),
    (["table", "--quick", "--budget", "5e5"], "--set budget=5e5"),
])
def test_retired_flags_say_what_to_write(args, instead):
    r = _cli(*args)
    assert r.returncode == 2 and instead in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_cli_help_lists_envs_and_config_show():
    from envs_jax.registry import _ENTRIES

    for cmd in ("train", "table"):
        out = _cli(cmd, "--help").stdout
        assert all(e.cli_name in out for e in _ENTRIES), cmd
        assert "--budget" not in out  # retired flags are hidden
    r = _cli("config", "show", "--algo", "dirl", "--set", "budget=1e5")
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("budget "))
    assert "100000" in line and "#" in line
    assert _cli("bench", "--help").returncode == 0
