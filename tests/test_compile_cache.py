"""The persistent compilation cache: a second identical run compiles nothing new; it can be turned off.

Each case runs ``lsts train`` in a fresh process (the cache matters across processes), at the tiny size of
tests/test_lsts.py, with ``XDG_CACHE_HOME`` in a temporary folder so the user's own cache is not touched.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from lsts_jax import compile_cache, program_cache

TINY = ["--seeds", "1", "--no-progress", "--no-checkpoint", "--eval-episodes", "4",
        "--set", "ppo.num_envs=8", "--set", "ppo.num_steps=8", "--set", "ppo.update_epochs=1",
        "--set", "ppo.num_minibatches=2", "--set", "ppo.network.hidden=16", "--set", "teacher.episodes_per_step=8",
        "--set", "teacher.window=8", "--set", "budget=768", "--set", "chunk_iterations=3"]


def _env(tmp_path, **env_vars: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", program_cache.ENV_VAR)}
    env.update(XDG_CACHE_HOME=str(tmp_path / "cache"), **env_vars)
    return env


def _train(tmp_path, out: str, **env_vars: str) -> subprocess.CompletedProcess:
    env = _env(tmp_path, **env_vars)
    return subprocess.run([sys.executable, "-m", "lsts_jax.cli", "train", "--out", str(tmp_path / out), *TINY],
                          env=env, capture_output=True, text=True, timeout=600)


def test_a_second_identical_run_hits_the_cache(tmp_path):
    cache = os.path.join(tmp_path, "cache", "lsts-jax", "xla")
    first = _train(tmp_path, "a")
    assert first.returncode == 0, first.stderr[-2000:]
    n = compile_cache.entries(cache)
    assert n > 0  # the chunk and the init (programs that compile in over a second) are stored
    second = _train(tmp_path, "b")
    assert second.returncode == 0, second.stderr[-2000:]
    assert compile_cache.entries(cache) == n  # every stored program came from the cache: nothing new
    # the traced programs (init, chunk) are kept beside it; the second run loaded them, with the same results
    programs = cache + "-programs"
    assert program_cache.entries(programs) == 2
    runs = [json.loads((tmp_path / d / "summary.json").read_text()) for d in ("a", "b")]
    assert runs[0]["seeds"] == runs[1]["seeds"]


def test_program_cache_falls_back_on_a_damaged_file_and_keys_on_the_env(tmp_path, monkeypatch):
    import jax.numpy as jnp

    from envs_jax import make

    monkeypatch.delenv(program_cache.ENV_VAR, raising=False)
    program_cache.set_directory(str(tmp_path))
    try:
        x = jnp.arange(4.0)
        f = lambda v: {"y": v * 2.0}  # noqa: E731
        first, hit = program_cache.compile_cached(f, x, "k")
        assert not hit and program_cache.entries() == 1
        again, hit = program_cache.compile_cached(f, x, "k")
        assert hit and float(again(x)["y"][3]) == 6.0
        (tmp_path / "k.pkl").write_bytes(b"not a program")
        fallback, hit = program_cache.compile_cached(f, x, "k")
        assert not hit and float(fallback(x)["y"][1]) == 2.0  # traced again, and the file replaced
        assert program_cache.compile_cached(f, x, "k")[1]
    finally:
        program_cache.set_directory(None)
    a, b = make("doorkey")[0], make("doorkey", obs_mode="minigrid")[0]
    assert program_cache.fingerprint(a) != program_cache.fingerprint(b)
    assert program_cache.fingerprint(a) == program_cache.fingerprint(make("doorkey")[0])
    class Mine(type(a)):  # a user's env class: its file enters the key
        pass

    assert program_cache.source_digest(Mine()) != program_cache.source_digest(a)
    parts = {"config": {"lr": 1e-3}}
    assert program_cache.program_key("chunk", parts, x) != program_cache.program_key("chunk", {"config": {}}, x)
    assert program_cache.program_key("chunk", parts, x) != program_cache.program_key("init", parts, x)


JIT_ONE = ("from lsts_jax import compile_cache; import jax, jax.numpy as jnp; jax.config.update("
           "'jax_persistent_cache_min_compile_time_secs', 0.0) if compile_cache.enable() else None; "
           "jax.jit(lambda x: jnp.sin(x) @ x)(jnp.ones((8, 8))).block_until_ready()")


@pytest.mark.parametrize("switch", ["0", "off"])
def test_the_environment_variable_turns_the_cache_off(tmp_path, switch):
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(XDG_CACHE_HOME=str(tmp_path), LSTS_COMPILATION_CACHE=switch)
    subprocess.run([sys.executable, "-c", JIT_ONE], env=env, check=True, timeout=300)
    assert compile_cache.entries(os.path.join(tmp_path, "lsts-jax", "xla")) == 0
    env["LSTS_COMPILATION_CACHE"] = str(tmp_path / "on")  # and a path moves it there
    subprocess.run([sys.executable, "-c", JIT_ONE], env=env, check=True, timeout=300)
    assert compile_cache.entries(str(tmp_path / "on")) > 0


def test_cache_dir_setting(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(compile_cache.ENV_VAR, raising=False)
    assert compile_cache.cache_dir_setting() == os.path.join(tmp_path, "lsts-jax", "xla")
    assert compile_cache.cache_dir_setting(enabled=False) is None
    for off in ("0", "off", "false", "none"):
        monkeypatch.setenv(compile_cache.ENV_VAR, off)
        assert compile_cache.cache_dir_setting() is None
    monkeypatch.setenv(compile_cache.ENV_VAR, str(tmp_path / "elsewhere"))
    assert compile_cache.cache_dir_setting() == str(tmp_path / "elsewhere")
    assert compile_cache.entries(None) == 0 and compile_cache.entries(str(tmp_path / "missing")) == 0


def test_compiler_options_lower_llvms_level_on_the_cpu_only(monkeypatch):
    """On a CPU a run compiles with LLVM's optimisation level 1 (a quarter off the cold compile, the same
    program speed); ``LSTS_CPU_OPT_LEVEL`` picks another or XLA's default; a level in ``XLA_FLAGS`` is the
    user's; other backends get nothing; a bad value is one ValueError naming the variable."""
    monkeypatch.delenv(compile_cache.OPT_LEVEL_VAR, raising=False)
    monkeypatch.setenv("XLA_FLAGS", "")
    assert compile_cache.compiler_options("cpu") == {"xla_backend_optimization_level": 1}
    assert compile_cache.compiler_options("gpu") == {} and compile_cache.compiler_options("tpu") == {}
    monkeypatch.setenv(compile_cache.OPT_LEVEL_VAR, "3")
    assert compile_cache.compiler_options("cpu") == {"xla_backend_optimization_level": 3}
    monkeypatch.setenv(compile_cache.OPT_LEVEL_VAR, "default")
    assert compile_cache.compiler_options("cpu") == {}
    monkeypatch.setenv(compile_cache.OPT_LEVEL_VAR, "fast")
    with pytest.raises(ValueError, match="LSTS_CPU_OPT_LEVEL must be one of 0, 1, 2, 3, default"):
        compile_cache.compiler_options("cpu")
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_optimization_level=2")
    assert compile_cache.compiler_options("cpu") == {}


def test_a_bad_opt_level_is_one_line_before_anything_runs(tmp_path):
    env = _env(tmp_path, LSTS_CPU_OPT_LEVEL="fast")
    r = subprocess.run([sys.executable, "-m", "lsts_jax.cli", "train", "--out", str(tmp_path / "r"), *TINY],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "lsts train: error: LSTS_CPU_OPT_LEVEL must be one of 0, 1, 2, 3, default; got 'fast'"]
    assert not (tmp_path / "r").exists()
