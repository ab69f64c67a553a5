"""Run directories: refusal of occupied ones, the lock between two processes, atomic writes, overwrite."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import textwrap

import pytest

from lsts_jax import rundir
from lsts_jax.rundir import (
    RunDirError,
    RunLock,
    atomic_open,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    prepare_run_dir,
    write_outputs,
)


def snapshot(root) -> dict[str, bytes]:
    """Every file under ``root`` with its bytes (the lock file included)."""
    out = {}
    for d, _, files in os.walk(root):
        for f in files:
            p = os.path.join(d, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = fh.read()
    return out


def finished_run(tmp_path):
    """A directory as a finished run leaves it."""
    out = tmp_path / "run"
    with prepare_run_dir(out) as rd:
        os.makedirs(rd.file("checkpoints/3"))
        (out / "checkpoints/3/state").write_bytes(b"\x00\x01state")
        rd.write_outputs({"curves.csv": "seed,step\n0,1\n", "policies.msgpack": b"\x93\x01\x02"},
                         summary={"finished": True, "seeds": [0]})
    return out


def one_line(e: Exception) -> str:
    msg = str(e)
    assert msg and "\n" not in msg, msg
    return msg


# ----------------------------------------------------------------------------------------------- refusals
def test_fresh_directory_is_created_locked_and_released(tmp_path):
    out = tmp_path / "a" / "b"
    with prepare_run_dir(out) as rd:
        assert out.is_dir() and rd.lock.held and rd.replaced is None
        assert f"pid {os.getpid()}" in (out / ".lock").read_text()
    assert not rd.lock.held
    with prepare_run_dir(out):  # only the lock file is there: still empty
        pass


def test_non_empty_directory_refused_and_left_unchanged(tmp_path):
    out = finished_run(tmp_path)
    before = snapshot(out)
    with pytest.raises(RunDirError) as e:
        prepare_run_dir(out)
    msg = one_line(e.value)
    assert str(out) in msg and "--resume" in msg and "--overwrite" in msg
    assert snapshot(out) == before
    # a directory the user made by hand, with no lock file: refused, and no lock file is left behind
    other = tmp_path / "notes"
    other.mkdir()
    (other / "todo.txt").write_text("mine")
    with pytest.raises(RunDirError, match="not empty"):
        prepare_run_dir(other)
    assert sorted(os.listdir(other)) == ["todo.txt"]


def test_resume_keeps_content(tmp_path):
    out = finished_run(tmp_path)
    before = snapshot(out)
    with prepare_run_dir(out, resume=True) as rd:
        assert rd.replaced is None
        assert {k: v for k, v in snapshot(out).items() if k != ".lock"} == \
            {k: v for k, v in before.items() if k != ".lock"}


def test_resume_and_overwrite_exclude_each_other(tmp_path):
    with pytest.raises(RunDirError, match="exclude each other"):
        prepare_run_dir(tmp_path / "x", resume=True, overwrite=True)


def test_overwrite_moves_old_run_aside_until_commit(tmp_path):
    out = finished_run(tmp_path)
    old = {k: v for k, v in snapshot(out).items() if k != ".lock"}
    with prepare_run_dir(out, overwrite=True) as rd:
        assert rd.replaced == str(out / ".replaced" / "1")
        assert sorted(os.listdir(out)) == [".lock", ".replaced"]
        assert {k: v for k, v in snapshot(rd.replaced).items()} == old  # nothing lost before the new run ends
    # the new run crashed before commit: a second overwrite keeps the first one's saved content too
    (out / "summary.json").write_text('{"finished": false}')
    with prepare_run_dir(out, overwrite=True) as rd:
        assert rd.replaced == str(out / ".replaced" / "2")
        assert snapshot(out / ".replaced" / "1") == old
        rd.write_outputs({"curves.csv": "new\n"}, summary={"finished": True})
        rd.commit()
    assert sorted(os.listdir(out)) == [".lock", "curves.csv", "summary.json"]


def test_out_that_is_a_file_or_under_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(RunDirError, match="not a directory"):
        prepare_run_dir(f)
    with pytest.raises(RunDirError) as e:
        prepare_run_dir(f / "sub")
    assert "cannot create --out" in one_line(e.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_unwritable_directory(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(RunDirError) as e:
            prepare_run_dir(ro / "run")
        assert "cannot create --out" in one_line(e.value)
        with pytest.raises(RunDirError) as e:
            prepare_run_dir(ro)
        assert "not writable" in one_line(e.value)
    finally:
        ro.chmod(0o700)


def test_unwritable_directory_any_user(tmp_path, monkeypatch):
    """Root passes permission bits, so the probe write itself is made to fail (a read-only mount)."""
    def refuse(*a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(rundir.tempfile, "mkstemp", refuse)
    with pytest.raises(RunDirError) as e:
        prepare_run_dir(tmp_path / "run")
    msg = one_line(e.value)
    assert "not writable" in msg and "Read-only file system" in msg


# --------------------------------------------------------------------------------------------------- the lock
HOLDER = textwrap.dedent(
    """
    import sys
    from lsts_jax.rundir import prepare_run_dir
    with prepare_run_dir(sys.argv[1]) as rd:
        print("LOCKED", flush=True)
        sys.stdin.readline()
    print("RELEASED", flush=True)
    """
)


def test_second_run_is_refused_while_the_first_holds_the_lock(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.getcwd(), *sys.path])}
    first = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert first.stdout.readline().strip() == "LOCKED"
        for kwargs in ({}, {"resume": True}, {"overwrite": True}):
            with pytest.raises(RunDirError) as e:
                prepare_run_dir(out, **kwargs)
            msg = one_line(e.value)
            assert "in use by another run" in msg and f"pid {first.pid}" in msg
        (out / "summary.json").write_text("{}")  # the first run wrote something: still named as in use
        with pytest.raises(RunDirError, match=f"pid {first.pid}"):
            prepare_run_dir(out)
        assert sorted(os.listdir(out)) == [".lock", "summary.json"]  # the refused overwrite moved nothing
        first.stdin.write("\n")
        first.stdin.flush()
        assert first.stdout.readline().strip() == "RELEASED"
    finally:
        first.stdin.close()
        first.wait(timeout=30)
    with prepare_run_dir(out, resume=True) as rd:  # the first run ended: the lock is free again
        assert rd.lock.held


def test_lock_dies_with_its_process(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.getcwd(), *sys.path])}
    first = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, env=env)
    assert first.stdout.readline().strip() == "LOCKED"
    first.kill()
    first.wait(timeout=30)
    with RunLock(out) as lock:  # a stale lock file does not block
        assert lock.held


# ---------------------------------------------------------------------------------------------- atomic writes
def test_atomic_writes_roundtrip(tmp_path):
    atomic_write_bytes(tmp_path / "b", b"\x00\xff")
    atomic_write_text(tmp_path / "t", "h\u00e9\n")
    atomic_write_json(tmp_path / "j.json", {"a": [1, 2.5]})
    assert (tmp_path / "b").read_bytes() == b"\x00\xff"
    assert (tmp_path / "t").read_text(encoding="utf-8") == "h\u00e9\n"
    assert json.loads((tmp_path / "j.json").read_text()) == {"a": [1, 2.5]}
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "b").stat().st_mode & 0o777 == 0o666 & ~umask
    assert sorted(os.listdir(tmp_path)) == ["b", "j.json", "t"]  # no temporary files left


def test_interrupted_write_leaves_previous_file_intact(tmp_path):
    target = tmp_path / "policies.msgpack"
    atomic_write_bytes(target, b"old" * 1000)

    def half_then_fail():
        yield b"new" * 500
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        atomic_write_bytes(target, half_then_fail())
    assert target.read_bytes() == b"old" * 1000
    with pytest.raises(KeyboardInterrupt), atomic_open(target) as f:
        f.write(b"partial")
        raise KeyboardInterrupt
    assert target.read_bytes() == b"old" * 1000
    with pytest.raises(TypeError):
        atomic_write_json(target, {"x": object()})  # unserialisable: fails before touching the file
    assert target.read_bytes() == b"old" * 1000
    assert os.listdir(tmp_path) == ["policies.msgpack"]


def test_full_disk_at_flush_leaves_previous_file_intact(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    atomic_write_json(target, {"finished": True})
    before = target.read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(rundir.os, "fsync", full)
    with pytest.raises(OSError, match="No space"):
        atomic_write_json(target, {"finished": False, "big": "x" * 100_000})
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["summary.json"]


def test_write_outputs_puts_summary_last_and_stops_at_a_failure(tmp_path):
    out = finished_run(tmp_path)
    before = snapshot(out)
    order = []
    real = rundir.atomic_write_bytes

    def record(path, data):
        order.append(os.path.basename(path))
        if os.path.basename(path) == "policies.msgpack":
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, data)

    files = {"curves.csv": "new\n", "policies.msgpack": b"new", "curves.png": b"png"}
    with pytest.MonkeyPatch.context() as m:
        m.setattr(rundir, "atomic_write_bytes", record)
        with pytest.raises(OSError):
            write_outputs(out, files, summary={"finished": True, "new": 1})
    after = snapshot(out)
    assert after["summary.json"] == before["summary.json"]  # the old summary still describes the old files
    assert after["policies.msgpack"] == before["policies.msgpack"]
    assert order == ["curves.csv", "policies.msgpack"]
    written = write_outputs(out, files, summary={"finished": True, "new": 1})
    assert [os.path.basename(p) for p in written] == ["curves.csv", "policies.msgpack", "curves.png", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["new"] == 1
    with pytest.raises(ValueError, match="summary.json"):
        write_outputs(out, {"summary.json": "{}"}, summary={})
