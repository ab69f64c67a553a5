"""The host driver of every run: seeds vmapped, chunked, checkpointed, stopped, evaluated, reported.

``train(algo, seeds, out)`` serves every registered algorithm (``lsts_jax.algorithms``). It compiles the
algorithm's chunk function once for all seeds (ahead of time, so compile time is measured separately),
runs chunks until every seed has finished or spent its budget, saves a checkpoint after each chunk,
evaluates the final policies, and writes summary.json, curves.csv, curves.png and policies.msgpack (the
learned policies and teacher alone, ``lsts_jax.policies``: what ``lsts render`` and ``lsts eval`` load).
``resume=True`` restores the latest checkpoint in ``out/checkpoints`` and continues; the result is
identical to an uninterrupted run with the same seeds on the same device. ``lsts table`` runs each of its
rows through the same function (``table_row=True``, see :func:`train`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs_jax.registry import constructor_options
from lsts_jax import compile_cache, metrics, policies, program_cache, results
from lsts_jax import distributed as dist
from lsts_jax import teacher as teacher_lib
from lsts_jax.config import to_dict
from lsts_jax.rundir import RunLock, prepare_run_dir
from lsts_jax.stopping import StopRequest, sigterm_sets
from lsts_jax.validation import require_positive_int

COMPACT_SEEDS = ("auto", "on", "off")


class TrainingError(RuntimeError):
    """A run that cannot go on (NaN losses, a checkpoint that does not match the configuration)."""


class RowInterrupted(Exception):
    """A table row stopped before its end (deadline or SIGTERM) after saving its state; ``--resume``
    continues it."""

    def __init__(self, algo: str, interactions_mean: float, checkpoint_dir: str | None,
                 edges: list[dict[str, Any]] | None = None):
        where = f"its state is in {checkpoint_dir}" if checkpoint_dir else "no checkpoint was kept"
        super().__init__(f"{algo} stopped at {interactions_mean:,.0f} interactions per seed (mean); {where}")
        self.algo, self.interactions_mean, self.checkpoint_dir = algo, interactions_mean, checkpoint_dir
        self.edges = edges  # Progress.edge_states at the stop: where each sub-task stands


@dataclass
class Progress:
    """Minimal progress reporting: a rich live table when attached to a terminal, lines otherwise.

    With ``edge_labels`` and ``teacher`` (the run's TeacherConfig) a line also shows each edge's windowed
    success (the teacher's convergence statistic, mean over seeds) and on how many seeds it is learned (L) or
    discarded (D): on a long run (PandaPush2) that says which sub-task is being learned.
    """

    enabled: bool = True
    edge_labels: list[str] | None = None
    teacher: teacher_lib.TeacherConfig | None = None

    def __post_init__(self) -> None:
        self._live = None
        self._t0 = time.time()
        self._success = None
        if self.teacher is not None:
            self._success = jax.jit(jax.vmap(lambda t: teacher_lib.success_rate(t, self.teacher)))
        if self.enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.live import Live

            self._live = Live(console=Console(stderr=True), refresh_per_second=4, transient=False)
            self._live.start()

    def update(self, seeds: list[int], state: Any, budget: int) -> None:
        """Show the seeds' teacher steps, interactions, learned / discarded edges and state."""
        if not self.enabled:
            return
        if not hasattr(state, "teacher_steps"):  # a baseline: no teacher steps to show
            self.line(seeds, state, budget)
            return
        inter = np.asarray(state.interactions)
        steps = np.asarray(state.teacher_steps)
        status = np.asarray(state.teacher.status)
        done = np.asarray(state.teacher.done)
        rows = []
        for i, s in enumerate(seeds):
            rows.append(
                (s, int(steps[i]), int(inter[i]), int((status[i] == teacher_lib.LEARNED).sum()),
                 int((status[i] == teacher_lib.DISCARDED).sum()),
                 "converged" if done[i] else ("budget" if inter[i] >= budget else "running"))
            )
        elapsed = time.time() - self._t0
        if self._live is not None:
            from rich.table import Table

            t = Table(title=f"LSTS training  {elapsed:6.1f}s", expand=False)
            for col in ("seed", "teacher steps", "interactions", "learned", "discarded", "state"):
                t.add_column(col, justify="right")
            for r in rows:
                t.add_row(str(r[0]), str(r[1]), f"{r[2]:,}", str(r[3]), str(r[4]), r[5])
            self._live.update(t)
        else:
            frac = np.minimum(inter / budget, 1.0).mean()
            n_done = int(done.sum())
            print(
                f"[{elapsed:7.1f}s] {n_done}/{len(seeds)} seeds converged, mean interactions "
                f"{inter.mean():,.0f} ({100 * frac:.1f}% of budget), teacher steps {steps.min()}-{steps.max()}"
                + self.edge_text(state),
                file=sys.stderr,
                flush=True,
            )

    def line(self, seeds: list[int], state: Any, budget: int, converged: Any = None, batch: int | None = None,
             label: str = "") -> None:
        """One line: mean interactions, share of the budget, converged seeds (a table row's progress)."""
        inter = np.asarray(state.interactions)
        conv = np.asarray(state.finished if converged is None else converged)
        in_batch = f", {batch} in the batch" if batch is not None and batch < len(seeds) else ""
        print(f"  [{label}{' ' if label else ''}{time.time() - self._t0:6.0f}s] interactions {inter.mean():,.0f} "
              f"({100 * min(inter.mean() / budget, 1):.0f}% of budget), converged "
              f"{int(conv.sum())}/{len(seeds)}{in_batch}" + self.edge_text(state), file=sys.stderr, flush=True)

    def edge_states(self, state: Any) -> list[dict[str, Any]] | None:
        """Per edge: its label, the teacher's success (mean over seeds) and the seeds on which it is learned or
        discarded; None without edge labels or a teacher config (a baseline)."""
        if self._success is None or not self.edge_labels or not hasattr(state, "teacher") or any(
                isinstance(x, jax.ShapeDtypeStruct) for x in jax.tree.leaves(state.teacher)):
            return None
        success = np.asarray(self._success(state.teacher)).mean(0)
        status = np.asarray(state.teacher.status)
        # DDPG + HER runs count how each edge's teacher episodes ended (lsts_her.OUTCOMES), summed over seeds
        counts = getattr(state, "edge_outcomes", None)
        outcomes = None if counts is None else results.outcome_counts(np.asarray(counts).sum(0))
        out = []
        for e, label in enumerate(self.edge_labels):
            row = {"edge": label, "success_mean": round(float(success[e]), 4),
                   "learned_seeds": int((status[:, e] == teacher_lib.LEARNED).sum()),
                   "discarded_seeds": int((status[:, e] == teacher_lib.DISCARDED).sum())}
            if outcomes is not None:
                row["outcomes"] = outcomes[e]
            out.append(row)
        return out

    def edge_text(self, state: Any) -> str:
        """``; edges: <label> <success> L<n> D<n>, ...`` (empty without edge labels or a teacher config); with
        DDPG + HER edges each edge also shows its teacher episodes so far by outcome, ``[s/b/t/r]``: success,
        broken constraint, time-out, failed roll-in (summed over seeds), which says why an edge stays at 0."""
        edges = self.edge_states(state)
        if edges is None:
            return ""
        head = "; edges [success/broken/timeout/failed roll-in]: " if "outcomes" in edges[0] else "; edges: "
        return head + ", ".join(
            f"{x['edge']} {x['success_mean']:.2f} L{x['learned_seeds']} D{x['discarded_seeds']}"
            + (" [" + "/".join(str(v) for v in x["outcomes"].values()) + "]" if "outcomes" in x else "")
            for x in edges)

    def close(self) -> None:
        """Stop the live display (if any)."""
        if self._live is not None:
            self._live.stop()


def seed_sharding(num_seeds: int, devices: int | str | None):
    """A NamedSharding that splits the leading seed axis over N devices (None for one device).

    Every leaf of the run state carries the seed axis first, so one sharding serves the whole pytree and
    GSPMD keeps each seed's program on its own device. What that gives (tests/test_sharding_claim.py): the
    initial states are identical to one device's; the sharded program compiles to other kernels, so the
    states agree to float rounding for about one chunk and then drift apart, each seed continuing as another
    sample of the same distribution (per-seed interactions and learned edges differ from the one-device
    run's; only their distribution is the same). Repeating a run with the same seeds and the same number of
    devices is bit-identical.
    """
    mesh = dist.make_mesh(num_seeds, devices)
    return None if mesh is None else dist.seed_sharding(mesh)


def device_description() -> str:
    """``platform:kind xN`` of the default devices, for summary.json."""
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')} x{jax.device_count()}"


def eval_key(seed: int) -> jax.Array:
    """The PRNG key of seed ``seed``'s final evaluation (summary.json's success rates)."""
    return jax.random.PRNGKey(10_000 + seed)


class Background:
    """``fn(*args)`` in a daemon thread (an interrupted run does not wait for it); ``result()`` is its value,
    or None if it raised (the caller then does the work itself); ``result(reraise=True)`` raises what it
    raised instead (work the caller cannot do without)."""

    _threads: list[threading.Thread] = []  # every one started, for :meth:`running`

    def __init__(self, fn: Callable[..., Any], *args: Any):
        self._value: Any = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(fn, args), daemon=True)
        Background._threads = [t for t in Background._threads if t.is_alive()] + [self._thread]
        self._thread.start()

    @staticmethod
    def running() -> bool:
        """Whether a background compile is still running (a process that exits now must not finalise
        Python under it: XLA aborts the process, ``lsts_jax.cli.entry``)."""
        return any(t.is_alive() for t in Background._threads)

    def _run(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        try:
            self._value = fn(*args)
        except BaseException as e:  # noqa: BLE001 - kept for result(): a failed background compile only
            self._error = e  # costs the foreground one, unless the caller asks for it to be raised

    def result(self, reraise: bool = False) -> Any:
        self._thread.join()
        if reraise and self._error is not None:
            raise self._error
        return self._value


@contextlib.contextmanager
def _allocator_errors(num_seeds: int) -> Any:
    """An allocator failure inside the block is one :class:`TrainingError` line (the seeds in the batch and
    XLA's first line) instead of XLA's traceback."""
    try:
        yield
    except jax.errors.JaxRuntimeError as e:
        if "RESOURCE_EXHAUSTED" not in str(e):
            raise
        raise TrainingError(f"out of device memory in a chunk of {num_seeds} seed(s) "
                            f"({str(e).splitlines()[0]}): use fewer seeds or envs") from None


def launch_chunk(program: Callable[[Any], Any], state: Any, num_seeds: int) -> Any:
    """``program(state)`` for a batch of ``num_seeds`` seeds, dispatched, not waited for (JAX returns before
    the device is done), so that the host's work on the chunk before it overlaps this one;
    :func:`finish_chunk` waits. In both, an allocator failure is one :class:`TrainingError` line."""
    with _allocator_errors(num_seeds):
        return program(state)


def finish_chunk(result: Any, num_seeds: int) -> Any:
    """A :func:`launch_chunk` result, waited for."""
    with _allocator_errors(num_seeds):
        return jax.block_until_ready(result)



def _evaluation_fn(run: Any, episodes: int) -> Any:
    """``jit(vmap(evaluate))`` over seeds: (state, keys, greedy) -> EvalResult; one program for every policy
    mode (greedy is traced)."""

    def evaluate(st: Any, key: jax.Array, greedy: jax.Array) -> Any:
        return run.evaluator(episodes=episodes, greedy=greedy)(st, key)

    # the run's compiler options on both paths (this AOT one and ``lsts eval``'s plain call): same numbers
    return jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None)), compiler_options=compile_cache.compiler_options())


