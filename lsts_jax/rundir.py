"""Run directories that lose nothing: refuse to reuse one by accident, lock it, write every file atomically.

Every command that writes a run directory (``lsts train``, ``lsts table``) goes through
:func:`prepare_run_dir` before it compiles anything, so an unusable ``--out`` fails in a second instead of
after the whole run, and holds the returned :class:`RunDir` (a context manager) until its last file is
written:

* A directory that already holds anything is refused unless the caller resumes it (``resume=True``) or
  replaces it (``overwrite=True``), with a one-line :class:`RunDirError` naming the directory and both flags.
* An exclusive ``fcntl.flock`` on ``<out>/.lock`` (non-blocking) is held for the whole run: a second run on
  the same directory is refused at once with the pid and host of the holder. The kernel drops the lock when
  the process dies (``kill -9`` included), so a stale lock file never blocks a later run.
* ``overwrite=True`` deletes nothing up front. Once the new run holds the lock, the old entries are renamed
  into ``<out>/.replaced/<k>/`` (renames within one directory: nothing is copied, nothing half-moved is
  visible to another run, which would need the lock); :meth:`RunDir.commit`, called after the new run's
  summary is written, deletes them. A new run that crashes or is stopped first leaves the old results
  recoverable there; a later overwrite stacks its own ``<k + 1>`` beside them.
* :func:`atomic_write_bytes` / ``_text`` / ``_json`` write a temporary file in the target's directory,
  fsync it, ``os.replace`` it over the target and fsync the directory: a reader (or a crash, a full disk)
  sees the old file or the new one, never half of one. :func:`write_outputs` writes a run's files with
  summary.json last, so a summary on disk means that every file it describes is complete.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Iterable, Iterator, Mapping
from typing import IO, Any

LOCK_NAME = ".lock"
REPLACED_NAME = ".replaced"
SUMMARY_NAME = "summary.json"


class RunDirError(ValueError):
    """A run directory that cannot be used (occupied, locked, unwritable): a one-line message for the CLI.

    A ``ValueError`` so that callers already turning bad arguments into one-line errors handle it as well.
    """


# ---------------------------------------------------------------------------------------------- atomic writes
def _fsync_dir(directory: str) -> None:
    """Make a rename in ``directory`` durable (file systems without directory fsync are skipped)."""
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as e:  # e.g. EINVAL on file systems that cannot sync a directory
        if e.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO[Any]]:
    """A file object whose content replaces ``path`` only when the ``with`` block ends without an error.

    The data go to a temporary file beside ``path`` (same file system, so the rename is atomic), which is
    flushed and fsynced, given the permissions a plain ``open`` would give, then renamed over ``path``; the
    directory is fsynced last. On any exception the temporary file is removed and ``path`` is untouched.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open mode must be 'w' or 'wb', got {mode!r}")
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{os.path.basename(path)}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename is None:  # a full disk names the file it was writing
            e.filename = path
        raise
    _fsync_dir(directory)


