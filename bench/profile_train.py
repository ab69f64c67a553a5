"""Where does a training call spend its device time? Ours vs the single-task anchor under the JAX profiler.

Builds the two programs of ``bench.train_throughput`` (the real LSTS chunk and the PureJaxRL-style anchor,
same envs, network and update schedule), runs one warm-up call of each, then traces ``--calls`` calls with
``jax.profiler`` and reads the Perfetto trace it writes: per program the wall time of a call, the device
time of its kernels (by trace line), how many kernels one call launches, and the kernels that take the
most time. On a GPU, wall minus kernel time is the time the device waits for launches; a program made of
many small kernels is launch-bound however few FLOPs it does.

    python -m bench.run profile --nets mlp --num-envs 4096 --seeds 4 --json $OUT/profile.json   # GPU
    python -m bench.run profile --ci                                                             # CPU smoke
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from bench._common import Report, csv_ints, csv_strs, print_table  # noqa: E402
from bench.train_throughput import ABLATIONS, prepare  # noqa: E402
from lsts_jax.config import parse_set_args  # noqa: E402


def read_trace(log_dir: str) -> list[dict[str, Any]]:
    """The events of the newest ``perfetto_trace.json.gz`` under ``log_dir``, each with its process and
    thread names (``proc``, ``thread``) resolved from the trace's metadata events."""
    paths = sorted(glob.glob(os.path.join(log_dir, "**", "perfetto_trace.json.gz"), recursive=True),
                   key=os.path.getmtime)
    if not paths:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {log_dir} (is the profiler available?)")
    with gzip.open(paths[-1], "rt") as f:
        data = json.load(f)
    events = data["traceEvents"] if isinstance(data, dict) else data
    procs, threads = {}, {}
    for e in events:
        if e.get("ph") == "M" and e.get("name") == "process_name":
            procs[e["pid"]] = e.get("args", {}).get("name", str(e["pid"]))
        elif e.get("ph") == "M" and e.get("name") == "thread_name":
            threads[(e["pid"], e.get("tid"))] = e.get("args", {}).get("name", str(e.get("tid")))
    out = []
    for e in events:
        if e.get("ph") == "X" and "dur" in e:
            out.append({"name": e.get("name", "?"), "dur_us": float(e["dur"]), "ts": float(e.get("ts", 0.0)),
                        "proc": procs.get(e.get("pid"), str(e.get("pid"))),
                        "thread": threads.get((e.get("pid"), e.get("tid")), str(e.get("tid")))})
    return out


#: HLO instructions that launch nothing (no kernel on a GPU, no thunk on a CPU)
_FREE_OPS = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}
_HLO_INSTR = re.compile(r"\s*(?:ROOT )?%\S+ = .*? ([a-z][a-z\-]*)\((.*)")


def executed_ops(hlo: str) -> dict[str, Any]:
    """XLA ops one call of a compiled program executes, read from its optimised HLO text (``compiled.as_text()``).

    Every instruction that launches work counts 1 (a fusion is one kernel on a GPU, one thunk on a CPU); a
    ``while`` counts its body and condition once per iteration where XLA knows the trip count (once where
    it does not: the chunk's outer loop, so the total is per outer iteration); a ``conditional`` counts its
    larger branch. Why: at small batches both learners are bound by a fixed cost per executed op, so the
    ratio of the counts predicts the ratio of the speeds without the timing noise of a shared CPU. Returns
    the total and the loops (trip count, ops per iteration, ops in all, and ``writes_per_iteration``: the
    body's own ops that write a dynamic-update-slice, mostly a scan's stacked outputs), largest first.
    """
    comps: dict[str, str] = {}
    entry = None
    for block in re.split(r"\n(?=%|ENTRY )", hlo):
        m = re.match(r"(ENTRY )?(%[^\s(]+)", block.split("\n", 1)[0])
        if m:
            comps[m.group(2)] = block
            entry = m.group(2) if m.group(1) else entry
    loops: dict[str, tuple[int, float, int]] = {}
    memo: dict[str, float] = {}

    def writes(name: str) -> int:
        return sum(1 for line in comps[name].split("\n")[1:]
                   if (m := _HLO_INSTR.match(line)) and m.group(1) not in _FREE_OPS
                   and re.search(r"dynamic[-_]update[-_]slice", line.split("=", 1)[0] + " " + m.group(1)))

    def count(name: str) -> float:
        if name in memo:
            return memo[name]
        total = 0.0
        for line in comps[name].split("\n")[1:]:
            m = _HLO_INSTR.match(line)
            if not m or m.group(1) in _FREE_OPS:
                continue
            op, rest = m.groups()
            if op == "while":
                body = re.search(r"body=(%[^\s,]+)", rest).group(1)
                cond = re.search(r"condition=(%[^\s,]+)", rest).group(1)
                trip = re.search(r'known_trip_count":\{"n":"(\d+)"', rest)
                n = int(trip.group(1)) if trip else 1
                per = count(body) + count(cond)
                loops[body] = (n, per, writes(body))
                total += 1 + n * per
            elif op == "conditional":
                branches = re.search(r"branch_computations=\{(.*?)\}", rest)
                names = (re.findall(r"%[^\s,}]+", branches.group(1)) if branches else
                         [re.search(r"(?:true|false)_computation=(%[^\s,]+)", x).group(1)
                          for x in re.findall(r"(?:true|false)_computation=%[^\s,]+", rest)])
                total += 1 + max((count(b) for b in names), default=0.0)
            elif op == "call":
                total += count(re.search(r"to_apply=(%[^\s,]+)", rest).group(1))
            else:
                total += 1
        memo[name] = total
        return total

    if entry is None:
        raise ValueError("no ENTRY computation in this HLO text")
    total = count(entry)
    ranked = sorted(loops.values(), key=lambda v: -v[0] * v[1])
    return {"ops_per_call": total,
            "loops": [{"trip_count": n, "ops_per_iteration": per, "ops": n * per, "writes_per_iteration": w}
                      for n, per, w in ranked]}


