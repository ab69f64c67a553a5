"""Save and resume a run with orbax's CheckpointManager, every step checked against a checksum.

The run is chunked; between chunks the host saves the full run state (all seeds, teacher, learner, env
batch, PRNG keys) plus a small JSON of host-side metadata. Orbax writes each step to a temporary directory
and renames it when complete, so a run killed mid-save (SIGKILL included) leaves the previous checkpoint
intact. Resuming restores the latest complete step and continues the same deterministic chunk function,
giving results identical to an uninterrupted run on the same device. In a multi-process run every process
calls save and restore with the run's global arrays; orbax writes each process's shards and coordinates.

A complete step can still be damaged afterwards (a truncated copy, a full disk, bit rot) and orbax restores
some damage silently as wrong numbers. So each save records a sha256 over the state's leaves (tree path,
dtype, shape and bytes) in the step's metadata, and a restore recomputes it. A latest step that fails to
restore or to match is skipped for the newest intact one, with a warning naming both steps; when no step
is intact, :class:`CheckpointError` says why for each. Steps saved before checksums existed restore
unverified (nothing to compare with).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from lsts_jax.distributed import to_host

ITEMS = ("state", "meta")
#: the metadata key of the state checksum (hidden from :meth:`RunCheckpointer.meta`)
CHECKSUM_KEY = "_state_sha256"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: a one-line message naming the directory, step or file.

    A ``ValueError`` so that callers already turning bad input into one-line errors handle it as well.
    """


class CheckpointFallbackWarning(UserWarning):
    """The latest step was damaged and an older intact step was restored instead."""


def state_checksum(state: Any) -> str:
    """sha256 over every leaf of ``state``: its tree path, dtype, shape and bytes, in tree order."""
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{jax.tree_util.keystr(path)}|{a.dtype.str}|{a.shape}\n".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _spread(state: Any) -> bool:
    """Whether some leaf of ``state`` lives partly on other processes (a multi-process run)."""
    return any(isinstance(x, jax.Array) and not x.is_fully_addressable for x in jax.tree.leaves(state))


def _one_line(e: BaseException, limit: int = 240) -> str:
    """An exception as one short line (orbax and tensorstore messages span many)."""
    first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), "")
    text = f"{type(e).__name__}: {first}" if first else type(e).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


