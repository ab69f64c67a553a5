"""Checkpoints: checksums verified on restore, fallback from a damaged latest step, one-line errors."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from flax import struct

from lsts_jax.checkpoint import (
    CHECKSUM_KEY,
    CheckpointError,
    CheckpointFallbackWarning,
    RunCheckpointer,
    state_checksum,
)


@struct.dataclass
class State:
    params: dict
    count: np.ndarray
    nan: np.ndarray


def make_state(step: int) -> State:
    rng = np.random.default_rng(step)
    return State(params={"w": rng.normal(size=(64, 32)).astype(np.float32), "b": np.full(32, step, np.float32)},
                 count=np.array([step, 2 * step], np.int32), nan=np.zeros(2, bool))


OPEN: list[RunCheckpointer] = []


@pytest.fixture(autouse=True)
def close_checkpointers():
    """Close every manager a test opened (orbax's event loop otherwise complains at garbage collection)."""
    yield
    while OPEN:
        OPEN.pop().close()


def checkpointer(directory, **kwargs) -> RunCheckpointer:
    OPEN.append(RunCheckpointer(directory, **kwargs))
    return OPEN[-1]


def saved(tmp_path, steps=(1, 2)) -> RunCheckpointer:
    ckpt = checkpointer(tmp_path / "checkpoints", max_to_keep=3)
    for s in steps:
        ckpt.save(s, make_state(s), {"chunks": s})
    return ckpt


def array_files(ckpt: RunCheckpointer, step: int) -> list[str]:
    """The data files of a step's state item (tensorstore's chunk files)."""
    root = os.path.join(ckpt.directory, str(step), "state")
    return [os.path.join(d, f) for d, _, fs in os.walk(root) for f in fs if os.path.basename(d) == "d"]


def assert_state(got: State, step: int) -> None:
    want = make_state(step)
    np.testing.assert_array_equal(np.asarray(got.params["w"]), want.params["w"])
    np.testing.assert_array_equal(np.asarray(got.count), want.count)


def test_roundtrip_verified_and_checksum_hidden(tmp_path):
    ckpt = saved(tmp_path)
    assert ckpt.latest_step() == 2 and ckpt.verified_step == 2
    state, meta = ckpt.restore(make_state(0))
    assert_state(state, 2)
    assert meta == {"chunks": 2} and ckpt.meta() == {"chunks": 2}
    assert ckpt.latest_intact_step(make_state(0)) == 2
    with pytest.raises(ValueError, match=CHECKSUM_KEY):
        ckpt.save(3, make_state(3), {CHECKSUM_KEY: "x"})


def test_checksum_sees_values_dtypes_and_shapes():
    a = make_state(1)
    assert state_checksum(a) == state_checksum(make_state(1))
    flipped = a.replace(count=np.array([1, 3], np.int32))
    assert state_checksum(flipped) != state_checksum(a)
    assert state_checksum(a.replace(count=a.count.astype(np.int64))) != state_checksum(a)
    assert state_checksum(a.replace(count=a.count.reshape(2, 1))) != state_checksum(a)


def test_truncated_latest_step_falls_back_to_previous(tmp_path):
    ckpt = saved(tmp_path)
    for f in array_files(ckpt, 2):
        with open(f, "r+b") as fh:
            fh.truncate(os.path.getsize(f) // 2)
    with pytest.warns(CheckpointFallbackWarning) as w:
        state, meta = ckpt.restore(make_state(0))
    msg = str(w[0].message)
    assert "step 2" in msg and "restored step 1" in msg and "\n" not in msg
    assert_state(state, 1)
    assert meta["chunks"] == 1 and ckpt.verified_step == 1
    assert ckpt.latest_intact_step(make_state(0)) == 1
    # the run goes on from step 1 and saves step 2 again over the damaged one
    ckpt.save(2, make_state(2), {"chunks": 2})
    state, _ = ckpt.restore(make_state(0))
    assert_state(state, 2)


def test_random_bytes_in_latest_step_detected(tmp_path):
    ckpt = saved(tmp_path)
    rng = np.random.default_rng(0)
    for f in array_files(ckpt, 2):
        size = os.path.getsize(f)
        with open(f, "r+b") as fh:  # same size, garbled content
            fh.seek(size // 3)
            fh.write(rng.integers(0, 256, size // 3, dtype=np.uint8).tobytes())
    messages = []
    ckpt._warn = messages.append
    state, _ = ckpt.restore(make_state(0))
    assert_state(state, 1)
    assert len(messages) == 1 and "checkpoint step 2" in messages[0] and "restored step 1" in messages[0]
    with pytest.raises(CheckpointError, match="step 2"):
        ckpt.restore(make_state(0), step=2)  # an explicit step does not fall back


def test_a_swapped_state_is_caught_by_the_checksum(tmp_path):
    """Well-formed files of another state under step 2: orbax restores them happily, the checksum does not."""
    ckpt = saved(tmp_path)
    other = checkpointer(tmp_path / "other", max_to_keep=3)
    other.save(2, make_state(7), {"chunks": 2})
    shutil.rmtree(os.path.join(ckpt.directory, "2", "state"))
    shutil.copytree(os.path.join(other.directory, "2", "state"), os.path.join(ckpt.directory, "2", "state"))
    with pytest.warns(CheckpointFallbackWarning, match="checksum mismatch"):
        state, _ = ckpt.restore(make_state(0))
    assert_state(state, 1)


def test_nan_guard_names_a_verified_step(tmp_path):
    """The newest step on disk is damaged: the last good step is the newest verified one, not the newest."""
    ckpt = saved(tmp_path, steps=(1, 2, 3))
    for f in array_files(ckpt, 3):
        with open(f, "r+b") as fh:
            fh.write(b"\xff" * 16)
    fresh = checkpointer(tmp_path / "checkpoints", max_to_keep=3)
    assert fresh.latest_step() == 3 and fresh.verified_step is None
    assert fresh.latest_intact_step(make_state(0)) == 2


def test_no_intact_step_is_one_clear_error(tmp_path):
    ckpt = saved(tmp_path)
    for s in (1, 2):
        for f in array_files(ckpt, s):
            with open(f, "r+b") as fh:
                fh.truncate(3)
    with pytest.raises(CheckpointError) as e:
        ckpt.restore(make_state(0))
    msg = str(e.value)
    assert "\n" not in msg and "no intact checkpoint" in msg and "step 2" in msg and "step 1" in msg
    assert ckpt.latest_intact_step(make_state(0)) is None


def test_missing_item_names_the_file(tmp_path):
    ckpt = saved(tmp_path, steps=(1,))
    shutil.rmtree(os.path.join(ckpt.directory, "1", "meta"))
    path = os.path.join(ckpt.directory, "1", "meta")
    for call in (lambda: ckpt.meta(), lambda: ckpt.meta(1), lambda: ckpt.restore(make_state(0))):
        with pytest.raises(CheckpointError) as e:
            call()
        assert path in str(e.value) and "'meta'" in str(e.value) and "\n" not in str(e.value)


def test_empty_directory_restores_none(tmp_path):
    ckpt = checkpointer(tmp_path / "empty")
    assert ckpt.latest_step() is None and ckpt.meta() is None and ckpt.restore(make_state(0)) is None
    assert ckpt.latest_intact_step(make_state(0)) is None
