"""Runs past one device and one process: JAX's distributed runtime and a (seeds, envs) device mesh.

One global mesh spans every process's devices (``jax.devices()`` after :func:`initialize`). Axis ``seeds``
splits the vmapped seed axis (each seed's program stays on its devices); axis ``envs`` splits one seed's
environment batch, so its rollout runs data-parallel and the learner's loss, a mean over the minibatch,
becomes per-device partial sums that GSPMD all-reduces (the same mean, summed in another order: equal to
the one-device run up to float32 rounding). Every process runs the same program on the same host inputs
(the seeds' PRNG keys); :func:`to_host` gathers results for the host-side driver, and only the writer
(process 0) writes the run directory.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
from collections.abc import Iterator
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXES = ("seeds", "envs")
DISTRIBUTED = ("off", "auto")
#: environment variables under which ``jax.distributed.initialize()`` finds its cluster by itself
CLUSTER_VARS = ("SLURM_JOB_ID", "TPU_WORKER_HOSTNAMES", "MEGASCALE_COORDINATOR_ADDRESS", "OMPI_MCA_orte_hnp_uri")

_ENV_MESH: contextvars.ContextVar[Mesh | None] = contextvars.ContextVar("lsts_env_mesh", default=None)


def initialize(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
               mode: str = "off") -> bool:
    """Join a multi-process run (before any other JAX call); returns whether one was joined.

    With ``coordinator`` ("HOST:PORT"), ``num_processes`` and ``process_id`` are required and passed on.
    ``mode="auto"`` without them calls ``jax.distributed.initialize()`` with no arguments, which reads the
    cluster from SLURM, Open MPI or cloud-TPU environment variables. On CPU the cross-process collectives
    use gloo (JAX's CPU backend has none by default).
    """
    if mode not in DISTRIBUTED:
        raise ValueError(f"distributed must be one of {', '.join(DISTRIBUTED)}, got {mode!r}")
    if coordinator is None:
        if num_processes is not None or process_id is not None:
            raise ValueError("num_processes / process_id need a coordinator (HOST:PORT)")
        if mode == "off":
            return False
    else:
        if num_processes is None or process_id is None:
            raise ValueError("a coordinator needs num_processes and process_id")
        if ":" not in coordinator:
            raise ValueError(f"coordinator must be HOST:PORT, got {coordinator!r}")
        if not 0 <= process_id < num_processes:
            raise ValueError(f"process_id must be in 0..{num_processes - 1}, got {process_id}")
    cpu = os.environ.get("JAX_PLATFORMS", "").split(",")[0] in ("", "cpu")
    if cpu and "jax_cpu_collectives_implementation" in jax.config.values:  # a config option since jax 0.4.27
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if coordinator is None:
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id)
    return True


def is_writer() -> bool:
    """Whether this process writes the run directory (process 0; the only one of a one-process run)."""
    return jax.process_index() == 0


def make_mesh(num_seeds: int, devices: int | str | None, env_shards: int = 1, num_envs: int | None = None
              ) -> Mesh | None:
    """The (seeds, envs) mesh of ``devices`` ('all' or N of ``jax.devices()``, every process's), or None for
    one device. ``devices`` = seed shards x ``env_shards``; seeds and ``num_envs`` must split evenly."""
    avail = jax.devices()
    if devices in (None, "1", 1) and env_shards == 1:
        return None
    if devices == "all":
        n = len(avail)
    else:
        try:
            n = int(devices) if devices is not None else 1
        except (TypeError, ValueError):
            raise ValueError(f"devices must be 'all' or a positive integer, got {devices!r}") from None
        if not 1 <= n <= len(avail):
            raise ValueError(f"devices={n} but {len(avail)} device(s) are visible ({avail[0].platform})")
    if not isinstance(env_shards, int) or env_shards < 1 or n % env_shards:
        raise ValueError(f"env_shards must be a positive divisor of devices={n}, got {env_shards!r}")
    seed_shards = n // env_shards
    if num_seeds % seed_shards:
        raise ValueError(f"{num_seeds} seeds cannot be split evenly over {seed_shards} devices; "
                         f"use a multiple of {seed_shards}")
    if num_envs is not None and num_envs % env_shards:
        raise ValueError(f"num_envs={num_envs} cannot be split evenly over env_shards={env_shards}")
    if n == 1:
        return None
    return Mesh(np.array(avail[:n]).reshape(seed_shards, env_shards), AXES)


def is_env_leaf(path: tuple) -> bool:
    """Whether a state leaf belongs to the env batch (under a field named ``envs``: axis 1 is the env axis)."""
    return any(getattr(k, "name", None) == "envs" for k in path)


def state_shardings(state: Any, mesh: Mesh) -> Any:
    """Per-leaf NamedShardings of a run state: the seed axis over ``seeds``; the env batch's axis 1 also
    over ``envs`` (where it splits evenly; other leaves are replicated over ``envs``)."""
    k = mesh.shape["envs"]

    def one(path: tuple, leaf: Any) -> NamedSharding:
        shape = np.shape(leaf)
        if k > 1 and is_env_leaf(path) and len(shape) > 1 and shape[1] % k == 0:
            return NamedSharding(mesh, PartitionSpec("seeds", "envs"))
        return NamedSharding(mesh, PartitionSpec("seeds"))

    return jax.tree_util.tree_map_with_path(one, state)


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """The sharding of an array whose leading axis is the seed axis (keys, per-seed outputs)."""
    return NamedSharding(mesh, PartitionSpec("seeds"))


def replicated(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array: readable on every process (small per-seed flags)."""
    return NamedSharding(mesh, PartitionSpec())


def global_array(host: Any, sharding: Any) -> Any:
    """A host array (the same on every process) as a global ``jax.Array`` laid out by ``sharding``; a
    pytree of arrays and shardings alike."""
    def one(x: Any, s: Any) -> jax.Array:
        if isinstance(x, jax.Array) and x.sharding == s:  # already laid out (a restored checkpoint)
            return x
        a = np.asarray(x)
        return jax.make_array_from_callback(a.shape, s, lambda idx: a[idx])

    if isinstance(sharding, jax.sharding.Sharding):
        return jax.tree.map(lambda x: one(x, sharding), host)
    return jax.tree.map(one, host, sharding)


def to_host(tree: Any) -> Any:
    """Every leaf as a numpy array on this host. An array spread over several processes is gathered
    (``process_allgather``, a collective: every process must call this at the same point)."""
    from jax.experimental import multihost_utils

    def one(x: Any) -> Any:
        if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree.map(one, tree)


def agree(flag: bool) -> bool:
    """Whether ``flag`` holds on any process (a deadline, a SIGTERM, a checkpoint timer): every process must
    take the same branch around a collective, or the run deadlocks. Collective when several processes."""
    if jax.process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils

    return bool(np.any(multihost_utils.process_allgather(np.asarray([flag]))))


def host_view(state: Any, max_size: int = 1 << 14) -> Any:
    """``state`` itself when this process holds all of it; else its small leaves (counters, teacher
    statistics: what progress lines read) gathered to the host and the large ones as shapes only, so that a
    progress line does not gather parameters and env batches every chunk. Collective like :func:`to_host`."""
    leaves = jax.tree.leaves(state)
    if all(not isinstance(x, jax.Array) or x.is_fully_addressable for x in leaves):
        return state
    return jax.tree.map(lambda x: to_host(x) if np.size(x) <= max_size else jax.ShapeDtypeStruct(x.shape, x.dtype),
                        state)


def learner_num_envs(config: Any) -> int | None:
    """The env batch of a config's learner (``ppo.num_envs`` / ``ddpg.num_envs``; None if it has neither)."""
    for name in ("ppo", "ddpg"):
        n = getattr(getattr(config, name, None), "num_envs", None)
        if n is not None:
            return int(n)
    return None


@contextlib.contextmanager
def env_axis(mesh: Mesh | None) -> Iterator[None]:
    """While tracing under this context, :func:`constrain_envs` splits batches over ``mesh``'s env axis."""
    token = _ENV_MESH.set(mesh if mesh is not None and mesh.shape["envs"] > 1 else None)
    try:
        yield
    finally:
        _ENV_MESH.reset(token)


def constrain_envs(x: Any, axis: int = 0) -> Any:
    """Mark axis ``axis`` of every leaf of ``x`` (a batch: envs, samples of a minibatch) as split over the
    env axis of the mesh being traced for; the identity outside :func:`env_axis` or with one env shard.

    Under ``vmap`` over seeds the seed axis is left to the caller's shardings (unconstrained)."""
    mesh = _ENV_MESH.get()
    if mesh is None:
        return x
    k = mesh.shape["envs"]

    def one(a: jax.Array) -> jax.Array:
        if a.ndim <= axis or a.shape[axis] % k:
            return a
        return jax.lax.with_sharding_constraint(a, NamedSharding(mesh, PartitionSpec(*[None] * axis, "envs")))

    return jax.tree.map(one, x)
