"""Will the run fit? A host-side estimate of a run's device memory, checked before anything compiles.

Many seeds (``--seeds 1000``) otherwise compile for a minute and then die inside XLA with a trace of the
allocator. The run state's size is known without computing anything: ``jax.eval_shape`` of one seed's
``init`` gives every leaf's shape and dtype (learner stack, teacher, env batch, replay buffers), and vmapping
over seeds multiplies it by the seed count. A chunk holds its input state, its output state and the
rollout's temporaries at once: XLA's ``memory_analysis`` of the compiled Door-Key quick-preset chunk on CPU
puts arguments + outputs + temporaries at 3.2x the state for one seed and 4.0x for four, hence the default
factor of 5.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

#: device bytes of a running chunk per byte of state (input, output, the rollout's temporaries; measured
#: 3.2x-4.0x, see the module docstring)
DEFAULT_FACTOR = 5.0

#: Set to anything but "" or "0" to skip the memory check of every run (as ``--skip-memory-check`` does).
SKIP_ENV = "LSTS_SKIP_MEMORY_CHECK"


def skip_requested() -> bool:
    """Whether the environment asks to skip the memory check (:data:`SKIP_ENV`)."""
    return os.environ.get(SKIP_ENV, "") not in ("", "0")


class MemoryEstimateError(ValueError):
    """The run will not fit the device: one line with the estimate, the memory there and the seeds that fit."""


def tree_bytes(tree: Any) -> int:
    """Bytes of every array leaf of ``tree`` (concrete arrays or ``ShapeDtypeStruct``)."""
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def state_bytes_per_seed(init_fn: Callable[[jax.Array], Any], key: jax.Array) -> int:
    """Bytes of one seed's run state, from shapes alone (``jax.eval_shape``: traced, never run)."""
    return tree_bytes(jax.eval_shape(init_fn, key))


def estimate_run_bytes(init_fn: Callable[[jax.Array], Any], key: jax.Array, num_seeds: int,
                       factor: float = DEFAULT_FACTOR) -> int:
    """Device bytes a run of ``num_seeds`` vmapped seeds needs: one seed's state (``init_fn`` unvmapped,
    ``key`` one PRNG key) times the seeds times ``factor``."""
    return int(math.ceil(state_bytes_per_seed(init_fn, key) * num_seeds * factor))


def _read_int(path: str) -> int | None:
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def host_available_bytes() -> int | None:
    """Memory a new allocation on the host can get: MemAvailable, capped by a cgroup (v2) limit."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    limit, used = _read_int("/sys/fs/cgroup/memory.max"), _read_int("/sys/fs/cgroup/memory.current")
    if limit is not None and used is not None:
        avail = min(avail, max(limit - used, 0))
    return avail


def device_memory_bytes(device: Any = None) -> int | None:
    """Free memory of ``device`` (default: the first device) in bytes, None when it cannot be told.

    Accelerators report their allocator's ``bytes_limit`` (what XLA may use, after its preallocation
    fraction) less ``bytes_in_use``; the CPU reports nothing, so its memory is the host's available RAM.
    """
    device = jax.devices()[0] if device is None else device
    stats = None
    try:
        stats = device.memory_stats()
    except Exception:  # some backends raise instead of returning None
        stats = None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    if getattr(device, "platform", None) == "cpu":
        return host_available_bytes()
    return None


def _gib(n: float) -> str:
    return f"{n / 2**30:.2f} GiB" if n >= 2**30 else f"{n / 2**20:.1f} MiB"


def check_fits(init_fn: Callable[[jax.Array], Any], key: jax.Array, num_seeds: int, *, devices: int = 1,
               device: Any = None, available: int | None = None, factor: float = DEFAULT_FACTOR) -> int:
    """Raise :class:`MemoryEstimateError` (one line, how many seeds would fit) unless ``num_seeds`` seeds,
    split over ``devices`` devices, fit each device's memory; returns the per-device estimate in bytes.

    ``available`` overrides the free memory of ``device`` (default :func:`device_memory_bytes`); when it is
    unknown nothing is refused.
    """
    if num_seeds < 1 or devices < 1:
        raise ValueError(f"num_seeds and devices must be >= 1, got {num_seeds} and {devices}")
    per_seed = state_bytes_per_seed(init_fn, key) * factor
    per_device_seeds = math.ceil(num_seeds / devices)
    need = int(math.ceil(per_seed * per_device_seeds))
    if available is None:
        available = device_memory_bytes(device)
    if available is None or need <= available:
        return need
    fit = int(available // per_seed) * devices if per_seed > 0 else num_seeds
    where = f"each of {devices} devices" if devices > 1 else "the device"
    advice = f"at most {fit} seed(s) fit; use --seeds {fit}" if fit >= 1 else "not even one seed fits"
    raise MemoryEstimateError(
        f"{num_seeds} seeds need about {_gib(need)} on {where} ({_gib(per_seed / factor)} of state per seed, "
        f"x{factor:g} while a chunk runs) but {_gib(available)} is free: {advice}"
        + (" or shard them over more --devices" if fit >= 1 else "; use a smaller config")
    )


def compiled_bytes(compiled: Any) -> int | None:
    """Bytes a compiled program holds while it runs, by XLA's memory analysis: arguments + outputs +
    temporaries, less the outputs that reuse argument buffers; None where the backend does not say."""
    try:
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
    except Exception:  # noqa: BLE001 - no analysis on this backend / object: nothing to check
        return None
    return int(total)


def check_compiled_fits(compiled: Any, num_seeds: int, *, available: int | None = None, device: Any = None,
                        what: str = "chunk") -> int | None:
    """Raise :class:`MemoryEstimateError` (one line) unless the compiled program of ``num_seeds`` vmapped
    seeds fits the free memory, before it first runs; returns its bytes (None: unknown, nothing refused).

    The state-size check (:func:`check_fits`) runs before compiling, but a program's temporaries can be far
    larger than its state (the paper network's patch tensors for 10 seeds x 256 envs on a CPU: 26 GB), and
    then the first chunk dies inside XLA's allocator after the whole compile."""
    need = compiled_bytes(compiled)
    if need is None or num_seeds < 1:
        return need
    if available is None:
        available = device_memory_bytes(device)
    if available is None or need <= available:
        return need
    fit = int(available // (need / num_seeds))
    advice = (f"at most about {fit} seed(s) fit; use --seeds {fit}" if fit >= 1 else
              "not even one seed fits; use fewer envs (--set ppo.num_envs=...) or a smaller preset")
    raise MemoryEstimateError(
        f"the compiled {what} of {num_seeds} seed(s) needs {_gib(need)} while it runs (XLA's memory analysis: "
        f"state, outputs and temporaries) but {_gib(available)} is free: {advice}")