def is_device(proc: str) -> bool:
    """A trace process of an accelerator (``/device:GPU:0``, TPU), not the host."""
    return bool(re.search(r"/device:(GPU|TPU)", proc)) or "GPU" in proc


KERNEL_LINE = re.compile(r"stream", re.IGNORECASE)  # the GPU lines holding the launched kernels
HOST_OP_LINE = re.compile(r"XLAEigen|XLA Ops", re.IGNORECASE)  # XLA:CPU's lines of executed ops


def summarise(events: list[dict[str, Any]], calls: int, top: int) -> dict[str, Any]:
    """Per trace line of the device (or of the host where there is no device): events and busy time per
    call; the kernels (the device's stream lines; on a CPU, XLA's op lines) per call, their busy time and
    the ``top`` kernels."""
    dev = [e for e in events if is_device(e["proc"])]
    pool = dev or events
    lines = collections.defaultdict(lambda: [0, 0.0])
    for e in pool:
        k = f"{e['proc']} | {e['thread']}"
        lines[k][0] += 1
        lines[k][1] += e["dur_us"]
    kernels = ([e for e in dev if KERNEL_LINE.search(e["thread"])] if dev
               else [e for e in events if HOST_OP_LINE.search(e["thread"])])
    by_name = collections.defaultdict(lambda: [0, 0.0])
    for e in kernels:
        by_name[e["name"]][0] += 1
        by_name[e["name"]][1] += e["dur_us"]
    ranked = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]
    return {
        "lines": {k: {"events_per_call": n / calls, "busy_ms_per_call": t / calls / 1e3}
                  for k, (n, t) in sorted(lines.items(), key=lambda kv: -kv[1][1])[:12]},
        "kernels_per_call": len(kernels) / calls,
        "kernel_ms_per_call": sum(e["dur_us"] for e in kernels) / calls / 1e3,
        "top_kernels": [{"name": n[:120], "count_per_call": c / calls, "ms_per_call": t / calls / 1e3}
                        for n, (c, t) in ranked],
    }


def trace_calls(step: Callable[[Any], Any], state: Any, calls: int,
                log_dir: str) -> tuple[Any, float, list[dict[str, Any]]]:
    """``calls`` calls of ``state = step(state)``, each waited for, under ``jax.profiler``; returns the last
    state, the wall seconds per call and the trace's events (:func:`read_trace`). Warm the program up first."""
    jax.profiler.start_trace(log_dir, create_perfetto_trace=True)
    t = time.perf_counter()
    for _ in range(calls):
        state = jax.block_until_ready(step(state))
    wall = (time.perf_counter() - t) / calls
    jax.profiler.stop_trace()
    return state, wall, read_trace(log_dir)


