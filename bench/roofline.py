"""The physical limit of the training step: FLOPs and bytes per env step against the device's measured rates.

For each learner of ``bench/train_throughput.py`` (``ours``: the LSTS edge-stacked PPO; ``anchor``: the
PureJaxRL-style PPO) and network, the training step is split into the pieces its iteration runs:

* ``act``: the policy forward + sampling for the B envs (``num_steps`` times per iteration),
* ``env``: one step of the B envs (ours: the edge-task env with its labels and resets; anchor: gymnax),
* ``minibatch``: one gradient step (loss, backward, Adam) on a minibatch of B*T/M samples
  (``update_epochs * num_minibatches`` times per iteration),
* ``value``: the bootstrap value forward (once per iteration).

Each piece is compiled on its own and XLA's ``cost_analysis()`` gives its FLOPs and bytes accessed (a loop
body is counted once by XLA's cost analysis, so the whole scanned program cannot be analysed directly).
Costs are taken at two batch sizes and fitted as a + b*B (parameter and optimizer traffic per minibatch step
does not scale with the batch), then

    per env step = (T * act(B) + T * env(B) + U * M * minibatch(B*T/M) + value(B)) / (B * T)

An analytic count of the matmul/conv FLOPs (2*in*out per Dense, 2*k*k*cin*cout*H*W per conv; backward =
weight gradient + input gradient, none for the layers that read the observation) is given beside it. The
device's limits are measured here: a large matmul (fp32 at the default precision, which the training step
uses, fp32 at 'highest', bf16) and the bandwidth of a large element-wise update (read + write). The
measured env steps/s (``--train-json`` from train_throughput, or measured here) then give the FLOP/s and
bytes/s reached and the fraction of the roofline bound min(peak / flops_per_step, bandwidth / bytes_per_step),
where flops_per_step is the larger of XLA's count and the analytic one (XLA:GPU does not count every cuBLAS
gemm call).

    python -m bench.run roofline                                     # CPU: measures a small train row too
    python -m bench.run roofline --train-json $OUT/train.json --json $OUT/roofline.json   # after train
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench import train_throughput as tt  # noqa: E402
from bench._common import Report, csv_ints, csv_strs, median, print_table, timed_runs  # noqa: E402
from lsts_jax.agents.ppo import PPOState, Transition  # noqa: E402
from lsts_jax.tasks import make_context  # noqa: E402


# ------------------------------------------------------------------------------ device limits
def matmul_rate(n: int, dtype: Any, precision: str | None, reps: int, runs: int) -> float:
    """FLOP/s of a chain of ``reps`` n x n matmuls inside one jit (median of ``runs``)."""
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    x = jax.random.normal(k1, (n, n), jnp.float32).astype(dtype)
    w = (jax.random.normal(k2, (n, n), jnp.float32) / np.sqrt(n)).astype(dtype)

    def f(x, w):
        return jax.lax.fori_loop(0, reps, lambda i, y: jnp.matmul(y, w, precision=precision).astype(dtype), x)

    g = jax.jit(f).lower(x, w).compile()
    jax.block_until_ready(g(x, w))
    t = median(timed_runs(lambda: jax.block_until_ready(g(x, w)), runs))
    return 2.0 * n**3 * reps / t


def bandwidth(n: int, reps: int, runs: int) -> float:
    """Bytes/s of ``reps`` passes of y = 0.999 y + 0.5 over n float32 (each pass reads and writes n*4 bytes)."""
    x = jnp.ones((n,), jnp.float32)
    g = jax.jit(lambda x: jax.lax.fori_loop(0, reps, lambda i, y: y * 0.999 + 0.5, x)).lower(x).compile()
    jax.block_until_ready(g(x))
    t = median(timed_runs(lambda: jax.block_until_ready(g(x)), runs))
    return 2.0 * 4 * n * reps / t


def device_limits(matmul_n: int, bw_n: int, reps: int, runs: int) -> dict[str, float]:
    out = {
        "matmul_n": matmul_n,
        "fp32_default_flops": matmul_rate(matmul_n, jnp.float32, None, reps, runs),
        "fp32_highest_flops": matmul_rate(matmul_n, jnp.float32, "highest", reps, runs),
        "bf16_flops": matmul_rate(matmul_n, jnp.bfloat16, None, reps, runs),
        "bandwidth_n": bw_n,
        "bandwidth_bytes_per_s": bandwidth(bw_n, reps, runs),
    }
    return out


# ------------------------------------------------------------------------------ costs of the pieces
def _cost(fn, *args) -> dict[str, float]:
    """flops / bytes accessed / transcendentals of jit(fn) at these (abstract) args, from XLA."""
    ca = jax.jit(fn).lower(*args).compile().cost_analysis()
    if isinstance(ca, list | tuple):
        ca = ca[0] if ca else {}
    ca = ca or {}
    return {"flops": float(ca.get("flops", float("nan"))),
            "bytes": float(ca.get("bytes accessed", float("nan"))),
            "transcendentals": float(ca.get("transcendentals", float("nan")))}


def _costs_parallel(jobs: dict[str, tuple]) -> dict[str, dict[str, float]]:
    """``_cost`` of every (fn, *args) job, compiled in parallel threads (XLA compiles release the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(len(jobs)) as pool:
        futures = {k: pool.submit(_cost, *job) for k, job in jobs.items()}
        return {k: f.result() for k, f in futures.items()}


def _sds(shape, dtype):
    return jax.ShapeDtypeStruct(tuple(shape), jnp.dtype(dtype))


def piece_costs(learner: str, net: str, B: int, T: int, overrides: dict[str, str]) -> tuple[dict, dict]:
    """Costs of act / env / minibatch / value at B envs (per seed), plus what the formula needs."""
    prog = tt.BUILDERS[learner](net, B, T, 1, overrides)
    ppo = prog.ppo
    b = B * T // ppo.num_minibatches
    key = _sds((2,), jnp.uint32)
    keys = _sds((B, 2), jnp.uint32)
    if learner == "ours":
        run, L = prog.run, prog.run.agent
        s = jax.eval_shape(run.init, jax.random.PRNGKey(0))
        obs, edge = s.envs.obs, s.envs.state.exec_edge
        E = run.num_edges
        focus = getattr(prog.config, "train_edges", "all") == "current"

        def env_fn(keys, s, action):
            ctx = make_context(s.teacher, run.arrays, s.cur_edge)
            return jax.vmap(run.task_env.step, in_axes=(0, 0, 0, None))(keys, s.envs.state, action, ctx)

        lstate = s.learner
        if focus:  # the update trains only the current edge: a 1-stack
            lstate = PPOState(params=jax.tree.map(lambda x: _sds((1,) + x.shape[1:], x.dtype), lstate.params),
                              opt_state=jax.tree.map(lambda x: _sds((1,) + x.shape[1:], x.dtype) if x.ndim else x,
                                                     lstate.opt_state),
                              updates=lstate.updates)
        mb = Transition(obs=_sds((b,) + obs.shape[1:], obs.dtype), edge=_sds((b,), jnp.int32),
                        learn=_sds((b,), bool), action=_sds((b,), jnp.int32), logp=_sds((b,), jnp.float32),
                        value=_sds((b,), jnp.float32), reward=_sds((b,), jnp.float32), done=_sds((b,), bool))
        fb = _sds((b,), jnp.float32)
        costs = _costs_parallel({
            "act": (L.act, s.learner.params, obs, edge, key),
            "env": (env_fn, keys, s, _sds((B,), jnp.int32)),
            "minibatch": (L._minibatch_step, (lstate, _sds((1 if focus else E,), bool)), (mb, fb, fb)),
            "value": (L.apply, s.learner.params, obs, edge),
        })
        params = s.learner.params
        one_net = jax.tree.map(lambda x: _sds(x.shape[1:], x.dtype), params)
        e_act, e_upd = E, (1 if focus else E)
    else:
        s = jax.eval_shape(prog._init, jax.random.PRNGKey(0))
        obs = s.obs
        tr = tt.AnchorTransition(done=_sds((b,), bool), action=_sds((b,), jnp.int32), value=_sds((b,), jnp.float32),
                                 reward=_sds((b,), jnp.float32), log_prob=_sds((b,), jnp.float32),
                                 obs=_sds((b,) + obs.shape[1:], obs.dtype))
        fb = _sds((b,), jnp.float32)
        costs = _costs_parallel({
            "act": (prog.act, s.params, obs, key),
            "env": (prog.env_step, keys, s.env_state, _sds((B,), jnp.int32)),
            "minibatch": (prog.minibatch_step, (s.params, s.opt_state), (tr, fb, fb)),
            "value": (prog.network.apply, s.params, obs),
        })
        one_net = s.params
        e_act = e_upd = 1
    shape = {"B": B, "T": T, "U": ppo.update_epochs, "M": ppo.num_minibatches, "E_act": e_act, "E_update": e_upd,
             "fwd_flops_per_sample_one_net": analytic_forward_flops(one_net, obs.shape[1:])}
    return costs, shape


def analytic_forward_flops(params: Any, obs_shape: tuple[int, ...]) -> tuple[float, float]:
    """(all, input layers') matmul/conv FLOPs of one network's forward pass on one sample.

    Dense: 2*in*out; conv (SAME, stride 1): 2*k*k*cin*cout*H*W. Input layers (those reading the observation)
    need no input gradient in the backward pass.
    """
    hw = int(np.prod(obs_shape[:2])) if len(obs_shape) == 3 else 1
    flat = int(np.prod(obs_shape))
    total = first = 0.0
    for path, leaf in jax.tree_util.tree_leaves_with_path(params):
        if not str(path[-1]).endswith("'kernel']"):
            continue
        shp = leaf.shape
        if len(shp) == 2:
            f = 2.0 * shp[0] * shp[1]
            is_input = shp[0] == flat
        elif len(shp) == 4:
            f = 2.0 * np.prod(shp) * hw
            is_input = shp[2] == obs_shape[-1] and "Conv_0" in str(path)
        else:
            continue
        total += f
        first += f if is_input else 0.0
    return total, first


def per_env_step(learner: str, net: str, T: int, overrides: dict[str, str], fit_sizes: list[int]):
    """Cost per env step as a function of B (linear fit of each piece over ``fit_sizes``)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(len(fit_sizes)) as pool:
        measured = list(pool.map(lambda B: piece_costs(learner, net, B, T, overrides), fit_sizes))
    shape = measured[0][1]

    def at(B: int) -> dict[str, float]:
        out = {}
        for q in ("flops", "bytes", "transcendentals"):
            vals = {}
            for piece in ("act", "env", "minibatch", "value"):
                xs = np.array(fit_sizes, float)
                ys = np.array([m[0][piece][q] for m in measured])
                near = int(np.argmin(np.abs(xs - B)))
                vals[piece] = ys[near] * B / xs[near]  # proportional to the nearest analysed size
                if len(xs) > 1:
                    slope, icpt = np.polyfit(xs, ys, 1)
                    if slope > 0 and icpt + slope * B > 0:  # a fixed cost per call plus a cost per sample
                        vals[piece] = icpt + slope * B
            per_step = (T * vals["act"] + T * vals["env"] + shape["U"] * shape["M"] * vals["minibatch"]
                        + vals["value"]) / (B * T)
            out[q] = per_step
            out[f"{q}_parts"] = {
                "act": vals["act"] / B, "env": vals["env"] / B,
                "update": shape["U"] * shape["M"] * vals["minibatch"] / (B * T), "value": vals["value"] / (B * T),
            }
        # act + bootstrap value: forward; update: forward + weight gradient + input gradient (none for the
        # input layers), for every network the stack evaluates
        f1, f_in = shape["fwd_flops_per_sample_one_net"]
        out["analytic_matmul_flops"] = (shape["E_act"] * f1 * (1 + 1 / T)
                                        + shape["U"] * shape["E_update"] * (3 * f1 - f_in))
        return out

    return at, shape, measured, list(fit_sizes)


# ------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-json", default=None,
                    help="train_throughput JSON file(s), comma-separated (else measured here)")
    ap.add_argument("--nets", default="mlp,paper", help="when measuring here")
    ap.add_argument("--num-envs", default="64", help="when measuring here")
    ap.add_argument("--seeds", type=int, default=1, help="when measuring here")
    ap.add_argument("--num-steps", type=int, default=32, help="when measuring here")
    ap.add_argument("--learners", default="ours,anchor")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="as in train_throughput")
    ap.add_argument("--fit-sizes", default=None,
                    help="B at which each piece is cost-analysed, linear fit (default: the smallest and largest "
                         "num_envs of the rows analysed, or B/4 and B for a single size)")
    ap.add_argument("--matmul-n", type=int, default=None, help="default: 8192 on GPU, 1024 on CPU")
    ap.add_argument("--bandwidth-n", type=int, default=None, help="float32 elements; default 2^28 GPU, 2^24 CPU")
    ap.add_argument("--reps", type=int, default=None, help="ops chained per timed call (default 10 GPU, 3 CPU)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--ci", action="store_true", help="CPU smoke size")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    gpu = jax.default_backend() != "cpu"
    if a.ci:
        a.nets, a.num_envs, a.num_steps = "mlp", "16", 16
        a.matmul_n, a.bandwidth_n, a.reps = a.matmul_n or 512, a.bandwidth_n or 2**22, a.reps or 2
    a.matmul_n = a.matmul_n or (8192 if gpu else 1024)
    a.bandwidth_n = a.bandwidth_n or (2**28 if gpu else 2**24)
    a.reps = a.reps or (10 if gpu else 3)
    if a.runs < 3:
        ap.error("--runs must be >= 3")
    report = Report("roofline", a.json, vars(a))
    m = report.data["machine"]
    print(f"{m['device']} ({m['cpu']}, {m['cores']} cores), jax {m['jax']}, {m['date']}", flush=True)

    lim = device_limits(a.matmul_n, a.bandwidth_n, a.reps, a.runs)
    report.set("limits", lim)
    print(f"matmul {a.matmul_n}^2: fp32 default {lim['fp32_default_flops']:.3g} FLOP/s, fp32 highest "
          f"{lim['fp32_highest_flops']:.3g}, bf16 {lim['bf16_flops']:.3g}; bandwidth "
          f"{lim['bandwidth_bytes_per_s']:.3g} B/s", flush=True)

    if a.train_json:
        train_rows = []
        for path in csv_strs(a.train_json):
            if not os.path.exists(path):
                print(f"WARNING: {path} does not exist (its train run did not get that far); skipped", flush=True)
                continue
            with open(path) as f:
                tj = json.load(f)
            train_rows += tj["rows"]
            if tj.get("machine", {}).get("device") != m["device"]:
                print(f"WARNING: {path} was measured on {tj.get('machine', {}).get('device')}, the limits here "
                      f"on {m['device']}", flush=True)
    else:
        over = dict(kv.split("=", 1) for kv in a.set)
        train_rows = []
        for net in csv_strs(a.nets):
            for n in csv_ints(a.num_envs):
                for learner in csv_strs(a.learners):
                    train_rows.append(tt.measure(learner, net, n, a.seeds, a.num_steps, 2, a.runs, over))

    fits: dict[tuple, Any] = {}
    rows = []
    for r in train_rows:
        over = dict(r.get("overrides", {}))
        if r["learner"] == "ours" and r.get("train_edges") in ("all", "current"):
            over["train_edges"] = r["train_edges"]  # as measured, whatever the preset says now
        r = dict(r, overrides=over)
        k = (r["learner"], r["net"], r["num_steps"], json.dumps(over, sort_keys=True))
        if k not in fits:
            if a.fit_sizes:
                sizes = csv_ints(a.fit_sizes)
            else:
                same = sorted({q["num_envs"] for q in train_rows if q["learner"] == r["learner"]
                               and q["net"] == r["net"] and q["num_steps"] == r["num_steps"]})
                lo, hi = same[0], same[-1]
                sizes = [lo, hi] if hi > lo else [max(hi // 4, 8), hi]
            fits[k] = per_env_step(r["learner"], r["net"], r["num_steps"], r.get("overrides", {}), sizes)
        at, shape, _, _ = fits[k]
        c = at(r["num_envs"])
        sps = r["steps_per_s"]
        # XLA:GPU's cost analysis does not count all cuBLAS gemm custom calls: the work is the larger of XLA's
        # count and the analytic matmul/conv count
        work = max(c["flops"], c["analytic_matmul_flops"])
        flops_s, bytes_s = work * sps, c["bytes"] * sps
        bound = min(lim["fp32_default_flops"] / work, lim["bandwidth_bytes_per_s"] / c["bytes"])
        row = {
            "learner": r["learner"], "net": r["net"], "num_envs": r["num_envs"], "seeds": r["seeds"],
            "train_edges": r.get("train_edges", "?"), "steps_per_s": sps, "flops_per_step": c["flops"],
            "analytic_matmul_flops_per_step": c["analytic_matmul_flops"], "flops_used": work,
            "bytes_per_step": c["bytes"], "fit_sizes": fits[k][3],
            "flops_parts": c["flops_parts"],
            "bytes_parts": c["bytes_parts"], "achieved_flops_per_s": flops_s, "achieved_bytes_per_s": bytes_s,
            "fraction_of_fp32_peak": flops_s / lim["fp32_default_flops"],
            "fraction_of_bandwidth": bytes_s / lim["bandwidth_bytes_per_s"],
            "bound_steps_per_s": bound, "bound_by": "compute" if bound == lim["fp32_default_flops"] / work
            else "memory", "fraction_of_bound": sps / bound, "shape": shape,
        }
        rows.append(row)
        report.add(row)
    print()
    print_table(rows, [("learner", "learner"), ("net", "net"), ("train_edges", "trained"), ("num_envs", "B"),
                       ("seeds", "seeds"),
                       ("steps_per_s", "env steps/s"), ("flops_per_step", "FLOP/step (XLA)"),
                       ("analytic_matmul_flops_per_step", "FLOP/step (matmul, analytic)"),
                       ("bytes_per_step", "bytes/step (XLA)"), ("fraction_of_fp32_peak", "of fp32 peak"),
                       ("fraction_of_bandwidth", "of bandwidth"), ("bound_steps_per_s", "bound steps/s"),
                       ("bound_by", "bound by"), ("fraction_of_bound", "fraction of bound")])
    report.finish()
    return rows


if __name__ == "__main__":
    main()
