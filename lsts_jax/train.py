"""The host driver of a training run: seeds vmapped, chunked, checkpointed, reported.

``train(...)`` compiles the curriculum's chunk function once for all seeds (ahead of time, so compile time
is measured separately), runs chunks until every seed has finished or spent its budget, saves a
checkpoint after each chunk, evaluates the composed policy chain, and writes summary.json, curves.csv,
curves.png and policies.msgpack (the learned policies and teacher alone, ``lsts_jax.policies``: what
``lsts render`` and ``lsts eval`` load). ``resume=True`` restores the latest checkpoint in
``out/checkpoints`` and continues; the result is identical to an uninterrupted run with the same seeds on
the same device.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from lsts_jax import policies, results
from lsts_jax import teacher as teacher_lib
from lsts_jax.config import to_dict
from lsts_jax.curricula import lsts_her
from lsts_jax.curricula.lsts import LSTSConfig, make_run
from lsts_jax.spec import SpecGraph
from lsts_jax.stopping import StopRequest, sigterm_sets
from lsts_jax.validation import require_positive_int

ALGOS = ("lsts", "lsts_ct")


class TrainingError(RuntimeError):
    """A run that cannot go on (NaN losses, a checkpoint that does not match the configuration)."""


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

    def edge_text(self, state: Any) -> str:
        """``; edges: <label> <success> L<n> D<n>, ...`` (empty without edge labels or a teacher config)."""
        if self._success is None or not self.edge_labels:
            return ""
        success = np.asarray(self._success(state.teacher)).mean(0)
        status = np.asarray(state.teacher.status)
        parts = [f"{label} {success[e]:.2f} L{int((status[:, e] == teacher_lib.LEARNED).sum())}"
                 f" D{int((status[:, e] == teacher_lib.DISCARDED).sum())}" for e, label in enumerate(self.edge_labels)]
        return "; edges: " + ", ".join(parts)

    def close(self) -> None:
        """Stop the live display (if any)."""
        if self._live is not None:
            self._live.stop()


def seed_sharding(num_seeds: int, devices: int | str | None):
    """A NamedSharding that splits the leading seed axis over a 1-D device mesh (None for one device).

    Every leaf of the run state carries the seed axis first, so one sharding serves the whole pytree and
    GSPMD keeps each seed's program on its own device: results equal the single-device run.
    """
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    if devices in (None, 1, "1"):
        return None
    avail = jax.devices()
    if devices == "all":
        n = len(avail)
    else:
        try:
            n = int(devices)
        except (TypeError, ValueError):
            raise ValueError(f"devices must be 'all' or a positive integer, got {devices!r}") from None
        if not 1 <= n <= len(avail):
            raise ValueError(f"devices={n} but {len(avail)} device(s) are visible ({avail[0].platform})")
    if n == 1:
        return None
    if num_seeds % n:
        raise ValueError(f"{num_seeds} seeds cannot be split evenly over {n} devices; use a multiple of {n}")
    return NamedSharding(Mesh(np.array(avail[:n]), ("seeds",)), PartitionSpec("seeds"))


def device_description() -> str:
    """``platform:kind xN`` of the default devices, for summary.json."""
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')} x{jax.device_count()}"


def eval_key(seed: int) -> jax.Array:
    """The PRNG key of seed ``seed``'s final evaluation (summary.json's success rates)."""
    return jax.random.PRNGKey(10_000 + seed)


def evaluate_seeds(run: Any, state: Any, seeds: list[int], episodes: int, sharding: Any = None) -> tuple[Any, Any]:
    """The final evaluation of every seed, as summary.json reports it: (main, greedy) ``EvalResult``s on the
    host, seeds stacked. LSTS's main mode samples its policies, DDPG + HER's is its deterministic policy
    (then both are the same). ``lsts eval`` reruns exactly this on a saved run."""
    keys = jnp.stack([eval_key(s) for s in seeds])
    if sharding is not None:
        keys = jax.device_put(keys, sharding)

    def evaluate(st: Any, key: jax.Array, greedy: jax.Array) -> Any:
        return run.evaluator(episodes=episodes, greedy=greedy)(st, key)

    # One compile for every policy mode (greedy is traced).
    evaluate_fn = jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None)))
    evs = {greedy: jax.device_get(evaluate_fn(state, keys, jnp.asarray(greedy))) for greedy in run.eval_modes}
    return evs.get(False, evs[True]), evs[True]


def train(
    env: Any,
    env_params: Any,
    env_name: str,
    spec: SpecGraph,
    config: LSTSConfig | lsts_her.LSTSHERConfig,
    algo: str = "lsts",
    seeds: list[int] | None = None,
    out: str | None = None,
    resume: bool = False,
    eval_episodes: int = 100,
    progress: bool = True,
    max_chunks: int | None = None,
    devices: int | str | None = None,
    return_state: bool = False,
    checkpoint: bool = True,
    checkpoint_every: float = 0.0,
    deadline: float | None = None,
    stop: Callable[[], bool] | None = None,
    env_options: Mapping[str, Any] | None = None,
) -> dict[str, Any] | tuple[dict[str, Any], Any]:
    """Run ``algo`` for every seed in one vmapped program; returns the summary dict (see DESIGN.md).

    ``max_chunks`` stops early after that many chunks (used by tests to simulate an interrupted run).
    ``return_state=True`` returns ``(summary, state)`` instead, with ``state`` the final run state on the host
    (leading seed axis; ``state.log`` holds the learning curves, ``state.learner.params`` / ``state.teacher``
    the policies and the teacher, e.g. for :func:`lsts_jax.evaluate.chain_episode`).
    ``checkpoint=False`` writes the summary and curves under ``out`` but no orbax checkpoints (no resume).
    ``checkpoint_every``: seconds of running between checkpoints (0: after every chunk; a run whose state is
    large, e.g. DDPG + HER's replay buffers, saves less often). The last chunk is always saved.
    ``deadline`` (a ``time.time()``) or SIGTERM (``timeout``, a scheduler) stop the run after its current
    chunk; ``stop`` replaces both with the caller's own test. A stopped run saves its state, evaluates and
    writes its summary with ``finished: false``, and ``resume=True`` continues it.
    ``env_options``: the constructor options ``env`` was built with (``lsts train --env-set``); they go into
    the checkpoint metadata and the summary, and a resume with other options is refused.
    """
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    seeds = list(range(2)) if seeds is None else list(seeds)
    if not seeds:
        raise ValueError("need at least one seed")
    if resume and not checkpoint:
        raise ValueError("resume needs checkpoints; drop --no-checkpoint")
    if not checkpoint_every >= 0:  # also catches NaN
        raise ValueError(f"checkpoint_every must be >= 0 seconds, got {checkpoint_every}")
    require_positive_int("eval_episodes", eval_episodes)  # else it fails only after the whole training run
    her = isinstance(config, lsts_her.LSTSHERConfig)
    if algo == "lsts_ct":
        if her:
            raise ValueError("--algo lsts_ct is not supported with DDPG + HER (panda envs); use --algo lsts")
        config = config.with_ct(True)
    t_start = time.time()
    ckpt = None
    if out and checkpoint:
        from lsts_jax.checkpoint import RunCheckpointer  # orbax only when checkpoints are written

        ckpt = RunCheckpointer(os.path.join(out, "checkpoints"))
    meta_expected = json.loads(json.dumps(  # JSON round trip: tuples become lists, as after a restore
        {"env": env_name, "algo": algo, "spec": spec.text, "seeds": seeds, "config": to_dict(config),
         "env_options": dict(env_options or {})}
    ))
    resuming = resume and ckpt is not None and ckpt.latest_step() is not None
    if resuming:  # before compiling: a mismatch is refused at once
        meta = ckpt.meta()
        assert meta is not None
        meta.setdefault("env_options", {})  # checkpoints written before the field existed: default options
        for k in ("env", "algo", "spec", "seeds", "config", "env_options"):
            if meta.get(k) != meta_expected[k]:
                raise TrainingError(
                    f"--resume: the checkpoint in {ckpt.directory} was made with a different {k} "
                    f"({meta.get(k)!r} vs {meta_expected[k]!r}); use a new --out or drop --resume"
                )
    run = (lsts_her.make_run if her else make_run)(config, env, env_params, spec)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    sharding = seed_sharding(len(seeds), devices)
    if sharding is None:
        init_fn = jax.jit(jax.vmap(run._init))
        chunk_fn = jax.jit(jax.vmap(run._chunk))
    else:
        keys = jax.device_put(keys, sharding)
        init_fn = jax.jit(jax.vmap(run._init), in_shardings=sharding, out_shardings=sharding)
        chunk_fn = jax.jit(jax.vmap(run._chunk), in_shardings=sharding, out_shardings=sharding)

    t0 = time.time()
    state = init_fn(keys)
    compiled_chunk = chunk_fn.lower(state).compile()
    compile_seconds = time.time() - t0

    chunks = 0
    # the earlier calls of a resumed run (their shares of the *_total fields of the summary)
    before = {"run_seconds": 0.0, "compile_seconds": 0.0, "wall_seconds": 0.0, "calls": 0, "chunks": 0}
    if resuming:
        restored = ckpt.restore(state)
        assert restored is not None
        state, meta = restored
        if sharding is not None:
            state = jax.device_put(state, sharding)
        chunks = int(meta["chunks"])
        # checkpoints written before these fields existed count as one call of unknown time
        before = {"run_seconds": float(meta.get("run_seconds_total", 0.0)),
                  "compile_seconds": float(meta.get("compile_seconds_total", 0.0)),
                  "wall_seconds": float(meta.get("wall_seconds_total", 0.0)),
                  "calls": int(meta.get("calls", 1)), "chunks": chunks}
        print(f"resumed from checkpoint step {chunks} in {ckpt.directory}", file=sys.stderr)

    running_fn = jax.jit(jax.vmap(run._running))  # the run's own loop condition (``train_until`` included)

    def running(st: Any) -> bool:
        return bool(np.any(np.asarray(running_fn(st))))

    bar = Progress(enabled=progress, edge_labels=[results.edge_label(spec, e) for e in range(spec.num_edges)],
                   teacher=config.teacher)
    stop_request = stop if stop is not None else StopRequest(deadline)
    on_sigterm = contextlib.nullcontext() if stop is not None else sigterm_sets(
        stop_request, "SIGTERM: training stops after its current chunk" + (" and saves it" if ckpt else ""))
    t_run = last_save = time.time()
    saved = chunks

    def totals(run_seconds: float) -> dict:
        """This call's times added to the earlier calls' (checkpoint meta and summary alike)."""
        return {
            "calls": before["calls"] + 1,
            "run_seconds_total": before["run_seconds"] + run_seconds,
            "compile_seconds_total": before["compile_seconds"] + compile_seconds,
            "wall_seconds_total": before["wall_seconds"] + time.time() - t_start,
        }

    def save_meta() -> dict:
        return meta_expected | {"chunks": chunks} | totals(time.time() - t_run)

    def stopping() -> bool:
        return (max_chunks is not None and chunks >= max_chunks) or stop_request()

    with on_sigterm:
        try:
            while running(state) and not stopping():
                new_state = compiled_chunk(state)
                jax.block_until_ready(new_state)
                if bool(np.any(np.asarray(new_state.nan))):
                    bad = [s for s, n in zip(seeds, np.asarray(new_state.nan), strict=True) if n]
                    where = f"; last good checkpoint: {ckpt.directory} (step {saved})" if ckpt and saved else ""
                    raise TrainingError(f"NaN in the losses for seed(s) {bad}: run stopped{where}")
                state = new_state
                chunks += 1
                if ckpt is not None and time.time() - last_save >= checkpoint_every:
                    ckpt.save(chunks, state, save_meta())
                    saved, last_save = chunks, time.time()
                bar.update(seeds, state, config.budget)
        finally:
            bar.close()
    if ckpt is not None and saved != chunks:  # the last chunk, whatever ended the loop (done, limit, SIGTERM)
        ckpt.save(chunks, state, save_meta())
    run_seconds = time.time() - t_run

    ev_main, ev_greedy = evaluate_seeds(run, state, seeds, eval_episodes, sharding)
    host = jax.device_get(state)

    per_seed = []
    for i, s in enumerate(seeds):
        entry = results.seed_summary(spec, s, host, ev_main, i)
        entry["success_rate_greedy"] = float(ev_greedy.success_rate[i])
        per_seed.append(entry)
    summary = {
        "env": env_name,
        "env_options": meta_expected["env_options"],
        "algo": algo,
        "spec": spec.text,
        "edges": [results.edge_label(spec, e) for e in range(spec.num_edges)],
        "config": to_dict(config),
        "device": device_description(),
        "devices_used": 1 if sharding is None else int(sharding.mesh.size),
        "jax_version": jax.__version__,
        "compile_seconds": compile_seconds,
        "run_seconds": run_seconds,
        "wall_seconds": time.time() - t_start,
        "chunks": chunks,
        # a run continued with --resume: the *_seconds above are this call's; these add the earlier calls'
        # (their wall time as measured up to each call's last checkpoint)
        "resumed_chunks": before["chunks"],
        **totals(run_seconds),
        "finished": not running(state),
        "seeds": per_seed,
        "aggregate": results.aggregate(per_seed),
    }
    if out:
        os.makedirs(out, exist_ok=True)
        results.write_summary(os.path.join(out, "summary.json"), summary)
        results.write_curves_csv(os.path.join(out, "curves.csv"), spec, seeds, host.log)
        results.plot_curves(
            os.path.join(out, "curves.png"), spec, seeds, host.log, title=f"{algo} on {env_name}: {spec.text}"
        )
        with open(os.path.join(out, "policies.msgpack"), "wb") as f:  # small: copied off a GPU, rendered
            f.write(policies.to_bytes(host))
    if ckpt is not None:
        ckpt.close()
    return (summary, host) if return_state else summary
