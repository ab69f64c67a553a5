"""The ``lsts`` command line: ``lsts train | table | eval | render | config | bench``.

``eval`` and ``render`` load a finished run directory (summary.json + policies.msgpack,
:mod:`lsts_jax.playback`); ``bench`` runs the benchmark scripts of a source checkout (``bench/run.py``).

Arguments are validated on the host; a bad argument, an unparsable spec or a spec that names propositions
the env cannot label ends with a one-line error (exit status 2), never a traceback. So does anything else a
user can cause: an occupied, locked or unwritable run directory, a damaged checkpoint or run directory, a
run that will not fit the device's memory, an OSError while writing (a full disk). ``lsts --debug ...``
shows the traceback instead; an unexpected internal error keeps its traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

from envs_jax.registry import _ENTRIES

ENV_NAMES = tuple(e.cli_name for e in _ENTRIES)
#: The algorithms, as ``lsts_jax.algorithms.ALGOS`` (repeated so ``lsts --help`` imports no JAX; tested equal).
ALGO_NAMES = ("lsts", "lsts_ct", "dirl", "dirl_c", "tscl", "qrm", "gsrs", "scratch")
PRESET_NAMES = ("quick", "paper", "reference")

#: Flags that duplicated a config field, and what to write instead (they exit 2 with this line).
RETIRED_TRAIN_FLAGS = {"--budget": "--set budget={}", "--start": "--set task.start={}"}
RETIRED_TABLE_FLAGS = {
    "--budget": "--set budget={}",
    "--eval-budget": "--set train_until={}",
    "--dirl-k": "--set edge_interactions={}",
    "--full-task-envs": "--set scratch.ppo.num_envs={0} --set gsrs.ppo.num_envs={0} --set tscl.ppo.num_envs={0} "
                        "--set qrm.num_envs={0} --set qrm.batch_size={0} (and, to keep QRM's replay ratio, "
                        "qrm.updates_per_iteration=8 with the quick preset, 4 with paper, and "
                        "qrm.buffer_capacity at least 64 x {0})",
    "--dirl-envs": "--set dirl.ppo.num_envs={0} --set dirl_c.ppo.num_envs={0}",
}


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line on stderr (no usage block), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (--help lists the flags)\n")


#: The most seeds one run takes (beyond it the seed list alone is large; the memory check refuses earlier).
MAX_SEEDS = 1_000_000
#: Seeds are PRNG seeds of 32 bits.
MAX_SEED = 2**31 - 1
#: The most evaluation episodes per seed (every episode is a row of the evaluation batch).
MAX_EPISODES = 1_000_000
#: What skips the memory check besides the flag.


def require_range(flag: str, v: float, low: float, high: float | None = None, low_open: bool = False) -> None:
    """Raise :class:`CLIError` naming ``flag`` and the allowed range unless ``v`` is finite and in it."""
    ok = math.isfinite(v) and (v > low if low_open else v >= low) and (high is None or v <= high)
    if not ok:
        def num(x: float) -> str:
            return f"{int(x):,}" if float(x).is_integer() else f"{x:g}"

        allowed = f"{'>' if low_open else '>='} {num(low)}" + (f" and <= {num(high)}" if high is not None else "")
        raise CLIError(f"{flag} must be a finite number {allowed}, got {v}")


def _parse_seeds(text: str) -> list[int]:
    """``4`` -> [0, 1, 2, 3]; ``3,7,9`` -> [3, 7, 9]; ``10:20`` -> [10, ..., 19]."""
    try:
        if "," in text:
            seeds = [int(s) for s in text.split(",") if s.strip()]
        elif ":" in text:
            a, b = (int(x) for x in text.split(":", 1))
            if not 0 < b - a <= MAX_SEEDS:
                raise CLIError(f"--seeds range {text!r} must hold 1 to {MAX_SEEDS:,} seeds (A:B with A < B)")
            seeds = list(range(a, b))
        else:
            n = int(text)
            if not 1 <= n <= MAX_SEEDS:
                raise CLIError(f"--seeds must be a count in [1, {MAX_SEEDS:,}], got {n}")
            seeds = list(range(n))
    except ValueError:
        raise CLIError(f"--seeds expects a count (4), a list (3,7,9) or a range (10:20), got {text!r}") from None
    bad = [s for s in seeds if not 0 <= s <= MAX_SEED]
    if bad or not seeds or len(set(seeds)) != len(seeds):
        why = f"seeds must lie in [0, {MAX_SEED}], got {bad[0]}" if bad else "seeds must be distinct and not empty"
        raise CLIError(f"--seeds {text!r}: {why}")
    return seeds


def _check_devices(text: str) -> None:
    if text != "all" and not (text.isdigit() and int(text) >= 1):
        raise CLIError(f"--devices must be 'all' or an integer >= 1, got {text!r}")


def _check_run_flags(args: argparse.Namespace) -> None:
    """The numeric flags ``train`` and ``table`` share."""
    require_range("--eval-episodes", args.eval_episodes, 1, MAX_EPISODES)
    require_range("--checkpoint-every", args.checkpoint_every, 0)
    if args.time_limit is not None:
        require_range("--time-limit", args.time_limit, 0, low_open=True)


def _memory_check(args: argparse.Namespace) -> bool:
    """The driver's ``memory_check``: off with ``--skip-memory-check`` (the driver also reads
    ``LSTS_SKIP_MEMORY_CHECK``, :func:`lsts_jax.memory.skip_requested`)."""
    return not args.skip_memory_check


def _retired(parser: argparse.ArgumentParser, flags: dict[str, str]) -> None:
    """Hidden flags that only say what to write instead (``_check_retired``)."""
    for flag in flags:
        parser.add_argument(flag, dest="retired_" + flag.strip("-").replace("-", "_"), default=None,
                            help=argparse.SUPPRESS)


def _check_retired(args: argparse.Namespace, flags: dict[str, str]) -> None:
    for flag, instead in flags.items():
        value = getattr(args, "retired_" + flag.strip("-").replace("-", "_"), None)
        if value is not None:
            raise CLIError(f"{flag} is a config field now: write {instead.format(value)}")


def _add_compile_flags(p: argparse.ArgumentParser, unit: str) -> None:
    """The flags of ``train`` and ``table`` about what happens before compiling (``unit``: run or row)."""
    p.add_argument("--skip-memory-check", action="store_true",
                   help=f"do not refuse a {unit} whose estimated state exceeds the device's free memory (checked "
                        "before compiling; LSTS_SKIP_MEMORY_CHECK=1 does the same)")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not use the persistent compilation cache (default: on, in ~/.cache/lsts-jax/xla; "
                        "LSTS_COMPILATION_CACHE=0 turns it off, =DIR moves it)")


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``lsts`` and its subcommands."""
    p = _Parser(prog="lsts", description="LSTS curriculum RL in pure JAX")
    p.add_argument("--debug", action="store_true",
                   help="show the traceback of an error instead of its one-line message")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train LSTS / LSTS^ct (or any registered algorithm) on an environment")
    t.add_argument("--env", default="doorkey", metavar="ENV",
                   help="one of " + ", ".join(ENV_NAMES) + ", or module:attr (your own labelled env, a factory "
                        "or class of it: envs_jax.labelled)")
    t.add_argument("--algo", default="lsts", choices=ALGO_NAMES,
                   help="one of " + ", ".join(ALGO_NAMES) + " (on panda_push2: lsts, dirl, dirl_c with DDPG + HER)")
    t.add_argument("--seeds", default="2", help="count (4), list (3,7,9) or range (10:20); vmapped in one run")
    t.add_argument("--spec", default=None, help="override the env's default specification")
    t.add_argument("--preset", default="quick", choices=PRESET_NAMES)
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="config override, e.g. ppo.lr=3e-4, budget=3e6, task.start=reset (lsts config show "
                        "lists every key)")
    t.add_argument("--env-set", action="append", metavar="KEY=VALUE",
                   help="environment constructor option, e.g. n_substeps=5 (panda: 8 ms physics steps, not 2 ms); "
                        "it overrides the preset's (reference: obs_mode=minigrid, key_colours=same)")
    t.add_argument("--eval-episodes", type=int, default=100)
    t.add_argument("--out", default="runs/latest",
                   help="the run directory: created and locked before compiling; refused if it holds anything, "
                        "unless --resume or --overwrite")
    t.add_argument("--resume", action="store_true",
                   help="continue from the latest intact checkpoint in --out (refused if there is none)")
    t.add_argument("--overwrite", action="store_true",
                   help="replace the run in a non-empty --out (kept in --out/.replaced/ until the new summary "
                        "is written)")
    t.add_argument("--devices", default="1",
                   help="'all' or N: shard the seeds over N devices (jax.sharding). Initial states are identical "
                        "to one device's and agree to float rounding for about one chunk; then each seed "
                        "continues as another sample of the same distribution (per-seed results differ from "
                        "one device's; only their distribution is the same). The same seeds on the same N "
                        "repeat bit for bit. With several processes, N counts every process's devices")
    t.add_argument("--env-shards", type=int, default=1,
                   help="split each seed's env batch over K of the --devices (devices = seed shards x K)")
    t.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="join a multi-process run (jax.distributed) whose process 0 listens there; "
                        "needs --num-processes and --process-id; only process 0 writes --out")
    t.add_argument("--num-processes", type=int, default=None)
    t.add_argument("--process-id", type=int, default=None)
    t.add_argument("--distributed", choices=("off", "auto"), default="off",
                   help="auto: jax.distributed.initialize() with no arguments, reading the cluster from "
                        "SLURM / Open MPI / cloud-TPU environment variables")
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--no-checkpoint", action="store_true", help="write summary/curves but no orbax checkpoints")
    t.add_argument("--checkpoint-every", type=float, default=0.0, metavar="SECONDS",
                   help="seconds of running between checkpoints (default 0: after every chunk); the last chunk "
                        "and a run stopped by --time-limit or SIGTERM are always saved")
    t.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="start no new chunk after this many seconds of running (counted after compiling; at "
                        "least one chunk runs and is saved): the run saves, evaluates, writes its "
                        "summary (finished: false) and exits 3; --resume continues it. SIGTERM does the same")
    _add_compile_flags(t, "run")
    t.add_argument("--logger", default="csv", choices=("csv", "tensorboard", "none"),
                   help="learner metrics per chunk (losses, entropy, KL): --out/metrics.csv; tensorboard: also "
                        "event files under --out/tb (needs tensorboardX: pip install 'lsts-jax[tensorboard]')")
    _retired(t, RETIRED_TRAIN_FLAGS)

    tb = sub.add_parser("table", help="algorithms x seeds: the paper's comparison table, t-test, curves")
    tb.add_argument("--env", default="doorkey", choices=ENV_NAMES, help="one of " + ", ".join(ENV_NAMES))
    tb.add_argument("--algos", default=",".join(ALGO_NAMES), help="comma-separated subset of " + ",".join(ALGO_NAMES))
    tb.add_argument("--seeds", default=None, help="count, list or range (default: 2 quick, 10 otherwise)")
    tb.add_argument("--quick", action="store_true",
                    help="CPU-sized: small MLP, budget 4e5 and DiRL's K 4e4 (else budget 5e7, K 2e6)")
    tb.add_argument("--preset", default=None, choices=PRESET_NAMES,
                    help="network/PPO preset of every algorithm (default: quick with --quick, else paper)")
    tb.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="config override of every algorithm that has the field, e.g. budget=3e6, "
                         "ppo.ent_coef=0.001, train_until=1e7 (evaluate every algorithm at 1e7 interactions), "
                         "edge_interactions=2e6 (DiRL's K); a key starting with an algorithm's name sets only "
                         "that one's config, e.g. gsrs.shaping_terminal=zero, dirl.ppo.num_envs=256, qrm.lr=1e-4")
    tb.add_argument("--env-set", action="append", metavar="KEY=VALUE",
                    help="environment constructor option of every row, e.g. obs_mode=minigrid; it overrides the "
                         "preset's (reference: obs_mode=minigrid, key_colours=same); recorded in results.json")
    tb.add_argument("--eval-episodes", type=int, default=100)
    tb.add_argument("--out", default="runs/table")
    tb.add_argument("--no-progress", action="store_true")
    tb.add_argument("--compact-seeds", default="auto", choices=("auto", "on", "off"),
                    help="once half the seeds have stopped, step only the running ones (one recompile per "
                         "halving; auto: on CPU backends only); seeds stay independent, float round-off may differ")
    tb.add_argument("--resume", action="store_true",
                    help="reuse the rows already in --out/results.json (same env and seeds) whose config the "
                         "current settings rebuild; run the missing and changed ones, continuing an interrupted "
                         "row from its checkpoint in --out/checkpoints")
    tb.add_argument("--checkpoint-every", type=float, default=300.0, metavar="SECONDS",
                    help="save the running row's state every SECONDS (0: never); a row stopped by SIGTERM or "
                         "--time-limit saves it too, and --resume continues it")
    tb.add_argument("--checkpoint-dir", default=None, metavar="DIR",
                    help="where the running row keeps its checkpoints (default: --out/checkpoints)")
    tb.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                    help="stop between two chunks once SECONDS have passed since the command started (compiles "
                         "included), saving the running row (every running row with --rows-at-once; exit 3). "
                         "A row stops at the end of the chunk that is running then and saves its checkpoint "
                         "after it, so under a job's hard limit leave a chunk's time plus the save free")
    tb.add_argument("--overwrite", action="store_true",
                    help="replace the table in a non-empty --out (kept in --out/.replaced/ until the new "
                         "results.json is written)")
    tb.add_argument("--serial-compile", action="store_true",
                    help="compile each row when it starts (default: the next row compiles in a background thread "
                         "while the current one runs)")
    tb.add_argument("--rows-at-once", type=int, default=1, metavar="N",
                    help="run N rows at a time on the same devices, each in its own thread; each row's results are "
                         "those it gives alone; the rows share the devices' memory and time, and the host's "
                         "cores, so each runs slower than alone")
    tb.add_argument("--compile-processes", type=int, default=0, metavar="N",
                    help="with --rows-at-once, N worker processes compile the rows ahead into the persistent "
                         "caches, so the rows do not take turns tracing on one interpreter (default 0: each row "
                         "compiles in its own thread; on one GPU the rows then all start running at once and "
                         "the table was no faster, bench/RESULTS.md)")
    _add_compile_flags(tb, "row")
    _retired(tb, RETIRED_TABLE_FLAGS)

    cf = sub.add_parser("config", help="show a configuration: every key, its value and its meaning")
    cf_sub = cf.add_subparsers(dest="config_command", required=True)
    show = cf_sub.add_parser("show", help="every key of an algorithm's config with its value and meaning")
    show.add_argument("--env", default="doorkey", choices=ENV_NAMES)
    show.add_argument("--algo", default="lsts", choices=ALGO_NAMES)
    show.add_argument("--preset", default="quick", choices=PRESET_NAMES)
    show.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override, e.g. ppo.lr=3e-4")

    ev = sub.add_parser("eval", help="re-evaluate a saved run's learned policy chains (summary.json's success)")
    ev.add_argument("run", help="a run directory written by lsts train --out")
    ev.add_argument("--episodes", type=int, default=None,
                    help="evaluation episodes per seed (default: the summary's, which reproduces its numbers)")
    ev.add_argument("--edges", action="store_true",
                    help="also every edge's own episodes from S0 (roll-in, then its policy) with the final "
                         "policies, counted by outcome: success / broken (ended early by a constraint: lava, "
                         "another edge's proposition, the placed cube moved) / timeout / failed roll-in")

    r = sub.add_parser("render", help="one episode of a saved run's learned chain as a GIF or PNG strip")
    r.add_argument("run", help="a run directory written by lsts train --out")
    r.add_argument("--seed", type=int, default=None, help="which of the run's seeds (default: its first)")
    r.add_argument("--episode", type=int, default=0, metavar="K", help="episode K: its start state and noise")
    r.add_argument("--out", default=None,
                   help="a .gif or .png path (default: RUN/chain_seed<S>.gif, with --edge RUN/edge<E>_seed<S>.gif)")
    r.add_argument("--edge", type=int, default=None, metavar="E",
                   help="an episode of edge E as training runs it (roll-in to its source, then its policy), "
                        "e.g. to watch a sub-task that is still being learned; default: the learned chain")
    r.add_argument("--greedy", action="store_true",
                   help="the PPO policies' most likely actions (default: sampled, as summary.json's success_rate)")
    r.add_argument("--tile-size", type=int, default=16, help="gridworld pixels per cell")
    r.add_argument("--view", default="auto", choices=("auto", "mujoco", "sketch"),
                   help="Panda: mujoco's renderer (needs OpenGL, e.g. MUJOCO_GL=egl), a GL-free matplotlib sketch "
                        "(top and side view), or auto: mujoco where it works, else the sketch")
    r.add_argument("--fps", type=float, default=6.0)

    b = sub.add_parser("bench", add_help=False,
                       help="the benchmarks of a source checkout: lsts bench <name> [args] (= python -m bench.run)")
    b.add_argument("bench_args", nargs=argparse.REMAINDER,
                   help="NAME [ARGS]: lsts bench --help lists the names, lsts bench NAME --help its flags")
    return p


