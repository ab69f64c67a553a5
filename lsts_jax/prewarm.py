"""A table's rows compiled ahead in worker processes, so that rows run at once do not wait on one interpreter.

Rows run at once (``lsts table --rows-at-once N``) are threads of one Python process: their traces take
turns on its interpreter lock, so eight rows starting together wait for each other's tracing (on one H200
the eight Door-Key rows took 25-257 s to compile at once, 15-36 s one at a time). Compiled programs cannot
be handed from one process to another, but the two on-disk caches carry them: a worker process traces and
compiles a row's programs (:func:`lsts_jax.driver.precompile`) into the traced-program cache and XLA's
persistent cache, and the row's own thread then finds both and loads its programs in about a second.

The worker rebuilds the row from names alone (the registry's env with the table's env options, the spec's
text, the algorithm's name and config), so it compiles exactly the programs the row would: the caches' keys
are made of the same parts. It never allocates the run's state, and on a GPU it does not pre-allocate the
device's memory (``XLA_PYTHON_CLIENT_PREALLOCATE=false`` unless the caller set a memory option), so the
workers fit beside the rows already running. A worker that fails costs only its row's own compile.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import jax

#: The XLA client memory variables: a caller who set one of them chose the workers' memory use too.
MEMORY_VARS = ("XLA_PYTHON_CLIENT_PREALLOCATE", "XLA_PYTHON_CLIENT_MEM_FRACTION", "XLA_PYTHON_CLIENT_ALLOCATOR")


@dataclass(frozen=True)
class WarmJob:
    """Everything a worker process needs to compile one table row's programs (all picklable)."""

    algo: str  # the row's algorithm name (``lsts_jax.experiment.ALGOS``)
    config: Any  # its config dataclass, as the table built it
    env_name: str  # the registry name (``envs_jax.registry.make``)
    env_options: Mapping[str, Any]  # the constructor options the table's env was built with
    spec_text: str  # the spec's text (``parse_spec`` rebuilds the graph)
    seeds: tuple[int, ...]
    eval_episodes: int
    xla_cache_dir: str  # the parent's ``jax_compilation_cache_dir``
    program_cache_dir: str | None  # the parent's traced-program cache (``program_cache.directory()``)
    min_compile_seconds: float = 1.0  # the parent's ``jax_persistent_cache_min_compile_time_secs``
    environment: Mapping[str, str] = field(default_factory=dict)  # variables set in the worker before JAX starts


def cache_settings() -> tuple[str, str | None, float] | None:
    """The parent's (XLA cache directory, traced-program cache directory, min compile seconds), or None when
    XLA's persistent cache is off (then a worker's compile could not reach the row)."""
    from lsts_jax import program_cache

    xla_dir = jax.config.jax_compilation_cache_dir
    if not xla_dir:
        return None
    return xla_dir, program_cache.directory(), float(jax.config.jax_persistent_cache_min_compile_time_secs)


def worker_environment() -> dict[str, str]:
    """Variables for a worker: no memory pre-allocation on a GPU unless the caller chose a memory setting."""
    if any(v in os.environ for v in MEMORY_VARS):
        return {}
    return {"XLA_PYTHON_CLIENT_PREALLOCATE": "false"}


def warm_row(job: WarmJob) -> float:
    """Compile ``job``'s row into the caches (in a worker process); returns the seconds it took."""
    for k, v in job.environment.items():  # before the worker's backend starts (the first array below)
        os.environ[k] = v
    from envs_jax.registry import make
    from lsts_jax import program_cache
    from lsts_jax.algorithms import make_algo
    from lsts_jax.driver import precompile
    from lsts_jax.spec import parse_spec

    t = time.time()
    jax.config.update("jax_compilation_cache_dir", job.xla_cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", job.min_compile_seconds)
    program_cache.set_directory(job.program_cache_dir)
    env, env_params = make(job.env_name, **dict(job.env_options))
    spec = parse_spec(job.spec_text)
    algo = make_algo(job.algo, job.config, env, env_params, spec)
    precompile(algo, list(job.seeds), job.eval_episodes, job.env_name, dict(job.env_options))
    return time.time() - t


class WarmPool:
    """Worker processes compiling rows ahead (``spawn``: a forked JAX process is not safe), one future per
    row. :meth:`wait` blocks until a row's programs are in the caches (a failed worker returns None: the row
    compiles itself); :meth:`close` stops the workers that have not started (``cancel``) or waits for them."""

    def __init__(self, jobs: Sequence[WarmJob], processes: int):
        self._pool = ProcessPoolExecutor(max_workers=max(1, min(processes, len(jobs))),
                                         mp_context=multiprocessing.get_context("spawn"))
        self._futures: dict[str, Future] = {j.algo: self._pool.submit(warm_row, j) for j in jobs}

    def wait(self, algo: str) -> float | None:
        """Seconds the worker compiled ``algo``'s row for, once done; None where it failed or never ran."""
        future = self._futures.get(algo)
        if future is None:
            return None
        try:
            return float(future.result())
        except BaseException:  # noqa: BLE001 - a worker's failure only costs the row's own compile
            return None

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for f in self._futures.values():
                f.cancel()
            for p in list(getattr(self._pool, "_processes", {}).values()):  # a compile still running
                p.terminate()
        self._pool.shutdown(wait=True, cancel_futures=cancel)
