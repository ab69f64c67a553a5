"""Learner metrics on the host: after every chunk, one row per seed x edge trained in it (``lsts train --logger``).

The jitted chunk keeps, per edge, the mean of its learner's metrics over the chunk's updates
(``lsts_jax.agents.chunk_metrics``); the driver hands the state to :meth:`ChunkLogger.log_chunk` and the
rows go to ``metrics.csv`` in the run directory and, with ``tensorboard``, to TensorBoard event files
under ``out/tb/`` as well. Columns of metrics.csv:

* ``chunk``: the chunk's number in the run (1, 2, ...; a resumed run goes on counting),
* ``seed``, ``interactions`` (that seed's env steps after the chunk),
* ``edge``: the edge index in the spec's edge order (0 for a one-policy learner: scratch, GSRS, TSCL, QRM),
* ``updates``: how many learner updates trained that edge in the chunk (PPO iterations, DDPG cycles),
* the learner's metrics, each the mean over those updates. PPO: ``policy_loss``, ``value_loss``,
  ``entropy``, ``approx_kl`` (KL(rollout policy || current), the (ratio - 1) - log ratio estimator),
  ``clip_fraction`` (share of samples whose ratio left [1 - clip, 1 + clip]), each averaged over the
  update's minibatch steps; DDPG + HER: ``actor_loss``, ``critic_loss``, ``q_mean`` (averaged over the
  cycle's gradient steps); QRM: ``td_loss``.

A resumed run keeps the rows up to its checkpoint's chunk and drops later ones (they are run again).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from typing import Any, Protocol

import jax
import numpy as np

from lsts_jax.agents import chunk_metrics
from lsts_jax.rundir import atomic_write_text

LOGGERS = ("csv", "tensorboard", "none")
CSV_NAME = "metrics.csv"
KEY_COLUMNS = ("chunk", "seed", "interactions", "edge", "updates")


class Backend(Protocol):
    """Where rows go: ``write(rows)`` after each chunk, ``close()`` at the end of the run."""

    def write(self, rows: list[dict[str, Any]]) -> None: ...

    def close(self) -> None: ...


class CSVBackend:
    """metrics.csv: a header, then rows appended after each chunk (the file is closed in between)."""

    def __init__(self, path: str, start_chunk: int = 0):
        self.path = path
        self._columns: list[str] | None = None
        if start_chunk > 0 and os.path.exists(path):
            self._keep_until(start_chunk)
        elif os.path.exists(path):
            os.remove(path)  # a fresh run: an older run's rows must not be mixed in

    def _keep_until(self, chunk: int) -> None:
        with open(path := self.path, newline="") as f:
            reader = csv.DictReader(f)
            columns, rows = reader.fieldnames, [r for r in reader if int(r["chunk"]) <= chunk]
        if not columns:
            os.remove(path)
            return
        buf = io.StringIO()
        writer = csv.DictWriter(buf, columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_text(path, buf.getvalue())
        self._columns = list(columns)

    def write(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            return
        new = self._columns is None or not os.path.exists(self.path)
        columns = self._columns or list(rows[0])
        with open(self.path, "a", newline="") as f:
            writer = csv.DictWriter(f, columns, lineterminator="\n", extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerows(rows)
        self._columns = columns

    def close(self) -> None:
        pass


class TensorBoardBackend:
    """Event files under ``directory`` (tensorboardX): scalar ``<metric>/edge<e>/seed<s>`` at step = interactions."""

    def __init__(self, directory: str):
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            raise ValueError("--logger tensorboard needs tensorboardX: pip install 'lsts-jax[tensorboard]'") from None
        self.writer = SummaryWriter(logdir=directory)

    def write(self, rows: list[dict[str, Any]]) -> None:
        for r in rows:
            for k, v in r.items():
                if k not in KEY_COLUMNS and v is not None and math.isfinite(v):
                    self.writer.add_scalar(f"{k}/edge{r['edge']}/seed{r['seed']}", v, global_step=r["interactions"])
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def chunk_rows(chunk: int, seeds: Sequence[int], state: Any, batch: Sequence[int] | None = None) -> list[dict]:
    """metrics.csv's rows for the seeds at indices ``batch`` (default all) of a seed-stacked run state: one
    per seed x edge that an update trained in this chunk. A state without ``stats`` gives none."""
    if not hasattr(state, "stats"):
        return []
    idx = np.arange(len(seeds)) if batch is None else np.asarray(batch, int)
    stats, inter = jax.device_get((state.stats, state.interactions))
    means, count = chunk_metrics.means(stats)
    names = [n for n in chunk_metrics.ORDER if n in means] + sorted(set(means) - set(chunk_metrics.ORDER))
    rows = []
    for i in idx:
        for e in np.flatnonzero(count[i] > 0):
            rows.append({"chunk": int(chunk), "seed": int(seeds[i]), "interactions": int(inter[i]), "edge": int(e),
                         "updates": int(count[i, e])} | {n: float(means[n][i, e]) for n in names})
    return rows


class ChunkLogger:
    """The driver's one object: ``log_chunk`` after every chunk, ``close`` at the end (see module docstring)."""

    def __init__(self, backends: Sequence[Backend] = ()):
        self.backends = list(backends)

    def log_chunk(self, chunk: int, seeds: Sequence[int], state: Any, batch: Sequence[int] | None = None) -> None:
        """Write the chunk's rows (:func:`chunk_rows`) to every backend; nothing without backends."""
        if self.backends:
            rows = chunk_rows(chunk, seeds, state, batch)
            for b in self.backends:
                b.write(rows)

    def close(self) -> None:
        """Close every backend (flushes TensorBoard's event files)."""
        for b in self.backends:
            b.close()


def open_logger(kind: str = "csv", out: str | None = None, start_chunk: int = 0) -> ChunkLogger:
    """The logger ``lsts train --logger kind`` writes through: ``csv`` (out/metrics.csv), ``tensorboard``
    (the CSV and event files under out/tb/) or ``none``; without ``out`` nothing is written.
    ``start_chunk``: the chunks already done (a resumed run: metrics.csv keeps its rows up to there)."""
    if kind not in LOGGERS:
        raise ValueError(f"logger must be one of {', '.join(LOGGERS)}, got {kind!r}")
    if out is None or kind == "none":
        return ChunkLogger()
    os.makedirs(out, exist_ok=True)
    backends: list[Backend] = [CSVBackend(os.path.join(out, CSV_NAME), start_chunk)]
    if kind == "tensorboard":
        backends.append(TensorBoardBackend(os.path.join(out, "tb")))
    return ChunkLogger(backends)