def compile_evaluation(run: Any, state: Any, num_seeds: int, episodes: int) -> Any:
    """The final evaluation compiled ahead of time for states shaped like ``state`` (arrays or
    ``ShapeDtypeStruct``s) and ``num_seeds`` seeds, for ``evaluate_seeds(compiled=...)``. Thread-safe: the
    driver compiles it beside the chunk's compile, so a run does not wait for it at the end."""
    shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), state)
    key = eval_key(0)
    keys = jax.ShapeDtypeStruct((num_seeds, *key.shape), key.dtype)
    return _evaluation_fn(run, episodes).lower(shapes, keys, jax.ShapeDtypeStruct((), bool)).compile()


def compile_programs(algo: Any, keys: jax.Array, env_name: str | None = None,
                     env_options: Mapping[str, Any] | None = None,
                     eval_episodes: int | None = None) -> tuple[Any, Any, Any, Background | None]:
    """``jit(vmap(algo.init))`` compiled for ``keys`` and ``jit(vmap(algo.chunk))`` for its output, through
    the traced-program cache (:mod:`lsts_jax.program_cache`: a warm start does not trace them again), the
    init's output shapes, and (``eval_episodes`` given) the final evaluation's :func:`compile_evaluation`
    as a :class:`Background` (else None).

    The three overlap: the init compiles while the chunk is traced, and the evaluation is traced and
    compiled while the chunk compiles, so on two cores the cold compile is about the chunk's trace and
    compile alone."""
    from lsts_jax.algorithms import config_of

    env = getattr(algo, "env", None)
    parts = {"algo": algo.name, "config": to_dict(config_of(algo)), "spec": algo.spec.text, "env": env_name,
             "env_options": dict(env_options or {}), "env_class": None if env is None else type(env).__qualname__,
             "env_state": program_cache.fingerprint(env), "env_params": repr(getattr(algo, "env_params", None))}
    objects = (env,) if env is not None else ()
    options = compile_cache.compiler_options()
    init_lowered, _ = program_cache.lower_cached(jax.vmap(algo.init), keys,
                                                 program_cache.program_key("init", parts, keys, *objects))
    init = Background(init_lowered.compile, options)  # XLA's compile releases the GIL: another core
    shapes = init_lowered.out_info
    chunk_lowered, _ = program_cache.lower_cached(jax.vmap(algo.chunk), shapes,
                                                  program_cache.program_key("chunk", parts, shapes, *objects))
    evaluation = (None if eval_episodes is None
                  else Background(compile_evaluation, algo, shapes, keys.shape[0], eval_episodes))
    chunk = chunk_lowered.compile(options)
    return init.result(reraise=True), chunk, shapes, evaluation


