"""The memory estimate: shapes from eval_shape, times seeds and the factor, and a refusal that says what fits."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from lsts_jax import memory
from lsts_jax.memory import (
    MemoryEstimateError,
    check_fits,
    device_memory_bytes,
    estimate_run_bytes,
    state_bytes_per_seed,
)


def fake_init(key):
    """A run state of known size: 1000 f32 + 10 x 10 i32 + a key (2 u32) = 4408 bytes."""
    return {"w": jax.random.normal(key, (1000,)), "n": jnp.zeros((10, 10), jnp.int32), "key": key}


KEY = jax.random.PRNGKey(0)


def test_estimate_from_shapes():
    assert state_bytes_per_seed(fake_init, KEY) == 4000 + 400 + 8
    assert estimate_run_bytes(fake_init, KEY, 5, factor=3.0) == 3 * 5 * 4408
    assert estimate_run_bytes(fake_init, KEY, 1, factor=1.0) == 4408


def test_estimate_matches_the_vmapped_state():
    keys = jax.random.split(KEY, 7)
    real = memory.tree_bytes(jax.vmap(fake_init)(keys))
    assert real == estimate_run_bytes(fake_init, KEY, 7, factor=1.0)


def test_check_fits_passes_and_refuses_with_the_seeds_that_fit():
    per = int(4408 * memory.DEFAULT_FACTOR)
    assert check_fits(fake_init, KEY, 10, available=10 * per) == 10 * per
    with pytest.raises(MemoryEstimateError) as e:
        check_fits(fake_init, KEY, 100, available=10 * per + 5)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("100 seeds need about")
    assert "at most 10 seed(s) fit; use --seeds 10" in msg
    with pytest.raises(MemoryEstimateError, match="at most 20 seed"):  # 2 devices, 10 each
        check_fits(fake_init, KEY, 100, devices=2, available=10 * per + 5)
    assert check_fits(fake_init, KEY, 20, devices=2, available=10 * per) == 10 * per
    with pytest.raises(MemoryEstimateError, match="not even one seed fits"):
        check_fits(fake_init, KEY, 1, available=100)


def test_unknown_memory_refuses_nothing():
    class Unknown:
        platform = "tpu"

        def memory_stats(self):
            return None

    assert device_memory_bytes(Unknown()) is None
    assert check_fits(fake_init, KEY, 10**6, device=Unknown()) > 0


def test_device_memory_from_allocator_stats_and_host():
    class GPU:
        platform = "gpu"

        def memory_stats(self):
            return {"bytes_limit": 80 * 2**30, "bytes_in_use": 2**30}

    assert device_memory_bytes(GPU()) == 79 * 2**30
    cpu = jax.devices("cpu")[0]
    free = device_memory_bytes(cpu)
    assert free is not None and 0 < free
    with open("/proc/meminfo") as f:
        total = int(next(ln for ln in f if ln.startswith("MemTotal:")).split()[1]) * 1024
    assert free <= total


def test_nothing_is_computed():
    big = lambda key: jnp.zeros((2**20, 2**20), jnp.float32)  # noqa: E731  4 TiB if it were allocated
    assert state_bytes_per_seed(big, KEY) == 2**42
    with pytest.raises(MemoryEstimateError):
        check_fits(big, KEY, 2)


def test_a_compiled_program_whose_temporaries_do_not_fit_is_refused_before_it_runs():
    """The state can be small while the program's temporaries are not (the paper network's patch tensors):
    XLA's memory analysis of the compiled chunk is checked against the free memory, with the seeds that fit."""
    def chunk(x):  # a 4-byte-per-element state, a 64x larger temporary
        return (jnp.outer(x, x)[:, :64] * 2.0).sum(axis=1)

    x = jnp.ones((4 * 4096,), jnp.float32)
    compiled = jax.jit(jax.vmap(chunk)).lower(x.reshape(4, 4096)).compile()
    need = memory.compiled_bytes(compiled)
    assert need is not None and need >= 4 * 4096 * 4  # at least the argument
    assert memory.check_compiled_fits(compiled, 4, available=need) == need
    with pytest.raises(MemoryEstimateError, match=r"compiled chunk of 4 seed\(s\) needs .* use --seeds 2"):
        memory.check_compiled_fits(compiled, 4, available=need // 2 + 1)
    with pytest.raises(MemoryEstimateError, match="not even one seed fits"):
        memory.check_compiled_fits(compiled, 4, available=1)
    assert memory.compiled_bytes(object()) is None  # no analysis: nothing is refused
    assert memory.check_compiled_fits(object(), 4, available=1) is None


def test_the_driver_refuses_a_chunk_that_does_not_fit_and_an_allocator_failure_is_one_line(monkeypatch):
    """``train`` checks the compiled chunk before the first one runs (MemoryEstimateError), and an
    out-of-memory inside a chunk ends as a TrainingError line instead of XLA's traceback."""
    from envs_jax import make
    from lsts_jax.algorithms import make_algo
    from lsts_jax.config import apply_overrides, preset
    from lsts_jax.driver import TrainingError, train
    from lsts_jax.spec import parse_spec

    env, params = make("doorkey")
    cfg = apply_overrides(preset("quick"), {"ppo.num_envs": "4", "ppo.num_steps": "8", "chunk_iterations": "1",
                                            "budget": "64", "ppo.num_minibatches": "1"})
    algo = make_algo("lsts", cfg, env, params, parse_spec(env.default_spec))
    monkeypatch.setattr(memory, "device_memory_bytes", lambda device=None: 1024)
    monkeypatch.setattr(memory, "check_fits", lambda *a, **k: 0)  # only the compiled check is under test
    with pytest.raises(MemoryEstimateError, match="compiled chunk of 1 seed"):
        train(algo, [0], progress=False, eval_episodes=1)

    monkeypatch.undo()

    def exhausted(state):
        raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 26479004440 bytes.")

    from lsts_jax.driver import finish_chunk, launch_chunk

    def run_chunk(program, state, n):  # as the training loop runs a chunk: dispatched, then waited for
        return finish_chunk(launch_chunk(program, state, n), n)

    with pytest.raises(TrainingError, match="out of device memory in a chunk of 3 seed.*26479004440"):
        run_chunk(exhausted, {"x": jnp.zeros((3, 2))}, 3)
    assert float(run_chunk(lambda st: st["x"].sum(), {"x": jnp.ones((3, 2))}, 3)) == 6.0