def env_options_of(args: argparse.Namespace, preset: str) -> dict[str, Any]:
    """The env constructor options of a command: the preset's (``config.preset_env_options``) under the
    user's ``--env-set``, typed and checked against the env's constructor (CLIError names the flag)."""
    from lsts_jax.config import parse_env_options, parse_set_args, preset_env_options

    try:
        raw = parse_set_args(args.env_set, flag="--env-set")
    except ValueError as e:
        raise CLIError(str(e)) from None
    try:
        return {**preset_env_options(preset, args.env), **parse_env_options(args.env, raw)}
    except ValueError as e:
        raise CLIError(f"--env-set: {e}") from None


def table_plan(args: argparse.Namespace) -> tuple[list[str], list[int], dict[str, Any], dict[str, Any]]:
    """The algorithms, seeds, per-algorithm configs and plan (preset, sizes, overrides, env options) that
    ``lsts table`` runs for ``args``, validated (every config is built now, so a bad key fails before any
    tracing)."""
    from lsts_jax.config import parse_set_args
    from lsts_jax.experiment import ALGOS, table_configs

    _check_retired(args, RETIRED_TABLE_FLAGS)
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    bad = [a for a in algos if a not in ALGOS]
    if bad or not algos:
        raise CLIError(f"--algos: unknown {', '.join(bad) or '(empty)'}; allowed: {', '.join(ALGOS)}")
    _check_run_flags(args)
    seeds = _parse_seeds(args.seeds or ("2" if args.quick else "10"))
    sizes = "quick" if args.quick else "paper"
    preset = args.preset or sizes
    try:
        overrides = parse_set_args(args.set)
        configs = table_configs(algos, args.env, preset, sizes, overrides)
    except ValueError as e:
        raise CLIError(f"--set: {e}") from None
    plan = {"preset": preset, "sizes": sizes, "overrides": overrides, "env_options": env_options_of(args, preset)}
    return algos, seeds, configs, plan