@dataclass
class Precompiled:
    """A run's programs compiled ahead of time (:func:`precompile`), for ``train(precompiled=...)``: a table
    compiles its next row while the current one runs."""

    num_seeds: int  # the seed count the programs were compiled for
    init: Any  # jit(vmap(algo.init)), compiled for the seeds' keys
    chunk: Any  # jit(vmap(algo.chunk)), compiled for the init's output
    evaluation: Any  # compile_evaluation's program (None where it failed: evaluate_seeds compiles then)
    seconds: float  # wall time of the three compiles (in the background: not waited for)


def precompile(algo: Any, seeds: Sequence[int], eval_episodes: int = 100, env_name: str | None = None,
               env_options: Mapping[str, Any] | None = None) -> Precompiled:
    """Compile ``algo``'s init, chunk and final evaluation for ``seeds`` (unsharded), as ``train`` would.
    Thread-safe; run it in a :class:`Background` thread beside another run."""
    t = time.time()
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    init, chunk, _, evaluation = compile_programs(algo, keys, env_name, env_options, eval_episodes)
    return Precompiled(len(seeds), init, chunk, evaluation.result(), time.time() - t)


def evaluate_seeds(run: Any, state: Any, seeds: list[int], episodes: int, sharding: Any = None,
                   compiled: Any = None) -> tuple[Any, Any]:
    """The final evaluation of every seed, as summary.json reports it: (main, greedy) ``EvalResult``s on the
    host, seeds stacked. LSTS's main mode samples its policies, DDPG + HER's is its deterministic policy
    and the baselines' the one they train with (then both are the same). ``lsts eval`` reruns exactly this
    on a saved run. ``compiled``: the program of ``compile_evaluation`` (unsharded runs), else it is
    compiled here."""
    keys = jnp.stack([eval_key(s) for s in seeds])
    if sharding is not None:
        keys = dist.global_array(keys, sharding)
    evaluate_fn = compiled if compiled is not None else _evaluation_fn(run, episodes)
    evs = {greedy: dist.to_host(evaluate_fn(state, keys, jnp.asarray(greedy))) for greedy in run.eval_modes}
    main = evs.get(False, evs.get(True))
    return main, evs.get(True, main)