def atomic_write_bytes(path: str | os.PathLike, data: bytes | Iterable[bytes]) -> None:
    """Replace ``path`` with ``data`` (bytes, or an iterable of byte chunks) atomically (:func:`atomic_open`).

    If producing or writing the data fails part way (an exception from the iterable, a full disk), the
    previous file stays byte for byte as it was.
    """
    with atomic_open(path, "wb") as f:
        if isinstance(data, (bytes, bytearray, memoryview)):
            f.write(data)
        else:
            for chunk in data:
                f.write(chunk)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Replace ``path`` with the UTF-8 ``text`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
    """Replace ``path`` with ``obj`` as JSON atomically (serialised first: an unserialisable object leaves
    the old file in place)."""
    atomic_write_text(path, json.dumps(obj, indent=indent) + "\n")


def write_outputs(directory: str | os.PathLike, files: Mapping[str, bytes | str | Iterable[bytes]],
                  summary: Mapping[str, Any] | None = None, summary_name: str = SUMMARY_NAME) -> list[str]:
    """Write ``files`` (name relative to ``directory`` -> bytes, text or byte chunks) atomically, then
    ``summary`` as ``summary_name`` last; returns the paths written, in order.

    A summary on disk thus always describes complete files: a failure part way leaves the previous summary
    (or none) and every file not yet reached as it was.
    """
    directory = os.fspath(directory)
    if summary is not None and summary_name in files:
        raise ValueError(f"{summary_name} is written from summary=, not from files=")
    written = []
    for name, data in files.items():
        path = os.path.join(directory, name)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        if isinstance(data, str):
            atomic_write_text(path, data)
        else:
            atomic_write_bytes(path, data)
        written.append(path)
    if summary is not None:
        path = os.path.join(directory, summary_name)
        atomic_write_json(path, dict(summary))
        written.append(path)
    return written


# ---------------------------------------------------------------------------------------------------- the lock
class RunLock:
    """An exclusive, non-blocking ``flock`` on ``<directory>/.lock``, held until :meth:`release`.

    The lock file records ``pid@host`` of the holder, for the refusal message of a second run. The lock
    itself is the kernel's: it goes away with the process, whatever the file says.
    """

    def __init__(self, directory: str | os.PathLike):
        self.directory = os.path.abspath(os.fspath(directory))
        self.path = os.path.join(self.directory, LOCK_NAME)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def _lock(self, create: bool) -> int:
        """An fd of the lock file holding the flock, or :class:`RunDirError` naming the holder."""
        try:
            fd = os.open(self.path, (os.O_RDWR | os.O_CREAT) if create else os.O_RDONLY, 0o666)
        except OSError as e:
            raise RunDirError(f"cannot create the lock file {self.path}: {e.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunDirError(
                    f"{self.directory} is in use by another run ({holder}); wait for it to end or use another --out"
                ) from None
            raise RunDirError(f"cannot lock {self.path}: {e.strerror}") from None
        return fd

    def acquire(self) -> RunLock:
        """Take the lock and record this process in the lock file, or raise :class:`RunDirError`."""
        if self._fd is not None:
            return self
        fd = self._lock(create=True)
        os.ftruncate(fd, 0)
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {stamp}\n".encode(), 0)
        self._fd = fd
        return self

    def probe(self) -> None:
        """Raise the refusal :meth:`acquire` would raise if a run holds the lock; changes nothing on disk."""
        if os.path.exists(self.path):
            fd = self._lock(create=False)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def release(self) -> None:
        """Drop the lock (the lock file stays: removing it would let two runs lock two different files)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


# ----------------------------------------------------------------------------------------------- the directory
class RunDir:
    """A locked run directory (see the module docstring); a context manager that releases the lock."""

    def __init__(self, path: str, lock: RunLock, replaced: str | None):
        self.path = path
        self.lock = lock
        #: where ``overwrite=True`` moved the previous content (None: nothing was replaced)
        self.replaced = replaced

    def file(self, name: str) -> str:
        """The path of ``name`` inside the run directory."""
        return os.path.join(self.path, name)

    def write_outputs(self, files: Mapping[str, bytes | str | Iterable[bytes]],
                      summary: Mapping[str, Any] | None = None, summary_name: str = SUMMARY_NAME) -> list[str]:
        """:func:`write_outputs` into this directory (the lock must still be held)."""
        if not self.lock.held:
            raise RunDirError(f"{self.path}: the run directory's lock was released before its outputs were written")
        return write_outputs(self.path, files, summary, summary_name)

    def commit(self) -> None:
        """The new run's outputs are complete: delete what ``overwrite=True`` moved aside."""
        root = os.path.join(self.path, REPLACED_NAME)
        if self.replaced is not None and os.path.isdir(root):
            shutil.rmtree(root)
            self.replaced = None

    def close(self) -> None:
        self.lock.release()

    def __enter__(self) -> RunDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _content(path: str) -> list[str]:
    """The entries of a run directory that belong to a run (the lock file does not)."""
    return sorted(e for e in os.listdir(path) if e != LOCK_NAME)


def _check_writable(path: str) -> None:
    """Create and remove a file in ``path``: the only test that holds for read-only mounts, ACLs and root."""
    try:
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise RunDirError(f"--out {path} is not writable: {e.strerror}") from None


def prepare_run_dir(out: str | os.PathLike, *, resume: bool = False, overwrite: bool = False) -> RunDir:
    """Create (if needed), check and lock the run directory ``out``; returns the locked :class:`RunDir`.

    Call it before compiling. Raises :class:`RunDirError` (one line) when ``out`` is not a directory, cannot
    be created or written, is locked by another run, or already holds content while neither ``resume`` nor
    ``overwrite`` is set. With ``overwrite`` the old content is moved into ``out/.replaced/<k>`` once the
    lock is held, and deleted only by :meth:`RunDir.commit`.
    """
    if resume and overwrite:
        raise RunDirError("--resume and --overwrite exclude each other: resume continues a run, overwrite replaces it")
    path = os.path.abspath(os.fspath(out))
    if os.path.exists(path) and not os.path.isdir(path):
        raise RunDirError(f"--out {path} exists and is not a directory")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"cannot create --out {path}: {e.strerror}") from None
    _check_writable(path)
    if _content(path) and not (resume or overwrite):  # refused without creating anything in it
        RunLock(path).probe()  # a run still writing it is named as such
        raise RunDirError(f"{path} is not empty (an earlier run?); pass --resume to continue it or --overwrite "
                          f"to replace it")
    lock = RunLock(path).acquire()
    try:
        replaced = _move_aside(path) if overwrite else None
    except OSError as e:
        lock.release()
        raise RunDirError(f"--overwrite: cannot move the old content of {path} aside: {e.strerror}") from None
    return RunDir(path, lock, replaced)


def _move_aside(path: str) -> str | None:
    """Rename every entry of ``path`` (but the lock and earlier replaced runs) into ``.replaced/<k>``."""
    entries = [e for e in _content(path) if e != REPLACED_NAME]
    if not entries:
        return os.path.join(path, REPLACED_NAME) if os.path.isdir(os.path.join(path, REPLACED_NAME)) else None
    root = os.path.join(path, REPLACED_NAME)
    os.makedirs(root, exist_ok=True)
    taken = [int(e) for e in os.listdir(root) if e.isdigit()]
    target = os.path.join(root, str(max(taken, default=0) + 1))
    os.mkdir(target)
    for e in entries:
        os.rename(os.path.join(path, e), os.path.join(target, e))
    _fsync_dir(target)
    _fsync_dir(path)
    return target