def cmd_table(args: argparse.Namespace) -> int:
    """``lsts table``: run the comparison table; returns the exit status."""
    from envs_jax.registry import make
    from lsts_jax.experiment import format_ttests, run_table
    from lsts_jax.spec import parse_spec

    algos, seeds, configs, plan = table_plan(args)
    deadline = None if args.time_limit is None else time.time() + args.time_limit
    env_options = plan.pop("env_options")  # results.json's own field (run_table's env_options)
    try:
        env, env_params = make(args.env, **env_options)
    except ValueError as e:
        raise CLIError(f"--env-set: {e}") from None
    spec = parse_spec(env.default_spec)
    try:
        summary = run_table(env, env_params, args.env, spec, configs, seeds, out=args.out,
                            eval_episodes=args.eval_episodes, progress=not args.no_progress, resume=args.resume,
                            compact_seeds=args.compact_seeds, checkpoint_every=args.checkpoint_every,
                            deadline=deadline, checkpoint_root=args.checkpoint_dir, plan=plan,
                            overwrite=args.overwrite, memory_check=_memory_check(args), env_options=env_options,
                            background_compile=not args.serial_compile, rows_at_once=args.rows_at_once,
                            compile_processes=args.compile_processes)
    except ValueError as e:
        raise CLIError(str(e)) from None
    budget = max(c.budget for c in configs.values())
    print(f"{args.env}: {spec.text}  seeds {seeds}  budget {budget:.3g}  ({summary['device']}, "
          f"wall {summary['wall_seconds']:.0f}s)")
    print(summary["table_markdown"])
    print(format_ttests(summary))
    if summary["paper_rows"]:
        print("paper columns: the paper's Table 1 (10 seeds, 5e7 budget)")
    else:
        print("no paper columns: the paper's Table 1 is the Door-Key gridworld's")
    print(f"wrote {os.path.join(args.out, 'results.json')}, table.md, curves.png")
    if summary["interrupted"]:
        for stopped in summary["interrupted_rows"]:
            print_incomplete(stopped)
        return 3
    return 0