def profile(p: dict[str, Any], calls: int, top: int, log_dir: str) -> dict[str, Any]:
    """Warm up the compiled program of ``prepare``, trace ``calls`` calls, summarise the trace."""
    state = jax.block_until_ready(p["init"](p["keys"]))
    state = jax.block_until_ready(p["step"](state))
    _, wall, events = trace_calls(p["step"], state, calls, log_dir)
    learner, net, num_envs, seeds, num_steps, iters, _ = p["args"]
    row = {"learner": learner, "net": net, "num_envs": num_envs, "seeds": seeds, "num_steps": num_steps,
           "iters_per_call": iters, "wall_ms_per_call": wall * 1e3, "compile_s": round(p["compile_s"], 2)}
    row |= summarise(events, calls, top)
    row["executed_ops"] = executed_ops(p["step"].as_text())
    row["kernel_share_of_wall"] = row["kernel_ms_per_call"] / row["wall_ms_per_call"] if wall else None
    env_steps = seeds * num_envs * num_steps * iters
    row["kernels_per_env_step"] = row["kernels_per_call"] / (num_steps * iters)
    row["steps_per_s"] = env_steps / wall
    return row


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nets", default="mlp")
    ap.add_argument("--num-envs", default="4096")
    ap.add_argument("--seeds", default="4")
    ap.add_argument("--num-steps", type=int, default=32)
    ap.add_argument("--iters", type=int, default=4)
    ap.add_argument("--calls", type=int, default=3, help="traced calls per program (after one warm-up)")
    ap.add_argument("--top", type=int, default=15, help="kernels listed per program")
    ap.add_argument("--learners", default="ours,anchor", help="ours, anchor and/or ours:<ablation>")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--trace-dir", default=None, help="keep the traces here (default: a temporary dir)")
    ap.add_argument("--ci", action="store_true", help="CPU smoke size")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.ci:
        a.nets, a.num_envs, a.seeds, a.iters, a.num_steps, a.calls = "mlp", "16", "1", 1, 8, 1
    learners = csv_strs(a.learners)
    bad = [x for x in learners if x.split(":")[0] not in ("ours", "anchor")
           or (":" in x and x.split(":", 1)[1] not in ABLATIONS)]
    if bad:
        ap.error(f"--learners: unknown {bad}; allowed ours, anchor, ours:<{'|'.join(ABLATIONS)}>")
    overrides = parse_set_args(a.set)
    report = Report("profile_train", a.json, vars(a))
    m = report.data["machine"]
    print(f"{m['device']} ({m['cpu']}, {m['cores']} cores), jax {m['jax']}, {m['date']}", flush=True)
    root = a.trace_dir or tempfile.mkdtemp(prefix="lsts-profile-")
    rows = []
    for net in csv_strs(a.nets):
        for n in csv_ints(a.num_envs):
            for seeds in csv_ints(a.seeds):
                for learner in learners:
                    over = overrides | (ABLATIONS[learner.split(":", 1)[1]] if ":" in learner else {})
                    p = prepare(learner, net, n, seeds, a.num_steps, a.iters, over)
                    r = profile(p, a.calls, a.top, os.path.join(root, f"{learner.replace(':', '_')}-{net}-{n}"))
                    p.clear()
                    rows.append(r)
                    report.add(r)
                    print(f"\n{learner} {net} {n} envs x {seeds} seeds: {r['wall_ms_per_call']:.1f} ms/call, "
                          f"kernels {r['kernels_per_call']:.0f}/call ({r['kernels_per_env_step']:.1f} per env "
                          f"step), kernel time {r['kernel_ms_per_call']:.1f} ms", flush=True)
                    for k in r["top_kernels"][:a.top]:
                        print(f"   {k['ms_per_call']:8.2f} ms {k['count_per_call']:8.0f}x  {k['name']}")
                    for line, v in r["lines"].items():
                        print(f"   line {line}: {v['events_per_call']:.0f} events, {v['busy_ms_per_call']:.1f} ms")
                    ops = r["executed_ops"]
                    print(f"   executed XLA ops per call (the chunk's outer loop once): {ops['ops_per_call']:.0f}; "
                          "loops: " + ", ".join(f"{x['trip_count']} x {x['ops_per_iteration']:.0f} "
                                                f"({x['writes_per_iteration']} buffer writes)"
                                                for x in ops["loops"][:4]))
    print()
    print_table(rows, [("learner", "learner"), ("net", "net"), ("num_envs", "num_envs"), ("seeds", "seeds"),
                       ("wall_ms_per_call", "wall ms/call"), ("kernel_ms_per_call", "kernel ms/call"),
                       ("kernels_per_call", "kernels/call"), ("kernels_per_env_step", "kernels/env step"),
                       ("kernel_share_of_wall", "kernel share")])
    report.finish()
    return rows


if __name__ == "__main__":
    main()
