"""Stopping a long run cleanly between chunks: a deadline, or SIGTERM from ``timeout`` or a batch scheduler.

A jitted chunk cannot be interrupted halfway, so the host loops of ``lsts train`` and ``lsts table`` read a
:class:`StopRequest` after every chunk; when it is set they save their state and stop, and ``--resume``
continues the run from there.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any


class StopRequest:
    """Set by a SIGTERM handler (``timeout``, a batch scheduler) or a deadline; read between chunks."""

    def __init__(self, deadline: float | None = None):
        self.deadline = deadline  # time.time() after which no new chunk starts
        self.signalled = False

    def __call__(self) -> bool:
        return self.signalled or (self.deadline is not None and time.time() >= self.deadline)


@contextlib.contextmanager
def sigterm_sets(stop: StopRequest, message: str) -> Iterator[StopRequest]:
    """Within the block SIGTERM sets ``stop`` (and prints ``message``) instead of killing the process.

    Signal handlers can only be installed from the main thread; elsewhere (a notebook's worker thread) the
    block runs with the default handler. The previous handler is restored on exit.
    """

    def on_sigterm(signum: int, frame: Any) -> None:
        stop.signalled = True
        print(message, file=sys.stderr, flush=True)

    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, on_sigterm) if in_main_thread else None
    try:
        yield stop
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