#: how the INCOMPLETE lines name the DDPG + HER outcome counts (``lsts_her.OUTCOMES``)
OUTCOME_WORDS = {"success": "success", "broken": "broken", "timeout": "time-out", "rollin_failed": "failed roll-in"}


def print_incomplete(stopped: dict) -> None:
    """The INCOMPLETE lines of a table whose row stopped (results.json's ``interrupted``): where its state is,
    and where each edge stood (with DDPG + HER edges, how its teacher episodes ended so far)."""
    where = (f"its state is in {stopped['checkpoint']}; the same command with --resume continues it"
             if stopped["checkpoint"] else
             "it kept no checkpoint (--checkpoint-every 0); the same command with --resume keeps the finished "
             "rows and runs this one again")
    print(f"INCOMPLETE: {stopped['algo']} stopped at {stopped['interactions_mean']:,.0f} interactions per seed; "
          f"{where}")
    for e in stopped.get("edges") or []:
        ended = ("; its teacher episodes so far: " + ", ".join(f"{v} {OUTCOME_WORDS.get(k, k)}"
                                                             for k, v in e["outcomes"].items())
                 if "outcomes" in e else "")
        print(f"  {e['edge']}: success {e['success_mean']:.2f}, learned on {e['learned_seeds']} seed(s), "
              f"discarded on {e['discarded_seeds']}{ended}")