def _take(state: Any, idx: np.ndarray) -> Any:
    return jax.tree.map(lambda x: x[idx], state)


def _put(state: Any, idx: np.ndarray, sub: Any) -> Any:
    return jax.tree.map(lambda x, y: x.at[idx].set(y), state, sub)


def _compacting(compact_seeds: str) -> bool:
    if compact_seeds not in COMPACT_SEEDS:
        raise ValueError(f"compact_seeds must be one of {', '.join(COMPACT_SEEDS)}, got {compact_seeds!r}")
    return compact_seeds == "on" or (compact_seeds == "auto" and jax.default_backend() == "cpu")


#: The checkpoint metadata that must match for ``resume`` to continue a run (a table row: its first three and
#: the env options).
RESUME_KEYS = ("algo", "config", "seeds", "env", "spec", "env_options")


def seed_entry(algo: Any, host: Any, i: int, seed: int, converged: np.ndarray, ev: Any) -> dict[str, Any]:
    """summary.json's per-seed entry of an algorithm without a teacher (a baseline run by ``train``), with the
    edge counters it keeps (DiRL: roll-in steps, learning steps and episodes per edge; ``results.edge_counters``)
    and, for DiRL, ``stuck`` (its planning found nothing left worth expanding, so it stopped before the budget)."""
    conv = bool(converged[i])
    entry = {"seed": int(seed), "converged": conv, "interactions": int(host.interactions[i]),
             "converged_at": int(host.converged_at[i]) if conv else None,
             "success_rate": float(ev.success_rate[i]), "eval_episodes": int(ev.episodes[i]),
             "nan": bool(host.nan[i]), **results.edge_counters(host, i)}
    if hasattr(host, "stuck"):  # DiRL (PPO or DDPG + HER edges): the run ended at a dead end of its planning
        entry["stuck"] = bool(host.stuck[i])
    path = [int(e) for e in np.asarray(ev.path[i]) if e >= 0]  # DiRL + HER: the evaluated (Dijkstra) path
    if path:
        entry["path"] = ["&".join(sorted(algo.spec.edges[e][2])) for e in path]
    return entry


