"""Test-session settings: CPU only, and a persistent compilation cache so identical programs compile once."""

from __future__ import annotations

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# tests monkeypatch library functions, which a stored traced program would not see (tests of the program
# cache itself switch it on)
os.environ.setdefault("LSTS_PROGRAM_CACHE", "0")

import jax  # noqa: E402
import pytest  # noqa: E402

_cache = os.environ.get("LSTS_TEST_JAX_CACHE", os.path.join(tempfile.gettempdir(), "lsts-jax-test-cache"))
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture
def staggered(monkeypatch):
    """``make_algo`` returns the fake staggered run of tests/test_baselines.py (seed s stops after STOPS[s]
    chunks; no real compile), and tables draw no curves."""
    from lsts_jax import experiment
    from tests.test_baselines import _staggered_run

    def fake_make(name, config, env, env_params, spec):
        run = _staggered_run(spec)
        run.name, run.config = name, config
        return run

    monkeypatch.setattr(experiment, "make_algo", fake_make)
    monkeypatch.setattr(experiment, "plot_curves", lambda *a, **k: None)
    monkeypatch.setattr(experiment, "_warm_pool", lambda *a, **k: None)  # workers would build the real algos
