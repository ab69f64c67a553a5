"""Save and resume a run with orbax's CheckpointManager.

The run is chunked (``LSTSRun.chunk``); between chunks the host saves the full run state (all seeds,
teacher, learner, env batch, PRNG keys) plus a small JSON of host-side metadata. Orbax writes each step
to a temporary directory and renames it when complete, so a run killed mid-save (SIGKILL included) leaves
the previous checkpoint intact. Resuming restores the latest complete step and continues the same
deterministic chunk function, giving results identical to an uninterrupted run on the same device.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


class RunCheckpointer:
    """Keeps the last ``max_to_keep`` complete checkpoints of a run under ``directory``."""

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 2):
        self.directory = os.path.abspath(os.fspath(directory))
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
        )
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "meta"))

    def latest_step(self) -> int | None:
        """The newest saved step (chunk count), or None when nothing was saved yet."""
        return self.manager.latest_step()

    def save(self, step: int, state: Any, meta: dict[str, Any]) -> None:
        """Synchronously save ``state`` (a pytree of arrays) and ``meta`` (JSON) as checkpoint ``step``."""
        host_state = jax.tree.map(np.asarray, state)
        self.manager.save(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardSave(host_state), meta=ocp.args.JsonSave(meta)),
            force=True,
        )
        self.manager.wait_until_finished()

    def meta(self, step: int | None = None) -> dict[str, Any] | None:
        """The JSON metadata of ``step`` (default latest) alone, or None if none: read it to decide whether the
        state is worth restoring (a state of another shape cannot be restored into ``like``)."""
        step = self.latest_step() if step is None else step
        if step is None:
            return None
        out = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        return dict(out.meta)

    def restore(self, like: Any, step: int | None = None) -> tuple[Any, dict[str, Any]] | None:
        """The state (shaped like ``like``) and metadata of ``step`` (default latest), or None if none."""
        step = self.latest_step() if step is None else step
        if step is None:
            return None
        abstract = jax.tree.map(lambda x: np.zeros(np.shape(x), np.asarray(x).dtype), like)
        out = self.manager.restore(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()),
        )
        state = jax.tree.map(lambda ref, x: jax.numpy.asarray(x, dtype=np.asarray(ref).dtype), like, out.state)
        return state, dict(out.meta)

    def close(self) -> None:
        """Wait for pending saves and release the checkpoint manager."""
        self.manager.close()