def train(
    algo: Any,
    seeds: Sequence[int] = (0, 1),
    out: str | None = None,
    *,
    env_name: str | None = None,
    env_options: Mapping[str, Any] | None = None,
    resume: bool = False,
    eval_episodes: int = 100,
    progress: bool = True,
    devices: int | str | None = None,
    checkpoint: bool = True,
    checkpoint_every: float = 0.0,
    deadline: float | None = None,
    stop: Callable[[], bool] | None = None,
    max_chunks: int | None = None,
    return_state: bool = False,
    compact_seeds: str = "off",
    checkpoint_dir: str | None = None,
    table_row: bool = False,
    overwrite: bool = False,
    time_limit: float | None = None,
    memory_check: bool = True,
    _run_dir: Any = None,
    logger: str = "csv",
    env_shards: int = 1,
    precompiled: Precompiled | None = None,
) -> dict[str, Any] | tuple[dict[str, Any], Any]:
    """Run ``algo`` (an ``Algorithm``, :func:`lsts_jax.make_algo`) for every seed in one vmapped program;
    returns the summary dict (summary.json).

    ``max_chunks`` stops early after that many chunks (used by tests to simulate an interrupted run).
    ``return_state=True`` returns ``(summary, state)`` instead, with ``state`` the final run state on the host
    (leading seed axis; for LSTS ``state.log`` holds the learning curves, ``state.learner.params`` /
    ``state.teacher`` the policies and the teacher, e.g. for :func:`lsts_jax.evaluate.chain_episode`).
    ``checkpoint=False`` writes the summary and curves under ``out`` but no orbax checkpoints (no resume).
    ``checkpoint_every``: seconds of running between checkpoints (0: after every chunk; a run whose state is
    large, e.g. DDPG + HER's replay buffers, saves less often). The last chunk is always saved.
    ``deadline`` (a ``time.time()``) or SIGTERM (``timeout``, a scheduler) stop the run after its current
    chunk; ``stop`` replaces both with the caller's own test. A stopped run saves its state, evaluates and
    writes its summary with ``finished: false``, and ``resume=True`` continues it.
    ``env_options``: the constructor options the env was built with (``lsts train --env-set``); they go into
    the checkpoint metadata and the summary, and a resume with other options is refused.
    ``compact_seeds`` ("on", "off", "auto": on CPU backends only): once at most half of the seeds in the batch
    still run, continue with only those (one more compile per batch size, at most log2(seeds) of them). Under
    ``vmap`` a stopped seed still costs a full share of every chunk; every seed's computation is independent
    of the others', but XLA may pick other kernels for another batch size, so a seed's float round-off can
    differ from the uncompacted run's. The summary's ``batch_sizes`` records the sizes used.
    ``checkpoint_dir``: where checkpoints go (default ``out/checkpoints``).
    ``logger``: where the learner metrics of every chunk go (``lsts_jax.metrics``): ``"csv"`` (out/metrics.csv),
    ``"tensorboard"`` (the CSV and event files under out/tb/) or ``"none"``; a table row writes none.
    ``devices`` ('all' or N, over every process of a ``jax.distributed`` run) = seed shards x ``env_shards``
    (each seed's env batch split over that many devices, :mod:`lsts_jax.distributed`); only process 0
    writes ``out``, every process takes part in the checkpoints.

    ``table_row=True`` runs one row of ``lsts table``: checkpoints (if ``checkpoint_dir``) keep only the
    newest step and are deleted when the row finishes; a checkpoint of another algorithm, config, seed list or
    env options is discarded (the row starts over) instead of refused; a NaN stops only its seed; a stop raises
    :class:`RowInterrupted` after saving; nothing is evaluated or written (the table does that).

    ``out`` (not a table row) is a run directory (:mod:`lsts_jax.rundir`): checked, created and locked
    before anything compiles and held until the run returns; one that already holds anything is refused
    unless ``resume`` continues it or ``overwrite`` replaces it (the old content is kept in
    ``out/.replaced/<k>`` until the new summary is written). Every file is written atomically, summary.json
    last. ``time_limit``: seconds of running, counted from the end of compiling, after which no new chunk
    starts (as ``deadline``). A call runs at least one chunk, and saves it, before it checks for a stop, so a
    stopped run is always resumable (a table row instead saves the state it has, its initial one included).
    ``memory_check``: refuse (:class:`lsts_jax.memory.MemoryEstimateError`) a run whose state will not fit
    the device, before compiling it (``LSTS_SKIP_MEMORY_CHECK=1`` also skips the check).
    """
    call = dict(locals())
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("need at least one seed")
    if resume and not checkpoint:
        raise ValueError("resume needs checkpoints; drop --no-checkpoint")
    if not checkpoint_every >= 0:  # also catches NaN
        raise ValueError(f"checkpoint_every must be >= 0 seconds, got {checkpoint_every}")
    require_positive_int("eval_episodes", eval_episodes)  # else it fails only after the whole training run
    if time_limit is not None and not (time_limit > 0 and np.isfinite(time_limit)):
        raise ValueError(f"time_limit must be a finite number of seconds > 0, got {time_limit}")
    compact = _compacting(compact_seeds)
    if logger not in metrics.LOGGERS:
        raise ValueError(f"logger must be one of {', '.join(metrics.LOGGERS)}, got {logger!r}")
    ckpt_dir = checkpoint_dir or (os.path.join(out, "checkpoints") if out else None)
    if resume and checkpoint and not table_row and not _has_steps(ckpt_dir):
        if out and os.path.isdir(out):
            RunLock(out).probe()  # a run still writing its first checkpoint is named as such
        raise TrainingError(f"--resume: no checkpoint in {os.path.abspath(ckpt_dir) if ckpt_dir else '(no --out)'}"
                            " (nothing was saved there); drop --resume to start afresh")
    from lsts_jax import memory

    check_memory = memory_check and not memory.skip_requested()
    if check_memory and _run_dir is None:

        n_dev = len(jax.devices()) if devices == "all" else devices
        n_dev = int(n_dev) if str(n_dev).isdigit() and int(n_dev) >= 1 else 1  # a bad value: seed_sharding says so
        memory.check_fits(algo.init, jax.random.PRNGKey(seeds[0]), len(seeds), devices=n_dev)
    if out and not table_row and _run_dir is None and dist.is_writer():  # the run directory, before compiling
        with prepare_run_dir(out, resume=resume, overwrite=overwrite) as run_dir:
            return train(**(call | {"_run_dir": run_dir}))
    from lsts_jax.algorithms import config_of

    name, config, spec = algo.name, config_of(algo), algo.spec
    t_start = time.time()
    ckpt = None
    if ckpt_dir and checkpoint:
        from lsts_jax.checkpoint import RunCheckpointer  # orbax only when checkpoints are written

        if table_row and not resume and os.path.isdir(ckpt_dir):
            shutil.rmtree(ckpt_dir)  # a fresh row: an old row's state must not be continued later
        ckpt = RunCheckpointer(ckpt_dir, **({"max_to_keep": 1} if table_row else {}), warn=_warn)
    meta_expected = json.loads(json.dumps(  # JSON round trip: tuples become lists, as after a restore
        {"env": env_name, "algo": name, "spec": spec.text, "seeds": seeds, "config": to_dict(config),
         "env_options": dict(env_options or {})}
    ))
    saved_meta = ckpt.meta() if resume and ckpt is not None else None
    if saved_meta is not None:  # before compiling: a mismatch is refused (a row: started over) at once
        saved_meta.setdefault("env_options", {})  # checkpoints written before the field existed: default options
        keys = (*RESUME_KEYS[:3], "env_options") if table_row else RESUME_KEYS
        bad = next((k for k in keys if saved_meta.get(k) != meta_expected[k]), None)
        if bad is not None and not table_row:
            changed = "; ".join(f"{k}: {a!r} -> {b!r}" for k, a, b in
                                dict_diff({k: saved_meta.get(k) for k in keys}, {k: meta_expected[k] for k in keys}))
            raise TrainingError(f"--resume: the checkpoint in {ckpt.directory} was made with a different {bad} "
                                f"(checkpoint -> now: {changed}); use a new --out or drop --resume")
        if bad is not None:
            if progress:
                print(f"  [{name}] the checkpoint in {ckpt_dir} is for another algorithm, config, seed list or "
                      "env options; starting the row over", file=sys.stderr, flush=True)
            ckpt.close()
            shutil.rmtree(ckpt_dir)
            ckpt = RunCheckpointer(ckpt_dir, max_to_keep=1, warn=_warn)
            saved_meta = None
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    mesh = dist.make_mesh(len(seeds), devices, env_shards, dist.learner_num_envs(config))
    sharding = None if mesh is None else dist.seed_sharding(mesh)
    if sharding is not None and compact:
        raise ValueError("compact_seeds cannot be combined with sharding the seeds over devices")
    if sharding is None:
        init_fn = jax.jit(jax.vmap(algo.init))
        chunk_fn = jax.jit(jax.vmap(algo.chunk))
    else:
        keys = dist.global_array(keys, sharding)
        state_sharding = dist.state_shardings(jax.eval_shape(jax.vmap(algo.init), keys), mesh)
        init_fn = jax.jit(jax.vmap(algo.init), in_shardings=sharding, out_shardings=state_sharding)
        chunk_fn = jax.jit(jax.vmap(algo.chunk), in_shardings=(state_sharding,), out_shardings=state_sharding)

    t0 = time.time()
    if precompiled is not None and (sharding is not None or precompiled.num_seeds != len(seeds)):
        precompiled = None  # compiled for another layout: compile here
    with dist.env_axis(mesh):  # traced here: the learner's batches split over the env axis
        if precompiled is not None:  # compiled beforehand (a table's next row): nothing to wait for
            if check_memory:
                memory.check_compiled_fits(precompiled.chunk, len(seeds))
            state = precompiled.init(keys)
            eval_program = None
            compiled = {len(seeds): precompiled.chunk}
        elif sharding is None:
            # the final evaluation compiles beside the chunk's compile (an unsharded run's summary)
            init_program, chunk_program, _, eval_program = compile_programs(
                algo, keys, env_name, env_options, None if table_row else eval_episodes)
            if check_memory:  # before the state exists: its buffers are part of the program's need
                memory.check_compiled_fits(chunk_program, len(seeds))
            state = init_program(keys)
            compiled = {len(seeds): chunk_program}  # the compiled chunk per batch size
        else:
            state = init_fn(keys)
            eval_program = None
            compiled = {len(seeds): chunk_fn.lower(state).compile(compile_cache.compiler_options())}
    compile_seconds = time.time() - t0

    chunks = 0
    batch = np.arange(len(seeds))  # the seeds each chunk steps (all of them unless compacted)
    # the earlier calls of a resumed run (their shares of the *_total fields of the summary)
    before = {"run_seconds": 0.0, "compile_seconds": 0.0, "wall_seconds": 0.0, "calls": 0, "chunks": 0,
              "batch_sizes": []}
    recompile_seconds = 0.0

    def compile_for(n: int, st: Any) -> None:
        nonlocal recompile_seconds
        if n not in compiled:
            t_c = time.time()
            compiled[n] = chunk_fn.lower(_take(st, batch)).compile(compile_cache.compiler_options())
            recompile_seconds += time.time() - t_c

    if saved_meta is not None:
        t_restore = time.time()
        restored = ckpt.restore(state)
        assert restored is not None
        state, meta = restored
        if sharding is not None:
            state = dist.global_array(state, state_sharding)
        restore_seconds = time.time() - t_restore
        chunks = int(meta["chunks"])
        # checkpoints written before these fields existed count as one call of unknown time (a table row's
        # older checkpoints name them without "_total")
        before = {k: float(meta.get(f"{k}_total", meta.get(k, 0.0)))
                  for k in ("run_seconds", "compile_seconds", "wall_seconds")}
        before |= {"calls": int(meta.get("calls", 1)), "chunks": chunks,
                   "batch_sizes": list(meta.get("batch_sizes", []))}
        batch = np.asarray(meta.get("batch", range(len(seeds))), int)
        compile_for(len(batch), state)
        compile_seconds, recompile_seconds = compile_seconds + recompile_seconds, 0.0
        if table_row:
            if progress:
                print(f"  [{name}] resumed from {ckpt_dir} at {np.asarray(state.interactions).mean():,.0f} "
                      f"interactions per seed, {len(batch)} seeds in the batch (compile {compile_seconds:.0f} s, "
                      f"restore {restore_seconds:.0f} s)", file=sys.stderr, flush=True)
        elif progress:
            print(f"resumed from checkpoint step {chunks} in {ckpt.directory} (compile {compile_seconds:.1f} s, "
                  f"restore {restore_seconds:.1f} s)", file=sys.stderr)
    sizes_used = {len(seeds), len(batch), *before["batch_sizes"]}

    running_fn = jax.jit(jax.vmap(algo.running))  # the run's own loop condition (``train_until`` included)
    conv_fn = jax.jit(jax.vmap(algo.converged))

    def active(st: Any) -> np.ndarray:
        return dist.to_host(running_fn(st))

    teacher = getattr(config, "teacher", None) if hasattr(state, "teacher_steps") else None
    # learner metrics from process 0 of a one-process run (a multi-process state is not addressable there)
    metrics_log = metrics.open_logger(logger if jax.process_count() == 1 else "none", None if table_row else out,
                                      start_chunk=chunks)
    bar = Progress(enabled=progress and not table_row and dist.is_writer(), teacher=teacher,
                   edge_labels=[results.edge_label(spec, e) for e in range(spec.num_edges)] if teacher else None)
    stop_request = stop if stop is not None else StopRequest(deadline)
    on_sigterm = contextlib.nullcontext() if stop is not None else sigterm_sets(
        stop_request, "SIGTERM: training stops after its current chunk" + (" and saves it" if ckpt else ""))
    t_run = last_save = time.time()
    if time_limit is not None:  # the clock starts now, after compiling
        stop_request = _either(stop_request, StopRequest(t_run + time_limit))
    saved = ckpt.latest_step() if ckpt is not None and table_row else chunks
    # this call runs (and saves) one chunk before it looks at a stop; a table row saves its state as it stands
    first_chunk = -1 if table_row else chunks

    def run_so_far() -> float:
        return time.time() - t_run - recompile_seconds

    def totals(run_seconds: float | None = None) -> dict:
        """This call's times (run time so far unless given) added to the earlier calls' (checkpoint meta and
        summary alike)."""
        return {
            "calls": before["calls"] + 1,
            "run_seconds_total": before["run_seconds"] + (run_so_far() if run_seconds is None else run_seconds),
            "compile_seconds_total": before["compile_seconds"] + compile_seconds + recompile_seconds,
            "wall_seconds_total": before["wall_seconds"] + time.time() - t_start,
        }

    def save(st: Any, step: int, in_batch: np.ndarray) -> None:
        nonlocal saved, last_save
        ckpt.save(step, st, meta_expected | {"chunks": step, "batch": [int(b) for b in in_batch],
                                             "batch_sizes": sorted(sizes_used)} | totals())
        saved, last_save = step, time.time()

    def record(st: Any, step: int, in_batch: np.ndarray) -> None:
        """The host's work on a finished chunk (its metrics, a checkpoint when due, the progress line); the
        loop does it while the next chunk runs on the device. The metrics and the checkpoint only copy from
        the device; the progress line's few device computations queue behind the running chunk, so they
        come last."""
        metrics_log.log_chunk(step, seeds, st, in_batch)
        if ckpt is not None and dist.agree(time.time() - last_save >= checkpoint_every):
            save(st, step, in_batch)
        if table_row and progress:
            bar.line(seeds, dist.host_view(st), config.budget, conv_fn(st), len(in_batch), label=name)
        else:
            bar.update(seeds, dist.host_view(st), config.budget)

    def stopping() -> bool:
        return (max_chunks is not None and chunks >= max_chunks) or (
            chunks > first_chunk and dist.agree(stop_request()))

    stopped = False
    # the last finished chunk whose host work (``record``) is still to do: it is done after the next chunk
    # is dispatched, so the device does not wait for the host's metrics, checkpoint and progress line
    pending: tuple[Any, int, np.ndarray] | None = None
    with on_sigterm:
        try:
            while (act := active(state)).any():
                if stopping():
                    stopped = True
                    break
                if compact and act.sum() <= len(batch) // 2:
                    batch = np.flatnonzero(act)
                    compile_for(len(batch), state)
                    sizes_used.add(len(batch))
                program = compiled[len(batch)]
                whole = len(batch) == len(seeds)
                launched = launch_chunk(program, state if whole else _take(state, batch), len(batch))
                if pending is not None:
                    record(*pending)
                    pending = None
                new_state = finish_chunk(launched, len(batch))
                if not whole:
                    new_state = _put(state, batch, new_state)
                if not table_row and bool(np.any(nan := dist.to_host(new_state.nan))):
                    bad = [s for s, n in zip(seeds, nan, strict=True) if n]
                    good = ckpt.verified_step if ckpt is not None else None
                    where = f"; last good checkpoint: {ckpt.directory} (step {good})" if good else ""
                    raise TrainingError(f"NaN in the losses for seed(s) {bad}: run stopped{where}")
                state = new_state
                chunks += 1
                pending = (state, chunks, batch)
            if pending is not None:
                record(*pending)
        finally:
            bar.close()
            metrics_log.close()
    finished = not active(state).any()
    if ckpt is not None and saved != chunks and not (table_row and finished):
        save(state, chunks, batch)  # the last chunk, whatever ended the loop (done, limit, SIGTERM); a
        # finished row keeps none
    run_seconds = run_so_far()
    if ckpt is not None:
        ckpt.close()
        if table_row and finished:
            shutil.rmtree(ckpt_dir, ignore_errors=True)
    if table_row and stopped:
        raise RowInterrupted(name, float(np.asarray(state.interactions).mean()), ckpt_dir if ckpt else None,
                             bar.edge_states(dist.host_view(state)) if hasattr(state, "teacher_steps") else None)
    converged = dist.to_host(conv_fn(state))
    summary = {
        "env": env_name,
        "env_options": meta_expected["env_options"],
        "env_config": constructor_options(env_name, meta_expected["env_options"]),
        "algo": name,
        "learner": algo.learner,
        "spec": spec.text,
        "edges": [results.edge_label(spec, e) for e in range(spec.num_edges)],
        "config": to_dict(config),
        "device": device_description(),
        "devices_used": 1 if mesh is None else int(mesh.size),
        "env_shards": 1 if mesh is None else int(mesh.shape["envs"]),
        "processes": jax.process_count(),
        "jax_version": jax.__version__,
        "compile_seconds": compile_seconds + recompile_seconds,
        # compiled beforehand in the background (a table's row while the row before it ran): not waited for
        "background_compile_seconds": 0.0 if precompiled is None else precompiled.seconds,
        "run_seconds": run_seconds,
        "wall_seconds": time.time() - t_start,
        "chunks": chunks,
        # a run continued with --resume: the *_seconds above are this call's; these add the earlier calls'
        # (their wall time as measured up to each call's last checkpoint)
        "resumed_chunks": before["chunks"],
        **totals(run_seconds),
        "batch_sizes": sorted(sizes_used, reverse=True),  # seeds per chunk: more than one size = compacted
        "finished": finished,
    }
    host = dist.to_host(state)
    if table_row:  # the table evaluates and reports its rows itself
        summary["converged"] = [bool(c) for c in converged]
        return summary, host
    title = f"{name} on {env_name}: {spec.text}"
    # the plot (matplotlib, Python) renders in another thread while XLA runs the evaluation
    curves_png = (Background(results.curves_png_bytes, spec, seeds, host.log, title)
                  if _run_dir is not None and hasattr(host, "log") else None)
    ev_main, ev_greedy = evaluate_seeds(algo, state, seeds, eval_episodes, sharding,
                                        compiled=None if eval_program is None else eval_program.result())
    per_seed = []
    for i, s in enumerate(seeds):
        entry = (results.seed_summary(spec, s, host, ev_main, i) if hasattr(host, "teacher_steps")
                 else seed_entry(algo, host, i, s, converged, ev_main))
        entry["success_rate_greedy"] = float(ev_greedy.success_rate[i])
        per_seed.append(entry)
    summary["seeds"] = per_seed
    summary["aggregate"] = results.aggregate(per_seed)
    if _run_dir is not None:  # every file atomically, summary.json last; then the replaced run goes
        files: dict[str, bytes | str] = {}
        if hasattr(host, "log"):
            files["curves.csv"] = results.curves_csv_text(spec, seeds, host.log)
            png = None if curves_png is None else curves_png.result()
            files["curves.png"] = png if png is not None else results.curves_png_bytes(spec, seeds, host.log, title)
        if hasattr(host, "teacher"):
            files["policies.msgpack"] = policies.to_bytes(host)  # small: copied off a GPU, rendered
        _run_dir.write_outputs(files, summary)
        _run_dir.commit()
    return (summary, host) if return_state else summary


def _warn(message: str) -> None:
    """A checkpoint fallback, as one line on stderr."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


def _has_steps(directory: str | None) -> bool:
    """Whether ``directory`` holds any checkpoint step (a numbered entry), without creating it."""
    return bool(directory) and os.path.isdir(directory) and any(e.isdigit() for e in os.listdir(directory))


def _either(a: Callable[[], bool], b: Callable[[], bool]) -> Callable[[], bool]:
    return lambda: a() or b()


def dict_diff(old: Any, new: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """The dotted keys where two nested dicts differ, as ``(key, old, new)`` (a missing key: None)."""
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        out = []
        for k in list(old) + [k for k in new if k not in old]:
            out += dict_diff(old.get(k), new.get(k), f"{prefix}{k}.")
        return out
    return [] if old == new else [(prefix.rstrip("."), old, new)]