def _join_processes(args: argparse.Namespace) -> None:
    """``--coordinator`` / ``--distributed auto``: join the multi-process run before JAX starts."""
    from lsts_jax import distributed

    try:
        distributed.initialize(args.coordinator, args.num_processes, args.process_id, args.distributed)
    except ValueError as e:
        raise CLIError(f"--coordinator / --distributed: {e}") from None


def cmd_train(args: argparse.Namespace) -> int:
    """``lsts train``: validate the arguments, train, print the final table; returns the exit status."""
    from envs_jax.registry import entry, import_attr, resolve
    from lsts_jax.algorithms import make_algo
    from lsts_jax.config import load_config, parse_set_args
    from lsts_jax.driver import TrainingError, train
    from lsts_jax.spec import SpecError, parse_spec

    _check_retired(args, RETIRED_TRAIN_FLAGS)
    seeds = _parse_seeds(args.seeds)
    _join_processes(args)
    _check_run_flags(args)
    _check_devices(args.devices)
    if args.resume and args.overwrite:
        raise CLIError("--resume and --overwrite exclude each other: resume continues a run, overwrite replaces it")
    try:
        config = load_config(args.algo, args.env, args.preset, parse_set_args(args.set))
    except ValueError as e:
        raise CLIError(str(e)) from None
    try:
        import_attr(args.env) if ":" in args.env else entry(args.env)
    except ValueError as e:
        raise CLIError(f"--env: {e}") from None
    env_options = env_options_of(args, args.preset)
    try:
        env, env_params = resolve(args.env, **env_options)
    except ValueError as e:
        raise CLIError(f"--env-set: {e}") from None
    text = args.spec if args.spec is not None else env.default_spec
    try:
        spec = parse_spec(text)
        spec.validate(env.propositions)
    except SpecError as e:
        raise CLIError(f"--spec {text!r}: {e}") from None
    try:
        algo = make_algo(args.algo, config, env, env_params, spec)
        summary = train(
            algo, seeds, args.out, env_name=args.env, env_options=env_options, resume=args.resume,
            eval_episodes=args.eval_episodes, progress=not args.no_progress, devices=args.devices,
            checkpoint=not args.no_checkpoint, checkpoint_every=args.checkpoint_every, time_limit=args.time_limit,
            overwrite=args.overwrite, memory_check=_memory_check(args), logger=args.logger, env_shards=args.env_shards,
        )
    except (TrainingError, ValueError) as e:
        raise CLIError(str(e)) from None
    from lsts_jax.distributed import is_writer

    if not is_writer():  # another process of a multi-process run: process 0 reports and writes
        return 0 if summary["finished"] else 3
    _print_final_table(summary)
    written = [f for f in ("curves.csv", "curves.png", "policies.msgpack") if os.path.exists(os.path.join(args.out, f))]
    playable = " (lsts eval / lsts render " + args.out + ")" if "policies.msgpack" in written else ""
    print(f"wrote {', '.join([os.path.join(args.out, 'summary.json'), *written])}{playable}")
    if not summary["finished"]:
        mean = sum(s["interactions"] for s in summary["seeds"]) / len(summary["seeds"])
        where = ("the same command with --resume continues it" if not args.no_checkpoint and summary["chunks"]
                 else "it kept no checkpoint" + (" (--no-checkpoint)" if args.no_checkpoint else ""))
        print(f"INCOMPLETE: stopped after {summary['chunks']} chunks at {mean:,.0f} interactions per seed; {where}")
        return 3
    return 0


