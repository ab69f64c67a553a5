"""Everything a user can get wrong ends in one line on stderr and a non-zero exit, and changes no run.

The CLI runs in-process (``lsts_jax.cli.main``) with ``capsys``; the lock test starts a second, real
process. One tiny Door-Key run (``finished_run``) is trained once; every probe that needs a run directory
works on a copy of it and checks, file by file (sha256; the lock file aside, it is the lock's own), that the
command left the directory as it was.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from lsts_jax import cli

#: tests/test_lsts.py's TINY config as --set flags: 4 chunks of 3 PPO iterations, ~25 s to compile
TINY = ["--set", "ppo.num_envs=8", "--set", "ppo.num_steps=8", "--set", "ppo.update_epochs=1",
        "--set", "ppo.num_minibatches=2", "--set", "ppo.network.hidden=16", "--set", "teacher.episodes_per_step=8",
        "--set", "teacher.window=8", "--set", "budget=768", "--set", "chunk_iterations=3"]
RUN = [*TINY, "--seeds", "2", "--eval-episodes", "8", "--no-progress"]


def train_args(out: str, *extra: str) -> list[str]:
    return ["train", *RUN, "--out", str(out), *extra]


def tree_hash(directory: str) -> dict[str, str]:
    """sha256 of every file under ``directory`` (relative path -> digest), the lock file aside."""
    out = {}
    for root, _, files in os.walk(directory):
        for name in files:
            path = os.path.join(root, name)
            rel = os.path.relpath(path, directory)
            if rel != ".lock":
                with open(path, "rb") as f:
                    out[rel] = hashlib.sha256(f.read()).hexdigest()
    return out


def run(capsys, args: list[str]) -> tuple[int, str, str]:
    rc = cli.main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def one_line(err: str) -> str:
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> str:
    out = str(tmp_path_factory.mktemp("runs") / "done")
    assert cli.main(train_args(out)) == 0
    return out


@pytest.fixture
def copy(finished_run, tmp_path):
    """A private copy of the finished run and its hashes."""
    dst = str(tmp_path / "run")
    shutil.copytree(finished_run, dst)
    return dst, tree_hash(dst)


def refused(capsys, args: list[str], needle: str, directory: str | None = None, before: dict | None = None,
            rc: int = 2) -> str:
    got, _, err = run(capsys, args)
    line = one_line(err)
    assert got == rc, (got, err)
    assert needle in line, line
    if directory is not None:
        assert tree_hash(directory) == before
    return line


# ---------------------------------------------------------------------------------------------- bad flags
@pytest.mark.parametrize("extra, needle", [
    (["--seeds", "0"], "--seeds must be a count in [1, 1,000,000]"),
    (["--seeds", "5:5"], "must hold 1 to"),
    (["--seeds", "3,-1"], "seeds must lie in [0, 2147483647]"),
    (["--eval-episodes", "0"], "--eval-episodes must be a finite number >= 1"),
    (["--checkpoint-every", "nan"], "--checkpoint-every must be a finite number >= 0"),
    (["--time-limit", "inf"], "--time-limit must be a finite number > 0"),
    (["--devices", "0"], "--devices must be 'all' or an integer >= 1"),
    (["--eval-episodes", "many"], "invalid int value"),
    (["--overwrite"], "--resume and --overwrite exclude each other"),
])
def test_bad_train_flags_leave_the_run_alone(capsys, copy, extra, needle):
    directory, before = copy
    refused(capsys, train_args(directory, "--resume", *extra), needle, directory, before)


@pytest.mark.parametrize("args, needle", [
    (["table", "--quick", "--algos", "lsts", "--eval-episodes", "0"], "--eval-episodes must be"),
    (["table", "--quick", "--algos", "lsts", "--time-limit", "-5"], "--time-limit must be"),
    (["table", "--quick", "--algos", "lsts", "--rows-at-once", "0"], "--rows-at-once must be an integer >= 1"),
    (["table", "--quick", "--algos", "lsts,dirl_c", "--rows-at-once", "2", "--compile-processes", "-1"],
     "--compile-processes must be an integer >= 0"),
    (["table", "--quick", "--algos", "nope"], "--algos: unknown nope"),
    (["config", "show", "--set", "ppo.lr=nan"], "ppo.lr must be a finite number"),
    (["bench", "no_such_benchmark"], "unknown benchmark"),
])
def test_bad_flags_of_the_other_commands(capsys, args, needle):
    refused(capsys, args, needle)


@pytest.mark.parametrize("extra, needle", [
    (["--episodes", "0"], "--episodes must be a finite number >= 1"),
    (["--episodes", "10000000"], "--episodes must be a finite number >= 1 and <= 1,000,000, got 10000000"),
])
def test_bad_eval_flags(capsys, copy, extra, needle):
    directory, before = copy
    refused(capsys, ["eval", directory, *extra], needle, directory, before)


@pytest.mark.parametrize("extra, needle", [
    (["--fps", "0"], "--fps must be a finite number > 0"),
    (["--tile-size", "100000"], "--tile-size must be"),
    (["--episode", "-1"], "--episode must be"),
    (["--out", "x.txt"], "--out must end in .gif or .png"),
])
def test_bad_render_flags(capsys, copy, extra, needle):
    directory, before = copy
    refused(capsys, ["render", directory, *extra], needle, directory, before)


# ------------------------------------------------------------------------------------- bad config values
@pytest.mark.parametrize("extra, needle", [
    (["--set", "ppo.lr=nan"], "ppo.lr must be a finite number"),
    (["--set", "budget=1e12"], "budget must be an integer in [-"),
    (["--set", "ppo.gamma=inf"], "ppo.gamma"),
])
def test_config_values_without_meaning(capsys, copy, extra, needle):
    directory, before = copy
    refused(capsys, train_args(directory, "--resume", *extra), needle, directory, before)


# ---------------------------------------------------------------------------------------- pathological specs
@pytest.mark.parametrize("spec, needle", [
    ("(" * 200 + "Key1" + ")" * 200, "MAX_DEPTH"),
    (" ; ".join(["Key1"] * 600), "MAX_POSITIONS"),
    ("Key1 " * 3000, "MAX_TEXT"),
    ("", "--spec"),
])
def test_pathological_specs(capsys, copy, spec, needle):
    directory, before = copy
    refused(capsys, train_args(directory, "--resume", "--spec", spec), needle, directory, before)


# ------------------------------------------------------------------------------------------ run directories
def test_a_finished_run_is_not_replaced_by_accident(capsys, copy):
    directory, before = copy
    refused(capsys, train_args(directory), "is not empty (an earlier run?); pass --resume", directory, before)
    refused(capsys, ["table", "--quick", "--algos", "lsts", "--seeds", "1", *TINY, "--no-progress",
                     "--out", directory], "is not empty", directory, before)


def test_table_resume_of_a_damaged_results_file(capsys, tmp_path):
    out = tmp_path / "table"
    out.mkdir()
    (out / "results.json").write_text('{"env": "doorkey", "res')
    before = tree_hash(str(out))
    args = ["table", "--quick", "--algos", "lsts", "--seeds", "1", *TINY, "--no-progress", "--out", str(out)]
    refused(capsys, [*args, "--resume"], "is not a readable results file", str(out), before)
    refused(capsys, args, "is not empty", str(out), before)


def test_unusable_out_fails_before_compiling(capsys, tmp_path):
    afile = tmp_path / "file"
    afile.write_text("x")
    t0 = time.time()
    refused(capsys, train_args(str(afile), "--no-checkpoint"), "exists and is not a directory")
    refused(capsys, train_args(str(afile / "sub"), "--no-checkpoint"), "cannot create --out")
    refused(capsys, train_args("/proc/lsts-cannot-be-here", "--no-checkpoint"), "cannot create --out")
    assert time.time() - t0 < 20  # nothing compiled
    assert afile.read_text() == "x"


def test_overwrite_replaces_the_run(capsys, copy):
    directory, before = copy
    rc, out, err = run(capsys, train_args(directory, "--overwrite", "--seeds", "1"))
    assert rc == 0, err
    assert "Traceback" not in err
    summary = json.loads(open(os.path.join(directory, "summary.json")).read())
    assert [s["seed"] for s in summary["seeds"]] == [0]
    assert not os.path.exists(os.path.join(directory, ".replaced"))  # committed: the old run is gone
    assert tree_hash(directory) != before


def test_a_second_run_on_a_locked_directory_is_refused(capsys, tmp_path):
    out = str(tmp_path / "busy")
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    first = subprocess.Popen([sys.executable, "-m", "lsts_jax.cli", *train_args(out)], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        lock, t0 = os.path.join(out, ".lock"), time.time()
        while not (os.path.exists(lock) and f"pid {first.pid} " in open(lock).read()):
            assert first.poll() is None, first.stderr.read()
            assert time.time() - t0 < 120
            time.sleep(0.2)
        line = refused(capsys, train_args(out, "--resume"), "is in use by another run")
        assert f"pid {first.pid}" in line
        refused(capsys, train_args(out, "--overwrite"), "is in use by another run")
        assert first.poll() is None  # the first run goes on
    finally:
        first.kill()
        first.wait()
        first.stderr.close()


# ------------------------------------------------------------------------------- broken run directories
def test_eval_and_render_of_a_truncated_summary(capsys, copy):
    directory, _ = copy
    path = os.path.join(directory, "summary.json")
    data = open(path, "rb").read()
    with open(path, "wb") as f:
        f.write(data[: len(data) // 2])
    before = tree_hash(directory)
    refused(capsys, ["eval", directory], "summary.json cannot be read (JSONDecodeError", directory, before)
    refused(capsys, ["render", directory], "summary.json cannot be read", directory, before)


def test_eval_of_damaged_files(capsys, copy, tmp_path):
    directory, _ = copy
    with open(os.path.join(directory, "policies.msgpack"), "r+b") as f:
        f.truncate(1000)
    before = tree_hash(directory)
    refused(capsys, ["eval", directory], "policies.msgpack cannot be read", directory, before)
    with open(os.path.join(directory, "summary.json"), "w") as f:
        f.write("[1, 2]")
    refused(capsys, ["eval", directory], "is not a JSON object")
    refused(capsys, ["eval", str(tmp_path / "missing")], "no summary.json in")


# ---------------------------------------------------------------------------------------------- checkpoints
def _steps(directory: str) -> list[int]:
    return sorted(int(e) for e in os.listdir(os.path.join(directory, "checkpoints")) if e.isdigit())


def _data_files(step_dir: str) -> list[str]:
    """The array data files of a step's state (orbax's ``d/`` folders), largest first."""
    files = [os.path.join(r, n) for r, _, ns in os.walk(os.path.join(step_dir, "state")) for n in ns
             if os.path.basename(r) == "d"]
    return sorted(files, key=os.path.getsize, reverse=True)


def _scramble(step_dir: str) -> None:
    """Random bytes over the middle of the step's largest data file (same size: orbax may not notice)."""
    path = _data_files(step_dir)[0]
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.seek(size // 4)
        f.write(os.urandom(max(1, size // 2)))


def test_resume_without_checkpoints_says_so(capsys, copy, tmp_path):
    directory, _ = copy
    shutil.rmtree(os.path.join(directory, "checkpoints"))
    before = tree_hash(directory)
    refused(capsys, train_args(directory, "--resume"), "--resume: no checkpoint in", directory, before)
    os.mkdir(os.path.join(directory, "checkpoints"))
    refused(capsys, train_args(directory, "--resume"), "(nothing was saved there)", directory, before)
    refused(capsys, train_args(str(tmp_path / "never"), "--resume"), "--resume: no checkpoint in")
    assert not os.path.exists(tmp_path / "never")


def test_resume_with_another_config_names_only_the_changed_keys(capsys, copy):
    directory, before = copy
    line = refused(capsys, train_args(directory, "--resume", "--set", "ppo.lr=0.000123"), "different config",
                   directory, before)
    assert "config.ppo.lr: " in line and " -> 0.000123" in line
    assert "num_envs" not in line  # not the whole config
    line = refused(capsys, train_args(directory, "--resume", "--seeds", "3"), "different seeds", directory, before)
    assert "seeds: [0, 1] -> [0, 1, 2]" in line


def test_checkpoints_damaged_beyond_use(capsys, copy):
    directory, _ = copy
    steps = _steps(directory)
    for s in steps:
        _scramble(os.path.join(directory, "checkpoints", str(s)))
    before = tree_hash(directory)
    refused(capsys, train_args(directory, "--resume"), "no intact checkpoint in", directory, before)
    for s in steps:  # a missing item: named with its file
        shutil.rmtree(os.path.join(directory, "checkpoints", str(s), "state"))
    before = tree_hash(directory)
    line = refused(capsys, train_args(directory, "--resume"), "has no 'state' item", directory, before)
    assert os.path.join("checkpoints", str(steps[-1]), "state") in line


def test_resume_falls_back_past_a_corrupt_latest_step(capsys, copy, finished_run):
    directory, _ = copy
    steps = _steps(directory)
    assert len(steps) == 2
    _scramble(os.path.join(directory, "checkpoints", str(steps[-1])))
    rc, out, err = run(capsys, train_args(directory, "--resume"))
    assert rc == 0, err
    assert "Traceback" not in err
    warning = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warning) == 1
    assert f"checkpoint step {steps[-1]} is damaged" in warning[0]
    assert f"restored step {steps[0]}, the newest intact one" in warning[0]
    new = json.loads(open(os.path.join(directory, "summary.json")).read())
    old = json.loads(open(os.path.join(finished_run, "summary.json")).read())
    assert [s["interactions"] for s in new["seeds"]] == [s["interactions"] for s in old["seeds"]]
    assert new["chunks"] == old["chunks"]


# ------------------------------------------------------------------------------------------------- memory
def test_a_run_too_large_for_memory_is_refused_before_compiling(capsys, tmp_path):
    t0 = time.time()
    line = refused(capsys, train_args(str(tmp_path / "big"), "--seeds", "1000000"), "seed(s) fit; use --seeds")
    assert "1000000 seeds need about" in line
    refused(capsys, ["table", "--quick", "--algos", "lsts", "--seeds", "0:1000000", *TINY, "--no-progress",
                     "--out", str(tmp_path / "bigtable")], "seed(s) fit")
    assert time.time() - t0 < 30
    assert not os.path.exists(tmp_path / "big")  # refused before the run directory was made


# ------------------------------------------------------------------------------------ writes that fail
def test_a_write_that_fails_mid_file_leaves_the_run_intact(capsys, copy, monkeypatch):
    """A full disk while the resumed run rewrites its files: half of the first went out, then ENOSPC. Every
    old file stays whole, summary.json (written last) is untouched, one line says what happened."""
    import lsts_jax.rundir as rundir

    directory, before = copy
    real_fdopen = rundir.os.fdopen

    class HalfThenFull:
        def __init__(self, f):
            self.f = f

        def write(self, data):
            self.f.write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return self.f.__exit__(*exc)

    def fdopen(fd, mode="r", **kw):
        f = real_fdopen(fd, mode, **kw)
        return HalfThenFull(f) if "b" in mode else f

    monkeypatch.setattr(rundir.os, "fdopen", fdopen)
    line = refused(capsys, train_args(directory, "--resume"), "No space left on device")
    # the first file a resumed run rewrites is metrics.csv (trimmed to the checkpoint's chunk)
    assert line.startswith("lsts train: error:") and line.endswith(f"({os.path.join(directory, 'metrics.csv')})")
    monkeypatch.undo()
    assert tree_hash(directory) == before
    assert not [e for e in os.listdir(directory) if e.endswith(".tmp")]


def test_render_to_an_unwritable_path(capsys, copy):
    directory, before = copy
    refused(capsys, ["render", directory, "--out", "/proc/lsts-nowhere/x.gif"], "No such file or directory",
            directory, before)


# ------------------------------------------------------------------------------------------- time limit
def test_time_limit_always_saves_a_resumable_chunk(capsys, tmp_path):
    out = str(tmp_path / "short")
    rc, stdout, err = run(capsys, train_args(out, "--time-limit", "0.001"))
    assert rc == 3, err
    summary = json.loads(open(os.path.join(out, "summary.json")).read())
    assert summary["chunks"] == 1 and not summary["finished"]
    assert _steps(out) == [1]
    assert "the same command with --resume continues it" in stdout


# ------------------------------------------------------------------------------------------------ --debug
def test_debug_shows_the_traceback():
    with pytest.raises(cli.CLIError, match="--seeds must be a count"):
        cli.main(["--debug", "train", "--seeds", "0"])
    with pytest.raises(cli.CLIError, match="unknown benchmark"):
        cli.main(["--debug", "bench", "no_such_benchmark"])


def test_help_states_what_devices_gives(capsys):
    assert cli.main(["train", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for part in ("Initial states are identical to one device's", "agree to float rounding for about one chunk",
                 "another sample of the same distribution", "The same seeds on the same N repeat bit for bit",
                 "--skip-memory-check", "LSTS_SKIP_MEMORY_CHECK=1", "--overwrite"):
        assert part in text, part


def test_the_console_script_ends_at_once_while_a_background_compile_runs(monkeypatch):
    """``lsts`` (``cli.entry``): a command that returns while a background compile still runs (a user error
    after the next row's compile started, a time limit) ends with os._exit and main's status, not by
    finalising Python under XLA (which aborts with status 134); with none running it is sys.exit."""
    import threading

    from lsts_jax import driver

    release = threading.Event()
    exits = []
    monkeypatch.setattr(cli, "main", lambda: 2)
    monkeypatch.setattr(cli.os, "_exit", exits.append)
    driver.Background(release.wait)
    try:
        assert driver.Background.running()
        cli.entry()
        assert exits == [2]
    finally:
        release.set()
    for t in driver.Background._threads:
        t.join()
    assert not driver.Background.running()
    with pytest.raises(SystemExit) as done:
        cli.entry()
    assert done.value.code == 2 and exits == [2]