class RunCheckpointer:
    """Keeps the last ``max_to_keep`` complete checkpoints of a run under ``directory``.

    ``warn`` receives the one-line fallback message (default: ``warnings.warn`` with
    :class:`CheckpointFallbackWarning`); the CLI can print it as it is.
    """

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 2,
                 warn: Callable[[str], None] | None = None):
        self.directory = os.path.abspath(os.fspath(directory))
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
        )
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=ITEMS)
        self._warn = warn or (lambda msg: warnings.warn(msg, CheckpointFallbackWarning, stacklevel=3))
        #: the newest step known intact: saved by this object, or restored and verified by it
        self.verified_step: int | None = None

    def latest_step(self) -> int | None:
        """The newest saved step (chunk count), or None when nothing was saved yet (intact or not: see
        :meth:`latest_intact_step`)."""
        self.manager.reload()
        return self.manager.latest_step()

    def steps(self) -> list[int]:
        """Every complete step on disk, newest first."""
        self.manager.reload()
        return sorted(self.manager.all_steps(), reverse=True)

    def save(self, step: int, state: Any, meta: dict[str, Any]) -> None:
        """Synchronously save ``state`` (a pytree of arrays) and ``meta`` (JSON) as checkpoint ``step``,
        with the state's checksum. A step of that number already on disk (a damaged step that a resume
        fell back from, now redone) is replaced."""
        if CHECKSUM_KEY in meta:
            raise ValueError(f"checkpoint metadata must not use the reserved key {CHECKSUM_KEY!r}")
        host_state = to_host(state)  # gathered from every process (for the checksum)
        # an array spread over processes is saved as itself: each process writes its shards, orbax
        # coordinates the processes (and the metadata comes from the primary one)
        item = state if _spread(state) else host_state
        if step in self.steps():
            self.manager.delete(step)
        self.manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(item),
                meta=ocp.args.JsonSave({**meta, CHECKSUM_KEY: state_checksum(host_state)}),
            ),
            force=True,
        )
        self.manager.wait_until_finished()
        self.verified_step = step

    def _require_items(self, step: int, items: tuple[str, ...]) -> None:
        for item in items:
            path = os.path.join(self.directory, str(step), item)
            if not os.path.isdir(path):
                raise CheckpointError(f"checkpoint step {step} in {self.directory} has no {item!r} item ({path})")

    def _raw_meta(self, step: int) -> dict[str, Any]:
        self._require_items(step, ("meta",))
        try:
            out = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        except Exception as e:  # orbax / json raise many kinds: one line for the user
            raise CheckpointError(f"checkpoint step {step} in {self.directory}: unreadable metadata "
                                  f"({_one_line(e)})") from None
        if not isinstance(out.meta, dict):
            raise CheckpointError(f"checkpoint step {step} in {self.directory}: metadata is not a JSON object")
        return dict(out.meta)

    def meta(self, step: int | None = None) -> dict[str, Any] | None:
        """The JSON metadata of ``step`` alone, or None if no step exists: read it to decide whether the state
        is worth restoring (a state of another shape cannot be restored into ``like``).

        Without ``step``: the newest step whose metadata reads (the state is verified by :meth:`restore`,
        which may fall back further; use the metadata it returns).
        """
        steps = self.steps() if step is None else [step]
        errors = []
        for s in steps:
            try:
                meta = self._raw_meta(s)
            except CheckpointError as e:
                if step is not None:
                    raise
                errors.append(str(e))
                continue
            meta.pop(CHECKSUM_KEY, None)
            return meta
        if errors:
            raise CheckpointError(f"no readable checkpoint in {self.directory}: " + "; ".join(errors))
        return None

    def _restore_verified(self, like: Any, step: int) -> tuple[Any, dict[str, Any]]:
        """Restore ``step`` into the shape of ``like`` and check its checksum, or raise CheckpointError."""
        self._require_items(step, ITEMS)
        spread = _spread(like)
        abstract = jax.tree.map(lambda x: (jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding) if spread
                                           else np.zeros(np.shape(x), np.asarray(x).dtype)), like)
        try:
            out = self.manager.restore(
                step,
                args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()),
            )
            host = to_host(out.state)
            meta = dict(out.meta)
        except Exception as e:  # truncated or garbled files: orbax / tensorstore raise many kinds
            raise CheckpointError(f"checkpoint step {step} in {self.directory} cannot be read "
                                  f"({_one_line(e)})") from None
        expected = meta.pop(CHECKSUM_KEY, None)
        if expected is not None and state_checksum(host) != expected:
            raise CheckpointError(f"checkpoint step {step} in {self.directory} is corrupt (state checksum mismatch)")
        if spread:  # restored straight into the run's global arrays
            return out.state, meta
        state = jax.tree.map(lambda ref, x: jax.numpy.asarray(x, dtype=np.asarray(ref).dtype), like, host)
        return state, meta

    def restore(self, like: Any, step: int | None = None) -> tuple[Any, dict[str, Any]] | None:
        """The state (shaped like ``like``) and metadata of ``step``, or None if no step exists.

        Without ``step``: the newest intact step; skipping a damaged one warns with both step numbers.
        Raises :class:`CheckpointError` when the requested step, or every step, is damaged.
        """
        steps = self.steps() if step is None else [step]
        errors: list[str] = []
        for s in steps:
            try:
                state, meta = self._restore_verified(like, s)
            except CheckpointError as e:
                if step is not None:
                    raise
                errors.append(str(e))
                continue
            if errors:
                self._warn(f"checkpoint step {steps[0]} is damaged ({errors[0]}); restored step {s}, the newest "
                           f"intact one, instead")
            self.verified_step = s
            return state, meta
        if errors:
            raise CheckpointError(f"no intact checkpoint in {self.directory}: " + "; ".join(errors))
        return None

    def latest_intact_step(self, like: Any) -> int | None:
        """The newest step that restores into ``like`` and matches its checksum (None: none does).

        For messages such as the NaN guard's "last good checkpoint": a step merely present on disk may be
        damaged. Reads every step it checks; :attr:`verified_step` is the cheap answer for steps this
        object saved or restored itself.
        """
        for s in self.steps():
            try:
                self._restore_verified(like, s)
            except CheckpointError:
                continue
            return s
        return None

    def close(self) -> None:
        """Wait for pending saves and release the checkpoint manager."""
        self.manager.close()