def _print_final_table(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{summary['algo']} on {summary['env']}  ({summary['spec']})")
    for col in ("seed", "converged", "interactions", "roll-in", "success", "greedy", "path", "learned",
                "discarded"):
        t.add_column(col, justify="right")
    for s in summary["seeds"]:  # a baseline's seeds have no roll-ins, path or edge statuses: "-"
        t.add_row(
            str(s["seed"]), "yes" if s["converged"] else "no", f"{s['interactions']:,}",
            f"{s['rollin_interactions']:,}" if "rollin_interactions" in s else "-", f"{s['success_rate']:.2f}",
            f"{s['success_rate_greedy']:.2f}", " -> ".join(s.get("path", [])) or "-",
            str(s.get("learned_edges", "-")), str(s.get("discarded_edges", "-")),
        )
    # Piped or logged output has no terminal width; rich would then squeeze the table into 80 columns and
    # cut every header ("conve…"), so off a terminal the table gets the width it needs.
    Console(width=None if sys.stdout.isatty() else 200).print(t)
    a = summary["aggregate"]
    print(
        f"converged {a['converged_fraction'] * 100:.0f}%  interactions {a['interactions_mean']:,.0f} "
        f"+- {a['interactions_std']:,.0f}  success {a['success_mean']:.3f} +- {a['success_std']:.3f} "
        f"(greedy {a['success_greedy_mean']:.3f})  "
        f"compile {summary['compile_seconds']:.1f}s  wall {summary['wall_seconds']:.1f}s  ({summary['device']})"
    )
    for s in summary["seeds"]:  # DDPG + HER edges: why the test's episodes of each edge ended as they did
        if "edge_outcomes" in s:
            cells = [f"{label} {'/'.join(str(v) for v in o.values())}"
                     for label, o in zip(summary["edges"], s["edge_outcomes"], strict=True)]
            print(f"seed {s['seed']} outcomes (success/broken/timeout/failed roll-in): {', '.join(cells)}")
    if summary.get("calls", 1) > 1:  # continued with --resume: the whole run's time as well
        print(
            f"over {summary['calls']} calls: run {summary['run_seconds_total']:.1f}s  "
            f"compile {summary['compile_seconds_total']:.1f}s  wall {summary['wall_seconds_total']:.1f}s"
        )


def _load(directory: str):
    from lsts_jax.playback import RunLoadError, load_run

    try:
        return load_run(directory)
    except RunLoadError as e:
        raise CLIError(str(e)) from None


def cmd_eval(args: argparse.Namespace) -> int:
    """``lsts eval RUN``: rerun the final evaluation of every seed and set it beside summary.json's."""
    if args.episodes is not None:
        require_range("--episodes", args.episodes, 1, MAX_EPISODES)
    saved = _load(args.run)
    t0 = time.time()
    main_ev, greedy_ev = saved.evaluate(args.episodes)
    same = args.episodes is None or args.episodes == saved.summary["seeds"][0]["eval_episodes"]
    print(f"{saved.summary['algo']} on {saved.summary['env']} ({saved.summary['spec']}), policies from "
          f"{saved.source}; {int(main_ev.episodes[0])} episodes per seed, {time.time() - t0:.1f}s")
    print(f"{'seed':>6} {'converged':>9} {'success':>8} {'summary':>8} {'greedy':>7} {'summary':>8}")
    mismatch = 0
    for i, s in enumerate(saved.summary["seeds"]):
        a, g = float(main_ev.success_rate[i]), float(greedy_ev.success_rate[i])
        mismatch += same and (abs(a - s["success_rate"]) > 1e-6 or abs(g - s["success_rate_greedy"]) > 1e-6)
        print(f"{s['seed']:>6} {'yes' if s['converged'] else 'no':>9} {a:>8.3f} {s['success_rate']:>8.3f} "
              f"{g:>7.3f} {s['success_rate_greedy']:>8.3f}")
    if same:
        print("the same episodes as summary.json: "
              + ("every rate reproduced" if not mismatch else
                 f"{mismatch} seed(s) differ (another device or jax version changes the float round-off)"))
    if args.edges:
        from lsts_jax.results import edge_label

        n = int(main_ev.episodes[0])
        print(f"each edge's own episodes ({n} per edge, final policies): success / broken / timeout / "
              "failed roll-in")
        for seed in saved.seeds:
            counts = saved.edge_outcomes(seed, n)
            cells = [f"{edge_label(saved.spec, e)} " + ("no route" if c is None else "/".join(map(str, c.values())))
                     for e, c in enumerate(counts)]
            print(f"seed {seed}: {', '.join(cells)}")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    """``lsts render RUN``: play one episode of a seed's learned chain from S0 and save its frames."""
    import jax

    from envs_jax.gridworld.render import save_trajectory
    from lsts_jax.playback import RunLoadError, path_text

    out = args.out
    if out is not None and not out.lower().endswith((".gif", ".png")):
        raise CLIError(f"--out must end in .gif or .png, got {out!r}")
    require_range("--tile-size", args.tile_size, 1, 256)
    require_range("--fps", args.fps, 0, 1000, low_open=True)
    require_range("--episode", args.episode, 0, MAX_SEED)
    if args.seed is not None:
        require_range("--seed", args.seed, 0, MAX_SEED)
    if args.edge is not None:
        require_range("--edge", args.edge, 0)
    saved = _load(args.run)
    seed = saved.seeds[0] if args.seed is None else args.seed
    try:
        saved.index(seed)
        key = jax.random.fold_in(jax.random.PRNGKey(20_000 + seed), args.episode)
        ep = saved.episode(seed, key, greedy=args.greedy, edge=args.edge)
        frames, view = saved.frames(ep, tile_size=args.tile_size, view=args.view)
    except RunLoadError as e:
        raise CLIError(str(e)) from None
    name = f"chain_seed{seed}" if args.edge is None else f"edge{args.edge}_seed{seed}"
    out = out or os.path.join(args.run, f"{name}.gif")
    save_trajectory(frames, out, fps=args.fps)
    if args.edge is None:
        what = "the spec holds" if ep.accepted else "the spec does not hold"
        if not ep.learned:
            what += (" (this seed learned no chain: nothing to play)" if saved.her else
                     " (this seed learned no chain: the policy of edge 0 acts)")
    else:
        from lsts_jax.results import edge_label

        what = f"edge {args.edge} ({edge_label(saved.spec, args.edge)}): {ep.outcome}"
    print(f"seed {seed}, episode {args.episode}: {len(ep.states) - 1} steps, {path_text(ep.nodes)}, "
          f"{what}; wrote {out} ({len(frames)} frames, {view} view)")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """``lsts bench NAME [ARGS]``: ``python -m bench.run NAME [ARGS]`` of the source checkout."""
    import importlib

    roots = [os.getcwd(), os.path.dirname(os.path.dirname(os.path.abspath(__file__)))]
    root = next((r for r in roots if os.path.exists(os.path.join(r, "bench", "run.py"))), None)
    if root is None:
        raise CLIError("the benchmarks live in the source checkout's bench/ folder, which is not here: run "
                       "lsts bench from the repository root (or install the project with pip install -e)")
    if root not in sys.path:
        sys.path.insert(0, root)
    bench_run = importlib.import_module("bench.run")
    argv = list(args.bench_args)
    if argv and argv[0] not in (*bench_run.MODULES, "all", "-h", "--help"):
        raise CLIError(f"unknown benchmark {argv[0]!r}; one of {', '.join(bench_run.MODULES)}, all")
    bench_run.main(argv)
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    """``lsts config show``: every key of the config ``lsts train`` would run, its value and its meaning."""
    from lsts_jax.config import describe, format_value, load_config, parse_set_args

    try:
        config = load_config(args.algo, args.env, args.preset, parse_set_args(args.set))
    except ValueError as e:
        raise CLIError(str(e)) from None
    rows = [(k, format_value(v), doc) for k, v, doc in describe(config)]
    wk, wv = max(len(r[0]) for r in rows), max(len(r[1]) for r in rows)
    print(f"# {type(config).__name__}: --algo {args.algo} --env {args.env} --preset {args.preset}")
    for k, v, doc in rows:
        print(f"{k:<{wk}}  {v:<{wv}}  # {doc}")
    return 0


COMMANDS = {"train": cmd_train, "table": cmd_table, "eval": cmd_eval, "render": cmd_render, "config": cmd_config,
            "bench": cmd_bench}


#: (module, class name) of the exceptions a user can cause beyond CLIError: one line, exit status 2. Looked
#: up in ``sys.modules`` only (a module not imported yet raised none), so ``lsts --help`` imports no JAX.
USER_ERRORS = (("lsts_jax.rundir", "RunDirError"), ("lsts_jax.checkpoint", "CheckpointError"),
               ("lsts_jax.memory", "MemoryEstimateError"), ("lsts_jax.spec", "SpecError"),
               ("lsts_jax.playback", "RunLoadError"), ("lsts_jax.driver", "TrainingError"))


def user_error_message(e: BaseException) -> str | None:
    """The one-line message of an error the user caused (see :data:`USER_ERRORS`, OSError), else None."""
    if isinstance(e, OSError):  # unwritable paths, a full disk, a missing file
        where = f" ({e.filename})" if e.filename else ""
        return f"{e.strerror or e}{where}"
    classes = [getattr(sys.modules[m], c) for m, c in USER_ERRORS if m in sys.modules]
    if isinstance(e, (CLIError, *classes)):
        return str(e)
    return None


#: The commands that compile programs a later identical command would compile again (``lsts_jax.compile_cache``).
CACHED_COMMANDS = ("train", "table", "eval", "render")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lsts`` console script; returns the exit status (2 on a user error).

    A user error ends with one line on stderr (:func:`user_error_message`); ``--debug`` (before the command)
    raises it with its traceback instead. Other exceptions are bugs and keep their traceback.
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = argv[:1] == ["--debug"]
    if argv[debug:debug + 1] == ["bench"]:  # everything after ``bench`` (``--help`` included) is the benchmark's
        args = argparse.Namespace(command="bench", bench_args=argv[debug + 1:], debug=debug)
    else:
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:  # a bad flag (one line, _Parser.error) or --help: the status, not the exception
            return e.code if isinstance(e.code, int) else 2
    try:
        if args.command in CACHED_COMMANDS:  # bench measures cold compiles: no cache there
            from lsts_jax import compile_cache

            compile_cache.enable(not getattr(args, "no_compile_cache", False))
            try:
                compile_cache.compiler_options()  # LSTS_CPU_OPT_LEVEL: refused before anything runs
            except ValueError as e:
                raise CLIError(str(e)) from None
        if args.command in COMMANDS:
            return COMMANDS[args.command](args)
    except Exception as e:
        message = user_error_message(e)
        if message is None or args.debug:
            raise
        print(f"lsts {args.command}: error: {' '.join(message.split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    parser.error(f"unknown command {args.command!r}")
    return 2


def entry() -> None:
    """The ``lsts`` console script: :func:`main`'s status as the process's exit status.

    A command that stops early (a user error, ``--time-limit``, SIGTERM) may leave a background compile
    running (the next table row's, the evaluation's); finalising Python under it makes XLA abort the
    process (status 134, "terminate called ..."). Then the process flushes its output and ends at once.
    """
    def background_running() -> bool:
        driver = sys.modules.get("lsts_jax.driver")  # imported by every command that starts one
        return driver is not None and driver.Background.running()

    try:
        code = main()
    except BaseException:  # a bug's traceback (or Ctrl-C) is printed before the process ends at once
        if not background_running():
            raise
        import traceback

        traceback.print_exc()
        code = 1
    if background_running():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    else:
        sys.exit(code)


if __name__ == "__main__":
    entry()
