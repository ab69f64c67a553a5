"""Panda (MJX) benchmark: DDPG + HER to a success threshold on PandaReach / PandaPush, and env steps/s.

Stages (``--stages``, in order): ``reach``, ``push`` (train until the deterministic evaluation success
reaches the threshold or the time cap), ``physics`` (PandaPush env steps/s, random actions, at each of
``--sizes`` envs), ``learner`` (steps/s of whole DDPG+HER cycles with ``num_envs`` = each size),
``pybullet`` (the CPU anchor: panda-gym's PyBullet ``PandaPush-v3``, one env stepped in a Python loop with
random actions; skipped with a message where panda-gym / pybullet are not installed), ``push2`` (each of
``--push2-algos``, LSTS / DiRL^c / DiRL with DDPG + HER edges, on PandaPush2 through the training driver until
every seed converged or ``--push2-cap`` seconds of running: interactions to converge, roll-ins included,
composed success, compile and run seconds; ``--push2-dir`` keeps run directories that the same command
continues), ``updates`` (the gradient steps alone: ``learn`` of the push config on a full replay of random
episodes with PandaPush's shapes, no physics, ``--push-seeds`` vmapped; ms per gradient step for the push
config and each ``--push-variant``, and with ``--profile-calls N`` the GPU's kernels per step from a
``jax.profiler`` trace: what a cycle's 640 steps cost, and why). ``--env-set n_substeps=N`` sets the
physics step of every stage (20: 2 ms, panda-gym's and the default; 5: 8 ms); each row records it. Compile time is
measured separately from run time everywhere; throughputs are medians of ``--runs`` (>= 3) timed calls. A
global ``--deadline`` (seconds) skips stages that would not fit. Prints a table; writes JSON after every
stage to ``--json`` (default ``$OUT/panda_bench.json`` when ``OUT`` is set).

On CPU the env batch runs through ``lax.map`` (``--batch-mode auto``): XLA:CPU runs vmapped MJX ~30x
slower than a loop over single envs; on GPU it is ``vmap``.

    python -m bench.run panda --stages physics,learner,pybullet --sizes 1024,4096,16384     # GPU
    python bench/panda_bench.py --stages reach,push,physics,learner --deadline 300
    python -m bench.run panda --ci     # CPU smoke: physics at 2 envs (lax.map), PyBullet anchor
    python -m bench.run panda --stages push2 --push2-algos lsts,dirl_c --push2-dir runs/p2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import machine, median  # noqa: E402
from envs_jax.panda.push import PandaPush  # noqa: E402
from envs_jax.panda.push2 import PandaPush2  # noqa: E402
from envs_jax.panda.reach import PandaReach  # noqa: E402
from lsts_jax.agents.ddpg_her import DDPGHERConfig, make_trainer  # noqa: E402
from lsts_jax.config import apply_overrides, parse_env_options, parse_set_args  # noqa: E402

T0 = time.time()
RESULTS: dict = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__}

# the measured Reach run (0.957 at 115,200 steps) synced once per cycle (target_every=0)
REACH = DDPGHERConfig(num_envs=64, n_batches=50, batch_size=256, eval_envs=256, eval_every=2, target_every=0)
# bench/RESULTS.md, Panda: both seeds >= 0.9 after 7.6e5 env steps, 53.5 s of training (2 seeds vmapped,
# H100). Against the earlier push config (0.90 after 1.29e6: n_batches=320, target_every=40, gamma=0.98):
# twice the updates per cycle, a polyak-0.95 sync after every update (rl-zoo's tau 0.05 per step) and
# gamma 0.95 (rl-zoo's her-defaults); DDPGHERConfig's own defaults stay baselines'.
PUSH = DDPGHERConfig(num_envs=304, n_batches=640, batch_size=4864, target_every=1, gamma=0.95, eval_envs=256,
                     eval_every=5)


#: The push2 stage's config: the paper preset with the cycle of the converged LSTS run of bench/RESULTS.md (304
#: episodes per cycle, 320 updates of 4,864); ``--push2-set`` adds to it.
PUSH2_SET = {"ddpg.num_envs": "304", "ddpg.n_batches": "320"}
#: ``--tiny`` / ``--ci``: a few cycles of 2 envs with 2 x 64 MLPs (the quick preset) and 3-step edge episodes.
PUSH2_TINY = {"ddpg.num_envs": "2", "ddpg.n_batches": "2", "ddpg.batch_size": "16", "ddpg.buffer_episodes": "8",
              "task.edge_budget": "3", "teacher.window": "2", "teacher.episodes_per_step": "2",
              "edge_interactions": "12", "budget": "60", "chunk_iterations": "2"}

STAGES = ("reach", "push", "physics", "learner", "pybullet", "push2", "updates")
JSON_PATH: str | None = None


def save() -> None:
    out = JSON_PATH or (os.path.join(os.environ["OUT"], "panda_bench.json") if os.environ.get("OUT") else None)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out + ".tmp", "w") as f:
            json.dump(RESULTS, f, indent=1)
        os.replace(out + ".tmp", out)


def batched(f, n: int, mode: str):
    """f over a leading batch axis of n: ``vmap`` or ``lax.map`` (a loop; XLA:CPU runs vmapped MJX slowly)."""
    if mode == "vmap":
        return jax.vmap(f)
    return lambda *xs: jax.lax.map(lambda x: f(*x), xs)


def left(deadline: float) -> float:
    return deadline - (time.time() - T0)


def block(x):
    return jax.block_until_ready(x)


def _finite_or_none(x) -> float | None:
    """``float(x)``, or None for NaN (a loss of a cycle that did not learn), which JSON cannot hold."""
    x = float(x)
    return x if np.isfinite(x) else None


def train_to(name: str, env, cfg: DDPGHERConfig, threshold: float, cap_s: float, seed: int = 0,
             seeds: int = 1, ckpt_dir: str | None = None, ckpt_every: float = 60.0,
             max_chunks: int | None = None) -> dict:
    """Run chunks of ``eval_every`` cycles until eval success >= threshold or ``cap_s`` of run time.

    ``seeds`` > 1 runs that many independent seeds vmapped in one program; each seed's first evaluation at
    or above the threshold is recorded, and the run stops when every seed has one (or at the cap).
    ``ckpt_dir``: save the trainer's carry (replay included) and the curve there every ``ckpt_every``
    seconds and when the run stops, and continue from it when it holds a checkpoint of the same config: a
    run longer than one device call goes on in the next call on the same (warm) machine. ``cap_s`` is this
    call's share; the curve's ``wall_s`` counts every call's run time. ``max_chunks``: stop after that many
    chunks in this call (tests).
    """
    tr = make_trainer(env, cfg, seeds if seeds > 1 else 0)
    t = time.time()
    carry = block(tr.init(jax.random.PRNGKey(seed)))
    chunk = cfg.eval_every
    carry2, m = tr.run(carry, chunk)  # compile (+ one chunk, discarded for timing)
    block(m)
    compile_s = time.time() - t
    carry = block(tr.init(jax.random.PRNGKey(seed)))
    curve, run_s = [], 0.0
    config = json.loads(json.dumps(dataclasses.asdict(cfg)))  # as a checkpoint's JSON meta gives it back
    res = {"config": config, "seeds": seeds, "threshold": threshold, "compile_s": round(compile_s, 1),
           "reached": None, "curve": curve, "final_eval": None, **physics_step(env)}
    per_seed: list[dict | None] = [None] * seeds
    ckpt, chunks = None, 0
    if ckpt_dir:
        from lsts_jax.checkpoint import RunCheckpointer

        ckpt = RunCheckpointer(ckpt_dir)
        if ckpt.latest_step() is not None:
            meta = ckpt.meta()
            want = {"config": config, "seeds": seeds, "seed": seed, "env": type(env).__name__}
            got = {k: meta.get(k) for k in want}
            if got != want:
                raise SystemExit(f"--push-ckpt {ckpt_dir} holds another run ({got} vs {want}): use a new folder")
            carry, meta = ckpt.restore(carry)
            curve.extend(meta["curve"])
            run_s, per_seed, chunks = float(meta["run_s"]), list(meta["per_seed"]), int(meta["chunks"])
            last = curve[-1] if curve else {}
            res["resumed_at_env_steps"] = last.get("collected_env_steps", last.get("env_steps", 0))
            print(f"  {name}: resumed from {ckpt_dir} at {res['resumed_at_env_steps']} env steps, "
                  f"{run_s:.1f}s of earlier run time", flush=True)

    def save_ckpt() -> None:
        meta = {"config": config, "seeds": seeds, "seed": seed, "env": type(env).__name__, "curve": curve,
                "run_s": run_s, "per_seed": per_seed, "chunks": chunks}
        ckpt.save(chunks, carry, meta)

    def reached() -> dict | None:
        if seeds == 1:
            return per_seed[0]
        res["reached_per_seed"] = per_seed
        if not all(per_seed):
            return None
        return {"env_steps_median": float(np.median([r["env_steps"] for r in per_seed])),
                "env_steps_max": max(r["env_steps"] for r in per_seed), "wall_s": round(run_s, 2)}

    res["reached"] = reached()
    call_s, last_save, this_call = 0.0, time.time(), 0
    while call_s < cap_s and not res["reached"] and (max_chunks is None or this_call < max_chunks):
        t = time.time()
        carry, m = tr.run(carry, chunk)
        m = jax.tree.map(lambda x: np.asarray(x).reshape(seeds, -1), block(m))
        dt = time.time() - t
        run_s, call_s, chunks, this_call = run_s + dt, call_s + dt, chunks + 1, this_call + 1
        ev = [float(v) for v in m["eval_success"][:, -1]]
        shown = ev[0] if seeds == 1 else ev  # a number for one seed (the older JSON form), else a list
        # the interactions the evaluated policy learned from (the cycle's own batch is collected beside
        # its evaluation episodes and learned from in the next cycle)
        steps = int(m["eval_env_steps"][0, -1])
        curve.append(
            {
                "env_steps": steps,
                "collected_env_steps": int(m["env_steps"][0, -1]),
                "eval_success": shown,
                "train_success": float(m["train_success"].mean()),
                "wall_s": round(run_s, 2),
                "q_mean": _finite_or_none(m["q_mean"][:, -1].mean()),  # None: no learning yet (cycle 0)
            }
        )
        evs = " ".join(f"{v:.3f}" for v in ev)
        print(
            f"  {name}: steps {steps:>8d}  eval {evs}  train {curve[-1]['train_success']:.3f}  "
            f"t {run_s:6.1f}s",
            flush=True,
        )
        res["final_eval"] = shown
        for i, v in enumerate(ev):
            if per_seed[i] is None and v >= threshold:
                per_seed[i] = {"env_steps": steps, "wall_s": round(run_s, 2), "eval_success": v}
        res["reached"] = reached()
        RESULTS[name] = res  # saved after every chunk: a run killed by its step limit keeps its curve
        save()
        if ckpt is not None and time.time() - last_save >= ckpt_every:
            save_ckpt()
            last_save = time.time()
    if ckpt is not None:
        if this_call:
            save_ckpt()
        ckpt.close()
    RESULTS[name] = res
    return res


def physics_step(env) -> dict:
    """The physics step a row was measured at: substeps per 0.04 s control step and the step in ms."""
    n = getattr(env, "n_substeps", None)
    return {"n_substeps": n, "physics_dt_ms": round(1000 * env.dt / n, 3) if n else None}


def push2(algos: list[str], seeds: list[int], cap_s: float, env_options: dict, overrides: dict,
          run_dir: str | None = None, preset: str = "paper", eval_episodes: int = 100, env=None) -> dict:
    """Each of ``algos`` on PandaPush2 (``env``: another env of its interface) through ``lsts_jax.driver.train``,
    as ``lsts train --env panda_push2 --algo A --preset P --set ...`` runs it, for at most ``cap_s`` seconds of
    running (its ``time_limit``) per algorithm and call. ``run_dir``: each algorithm's run directory
    (``run_dir/A``, checkpointed every 60 s); a later call with the same arguments continues a run that is
    not finished. Returns, per algorithm: converged, interactions to converge (spent where not converged)
    and roll-in interactions per seed, composed deterministic success (``eval_episodes``), compile and run
    seconds over every call, and whether every seed stopped (``finished``)."""
    from lsts_jax.algorithms import make_algo
    from lsts_jax.config import load_config
    from lsts_jax.driver import train
    from lsts_jax.spec import parse_spec

    env = PandaPush2(**env_options) if env is None else env
    out: dict = {}
    for name in algos:
        algo = make_algo(name, load_config(name, "panda_push2", preset, overrides), env, None,
                         parse_spec(env.default_spec))
        where = os.path.join(run_dir, name) if run_dir else None
        resume = bool(where) and os.path.exists(os.path.join(where, "summary.json"))
        summary = train(algo, seeds, where, env_name="panda_push2", env_options=env_options, resume=resume,
                        eval_episodes=eval_episodes, progress=False, checkpoint=bool(where), checkpoint_every=60.0,
                        time_limit=cap_s, logger="none")
        rows = summary["seeds"]
        out[name] = {
            **physics_step(env),
            "preset": preset, "overrides": overrides, "seeds": seeds, "finished": summary["finished"],
            "converged": [r["converged"] for r in rows],
            "interactions_to_converge": [r["converged_at"] if r["converged"] else r["interactions"] for r in rows],
            "rollin_interactions": [r.get("rollin_interactions") for r in rows],
            "success_rate": [r["success_rate"] for r in rows],
            "compile_s": round(summary["compile_seconds_total"], 1), "run_s": round(summary["run_seconds_total"], 1),
            "calls": summary["calls"],
        }
        print(f"  push2 {name}: converged {out[name]['converged']} at {out[name]['interactions_to_converge']} "
              f"interactions, success {out[name]['success_rate']}, run {out[name]['run_s']} s "
              f"(compile {out[name]['compile_s']} s, {out[name]['physics_dt_ms']} ms physics)", flush=True)
        RESULTS["push2"] = out
        save()
    return out


def push2_row(name: str, r: dict) -> str:
    """One markdown row of the push2 stage (medians over seeds where every seed converged)."""
    conv = sum(r["converged"])
    at = f"{np.median(r['interactions_to_converge']):,.0f}" if conv == len(r["converged"]) else "-"
    return (f"| {name} | {r['physics_dt_ms']} | {conv}/{len(r['converged'])} | {at} | "
            f"{np.mean(r['success_rate']):.3f} | {r['run_s']} | {r['compile_s']} |")


def physics(sizes: list[int], steps: int, deadline: float, runs: int = 3, mode: str = "vmap",
            env: PandaPush | None = None) -> dict:
    """PandaPush env steps/s with random actions; the sizes are compiled in parallel threads (AOT)."""
    from concurrent.futures import ThreadPoolExecutor

    env = PandaPush() if env is None else env
    out = {}

    def make(n):
        def run(key):
            states = batched(env.reset, n, mode)(jax.random.split(key, n))

            def body(s, k):
                a = jax.random.uniform(k, (n, 3), minval=-1.0, maxval=1.0)
                return batched(env.step, n, mode)(s, a), None

            s, _ = jax.lax.scan(body, states, jax.random.split(key, steps))
            return s.obs

        t = time.time()
        compiled = jax.jit(run).lower(jax.random.PRNGKey(0)).compile()
        return compiled, time.time() - t

    t = time.time()
    with ThreadPoolExecutor(len(sizes)) as pool:
        built = list(pool.map(make, sizes))
    wall_compile = time.time() - t
    for n, (f, c) in zip(sizes, built, strict=True):
        block(f(jax.random.PRNGKey(0)))  # warm-up
        ts = []
        for i in range(runs):
            t = time.time()
            block(f(jax.random.PRNGKey(1 + i)))
            ts.append(time.time() - t)
        r = median(ts)
        out[str(n)] = {
            "compile_s": round(c, 1),
            "run_s": round(r, 4),
            "runs_s": ts,
            "steps": steps,
            "batch_mode": mode,
            "env_steps_per_s": n * steps / r,
            "physics_steps_per_s": n * steps * env.n_substeps / r,
            **physics_step(env),
        }
        print(f"  physics {n:>6d} envs: {n * steps / r:12.0f} env steps/s  (compile {c:.1f}s)", flush=True)
        RESULTS["physics"] = out
        RESULTS["physics_parallel_compile_wall_s"] = round(wall_compile, 1)
        save()
    return out


def learner(sizes: list[int], cycles: int, deadline: float, runs: int = 3, tiny: bool = False) -> dict:
    env = PandaPush()
    out = {}
    for n in sizes:
        if left(deadline) < 60:
            out[str(n)] = "skipped (deadline)"
            continue
        cfg = DDPGHERConfig(
            num_envs=n, n_batches=50, batch_size=512, eval_envs=0, buffer_episodes=max(2 * n, 4096)
        )
        if tiny:
            cfg = DDPGHERConfig(num_envs=n, n_batches=2, batch_size=32, eval_envs=0, buffer_episodes=64,
                                hidden=(32,))
        tr = make_trainer(env, cfg)
        t = time.time()
        carry = block(tr.init(jax.random.PRNGKey(0)))
        carry, m = tr.run(carry, cycles)
        block(m)
        c = time.time() - t
        ts = []
        for _ in range(runs):
            t = time.time()
            carry, m = tr.run(carry, cycles)
            block(m)
            ts.append(time.time() - t)
        r = median(ts)
        sps = n * env.episode_length * cycles / r
        out[str(n)] = {
            "compile_s": round(c, 1),
            "run_s": round(r, 4),
            "runs_s": ts,
            "cycles": cycles,
            "env_steps_per_s": sps,
            "n_batches": cfg.n_batches,
            "batch_size": cfg.batch_size,
        }
        print(
            f"  learner {n:>6d} envs: {sps:12.0f} env steps/s incl. {cfg.n_batches} updates/cycle "
            f"(compile {c:.1f}s)",
            flush=True,
        )
        RESULTS["learner"] = out
        save()
    return out


def full_replay(env, cfg: DDPGHERConfig, key: jax.Array):
    """A one-edge replay ring filled with random episodes of ``env``'s shapes (``cfg.buffer_episodes`` of them)."""
    import jax.numpy as jnp

    from lsts_jax.agents.replay import init_buffer

    n, T = cfg.buffer_episodes, int(env.episode_length)
    buf = init_buffer(1, n, T, env.obs_dim, env.goal_size, env.action_size)
    k = jax.random.split(key, 4)
    return buf.replace(obs=jax.random.normal(k[0], buf.obs.shape), ag=jax.random.uniform(k[1], buf.ag.shape),
                       goal=jax.random.uniform(k[2], buf.goal.shape),
                       act=jax.random.uniform(k[3], buf.act.shape, minval=-1.0, maxval=1.0),
                       ptr=jnp.zeros(1, jnp.int32), size=jnp.full(1, n, jnp.int32))


def updates(variants: dict[str, DDPGHERConfig], env, seeds: int, runs: int, profile_calls: int,
            deadline: float) -> dict:
    """ms per gradient step of ``ddpg_her.learn`` (one cycle's ``n_batches`` steps and target syncs) for each
    config, ``seeds`` runs vmapped as the push stage runs them; the replay is full of random episodes (the
    step's cost does not depend on the data). With ``profile_calls``: kernels per step from a trace."""
    from bench.profile_train import summarise, trace_calls
    from lsts_jax.agents.ddpg_her import init, learn

    out = {}
    for name, cfg in variants.items():
        if left(deadline) < 30:
            out[name] = "skipped (deadline)"
            continue
        keys = jax.random.split(jax.random.PRNGKey(0), seeds)
        state = jax.vmap(lambda k, c=cfg: init(k, env.obs_dim, env.goal_size, env.action_size, 1, c))(keys)
        buf = block(jax.vmap(lambda k, c=cfg: full_replay(env, c, k))(keys))
        step = jax.jit(jax.vmap(lambda s, b, k: learn(s, b, k, env.compute_reward)))
        t = time.time()
        state, m = step(state, buf, keys)
        block(m)
        compile_s = time.time() - t
        ts = []
        for i in range(runs):
            t = time.time()
            state, m = step(state, buf, jax.random.split(jax.random.PRNGKey(i + 1), seeds))
            block(m)
            ts.append(time.time() - t)
        r = {"seeds": seeds, "n_batches": cfg.n_batches, "batch_size": cfg.batch_size, "hidden": list(cfg.hidden),
             "target_every": cfg.target_every, "compile_s": round(compile_s, 1), "runs_s": ts,
             "ms_per_step": 1e3 * median(ts) / cfg.n_batches}
        if profile_calls:
            import tempfile

            k_prof = jax.random.split(jax.random.PRNGKey(100), seeds)  # a step's cost does not depend on its keys
            state, _, events = trace_calls(lambda s, f=step, b=buf, k=k_prof: f(s, b, k)[0], state, profile_calls,
                                           tempfile.mkdtemp(prefix="lsts-ddpg-profile-"))
            prof = summarise(events, profile_calls * cfg.n_batches, 15)
            r |= {"kernels_per_step": prof["kernels_per_call"], "kernel_ms_per_step": prof["kernel_ms_per_call"],
                  "top_kernels_per_step": prof["top_kernels"]}
        out[name] = r
        kern = (f", {r['kernels_per_step']:.0f} kernels / {r['kernel_ms_per_step']:.3f} ms of kernels per step"
                if profile_calls else "")
        print(f"  updates {name}: {r['ms_per_step']:.3f} ms per gradient step ({cfg.n_batches} steps of "
              f"{cfg.batch_size} x {seeds} seeds; compile {compile_s:.1f}s){kern}", flush=True)
        for k in r.get("top_kernels_per_step", [])[:8]:
            print(f"     {k['ms_per_call']:.4f} ms {k['count_per_call']:5.1f}x  {k['name']}", flush=True)
        RESULTS["updates"] = out
        save()
    return out


def pybullet_anchor(steps: int, runs: int) -> dict:
    """panda-gym's PandaPush-v3 (PyBullet), one env, random actions, reset at episode end, Python loop."""
    try:
        import gymnasium as gym
        import panda_gym  # noqa: F401  (registers Panda*-v3)
    except ImportError as e:
        msg = f"skipped: panda-gym / pybullet not installed ({e}); pip install panda-gym pybullet"
        print(f"  pybullet anchor {msg}", flush=True)
        return {"skipped": msg}
    import numpy as np

    env = gym.make("PandaPush-v3")
    env.reset(seed=0)
    env.action_space.seed(0)
    rates = []
    for _ in range(runs):
        acts = [env.action_space.sample() for _ in range(steps)]
        t = time.perf_counter()
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        rates.append(steps / (time.perf_counter() - t))
    sim = env.unwrapped.sim
    sub = int(getattr(sim, "n_substeps", 1))
    env.close()
    sps = float(np.median(rates))
    out = {"env": "PandaPush-v3", "panda_gym": panda_gym.__version__, "steps": steps, "runs_env_steps_per_s": rates,
           "env_steps_per_s": sps, "n_substeps": sub, "physics_steps_per_s": sps * sub,
           "timestep_s": float(getattr(sim, "timestep", float("nan")))}
    print(f"  pybullet PandaPush-v3 (1 env, Python loop): {sps:,.0f} env steps/s ({sub} substeps)", flush=True)
    return out


def rows_of(results: dict) -> list[dict]:
    """The table rows: one per (stage, size), with the ratio to the PyBullet anchor where it ran."""
    anchor = results.get("pybullet", {}).get("env_steps_per_s") if isinstance(results.get("pybullet"), dict) else None
    rows = []
    for stage in ("physics", "learner"):
        for n, v in results.get(stage, {}).items():
            if isinstance(v, dict):
                rows.append({"stage": stage, "num_envs": int(n), **v,
                             "ratio_vs_pybullet": v["env_steps_per_s"] / anchor if anchor else None})
    if anchor:
        rows.append({"stage": "pybullet", "num_envs": 1, **results["pybullet"], "ratio_vs_pybullet": 1.0})
    learning = ["reach", "push", *(k for k in results if k.startswith("push["))]  # variants in run order
    for stage in learning:
        if isinstance(results.get(stage), dict):
            r = results[stage]
            rows.append({"stage": stage, **{k: r[k] for k in ("reached", "compile_s", "final_eval")},
                         **({"num_envs": r["config"]["num_envs"], "n_batches": r["config"]["n_batches"]}
                            if "config" in r else {})})
    return rows


def ddpg_overrides(cfg: DDPGHERConfig, items: list[str]) -> DDPGHERConfig:
    """``["n_batches=40", "batch_size=4864"]`` applied to a DDPGHERConfig: the same typed, validated dotted
    overrides as ``lsts train --set`` (``lsts_jax.config.apply_overrides``); ValueError names a bad field."""
    return apply_overrides(cfg, parse_set_args(items))


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser()
    p.add_argument("--stages", default=None, help="comma-separated, in order: reach, push, physics, learner, "
                   "pybullet, push2 (default: reach,push,physics,learner; --ci: physics,pybullet)")
    p.add_argument("--deadline", type=float, default=300.0)
    p.add_argument("--sizes", default="1024,4096,16384")
    p.add_argument("--physics-steps", type=int, default=50, help="env steps per timed physics call")
    p.add_argument("--cycles", type=int, default=2, help="DDPG+HER cycles per timed learner call")
    p.add_argument("--runs", type=int, default=3, help="timed calls per size (median reported, >= 3)")
    p.add_argument("--batch-mode", default="auto", choices=("auto", "vmap", "map"))
    p.add_argument("--pybullet-steps", type=int, default=2000)
    p.add_argument("--reach-cap", type=float, default=40.0)
    p.add_argument("--push-cap", type=float, default=150.0)
    p.add_argument("--tiny", action="store_true", help="CPU smoke run of this script (tiny configs)")
    p.add_argument("--ci", action="store_true", help="CPU smoke: physics at 2 envs, 3 steps; PyBullet anchor")
    p.add_argument("--push-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a DDPGHERConfig field of the push stage, e.g. --push-set n_batches=40")
    p.add_argument("--env-set", action="append", default=[], metavar="KEY=VALUE",
                   help="PandaReach/PandaPush constructor option (learning and physics stages), e.g. n_substeps=20")
    p.add_argument("--push-variant", action="append", default=[], metavar="FIELD=VALUE[,FIELD=VALUE...]",
                   help="push stage: one more Push run after the first, with these overrides on top of "
                        "--push-set (repeatable; each runs to the threshold or --push-cap in turn, and gets its "
                        "own row), e.g. --push-variant num_envs=1216,n_batches=1280")
    p.add_argument("--push-seeds", type=int, default=1, help="independent Push seeds vmapped in one program "
                   "(push and updates stages)")
    p.add_argument("--profile-calls", type=int, default=0, metavar="N",
                   help="updates stage: trace N more calls per config and report its kernels per gradient step")
    p.add_argument("--push-ckpt", default=None, metavar="DIR",
                   help="checkpoint the push run in DIR (every --push-ckpt-every s and at its end) and continue "
                        "it from there: the same command in the next call on a warm machine goes on")
    p.add_argument("--push-ckpt-every", type=float, default=60.0, metavar="SECONDS")
    p.add_argument("--push2-algos", default="lsts,dirl_c", help="push2 stage: lsts, dirl_c and/or dirl")
    p.add_argument("--push2-seeds", type=int, default=2, help="push2 stage: seeds 0..N-1, vmapped")
    p.add_argument("--push2-cap", type=float, default=420.0, metavar="SECONDS",
                   help="push2 stage: seconds of running per algorithm and call (after its compile)")
    p.add_argument("--push2-preset", default="paper", choices=("quick", "paper"))
    p.add_argument("--push2-set", action="append", default=[], metavar="KEY=VALUE",
                   help="push2 stage: a config override as lsts train --set takes it, after PUSH2_SET "
                        "(ddpg.num_envs=304, ddpg.n_batches=320), e.g. hold_reached=false")
    p.add_argument("--push2-dir", default=None, metavar="DIR",
                   help="push2 stage: keep each algorithm's run directory (checkpoints, summary.json) in DIR/ALGO; "
                        "the same command in a later call on a warm machine continues an unfinished run")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    global REACH, PUSH, T0, RESULTS, JSON_PATH
    T0 = time.time()
    JSON_PATH = a.json
    RESULTS = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "machine": machine(),
               "config": vars(a)}
    if a.runs < 3:
        p.error("--runs must be >= 3")
    if a.push_seeds < 1:
        p.error("--push-seeds must be >= 1")
    if a.profile_calls < 0:
        p.error("--profile-calls must be >= 0")
    if a.ci:
        a.stages = a.stages or "physics,pybullet"
        a.sizes, a.physics_steps, a.pybullet_steps, a.tiny = "2", 3, 200, True
    a.stages = a.stages or "reach,push,physics,learner"
    unknown = sorted(set(a.stages.split(",")) - set(STAGES))
    if unknown:
        p.error(f"--stages: unknown {', '.join(unknown)}; allowed: {', '.join(STAGES)}")
    push2_algos = [x for x in a.push2_algos.split(",") if x]
    if not set(push2_algos) <= {"lsts", "dirl_c", "dirl"} or not push2_algos:
        p.error(f"--push2-algos must be a subset of lsts,dirl_c,dirl, got {a.push2_algos!r}")
    if a.push2_seeds < 1:
        p.error("--push2-seeds must be >= 1")
    push2_set = {**PUSH2_SET, **(PUSH2_TINY if a.tiny else {}), **parse_set_args(a.push2_set, flag="--push2-set")}
    push2_preset = "quick" if a.tiny else a.push2_preset
    if "push2" in a.stages.split(","):  # a bad key or value fails now, not after the earlier stages
        from lsts_jax.config import load_config

        try:
            for name in push2_algos:
                load_config(name, "panda_push2", push2_preset, push2_set)
        except ValueError as e:
            p.error(f"--push2-set: {e}")
    mode = a.batch_mode if a.batch_mode != "auto" else ("map" if jax.default_backend() == "cpu" else "vmap")
    if a.tiny:
        tiny = dict(
            num_envs=4,
            n_batches=2,
            batch_size=32,
            eval_envs=4,
            eval_every=1,
            buffer_episodes=64,
            hidden=(32,),
        )
        REACH, PUSH = DDPGHERConfig(**tiny), DDPGHERConfig(**tiny)
    if a.push_set:
        try:
            PUSH = ddpg_overrides(PUSH, a.push_set)
        except ValueError as e:
            p.error(f"--push-set: {e}")
    variants = {}  # stage name -> config, checked before any stage runs
    for v in a.push_variant:
        try:
            variants[f"push[{v}]"] = ddpg_overrides(PUSH, [x for x in v.split(",") if x])
        except ValueError as e:
            p.error(f"--push-variant {v}: {e}")
    if variants and a.push_ckpt:
        p.error("--push-variant and --push-ckpt exclude each other (one checkpoint folder per run)")
    try:
        env_options = parse_env_options("panda_push", parse_set_args(a.env_set, flag="--env-set"))
    except ValueError as e:
        p.error(f"--env-set: {e}")
    sizes = [int(s) for s in a.sizes.split(",")]
    stages = a.stages.split(",")
    print(f"device {RESULTS['device']}, jax {jax.__version__}", flush=True)
    if "reach" in stages:
        RESULTS["reach"] = train_to(
            "reach", PandaReach(**env_options), REACH, 0.95, min(a.reach_cap, left(a.deadline) - 60)
        )
        save()
    if "push" in stages:  # the push run, then its variants side by side, one after the other
        for name, cfg in {"push": PUSH, **variants}.items():  # (with variants there is no --push-ckpt)
            cap = min(a.push_cap, left(a.deadline) - 60)
            RESULTS[name] = (
                train_to(name, PandaPush(**env_options), cfg, 0.9, cap, seeds=a.push_seeds, ckpt_dir=a.push_ckpt,
                         ckpt_every=a.push_ckpt_every) if cap > 20
                else "skipped (deadline)"
            )
            save()
    if "physics" in stages:
        physics(sizes, a.physics_steps, a.deadline, a.runs, mode, env=PandaPush(**env_options))
    if "learner" in stages:
        learner(sizes, a.cycles, a.deadline, a.runs, a.tiny)
    if "pybullet" in stages:
        RESULTS["pybullet"] = pybullet_anchor(a.pybullet_steps, a.runs)
        save()
    if "updates" in stages:
        updates({"push": PUSH, **variants}, PandaPush(**env_options), a.push_seeds, a.runs, a.profile_calls,
                a.deadline)
    if "push2" in stages:
        push2(push2_algos, list(range(a.push2_seeds)), a.push2_cap, env_options, push2_set, a.push2_dir,
              push2_preset, eval_episodes=4 if a.tiny else 100)
    RESULTS["total_s"] = round(time.time() - T0, 1)
    rows = rows_of(RESULTS)
    RESULTS["rows"] = rows
    RESULTS["complete"] = True
    save()
    rates = [r for r in rows if "env_steps_per_s" in r]
    if rates:
        print("\n| stage | num_envs | env steps/s (median) | physics steps/s | compile s | / PyBullet |")
        print("|---|---|---|---|---|---|")
    for r in rates:
        ratio = f"{r['ratio_vs_pybullet']:.3g}x" if r.get("ratio_vs_pybullet") else "n/a"
        phys = f"{r['physics_steps_per_s']:.3g}" if "physics_steps_per_s" in r else ""
        print(f"| {r['stage']} | {r['num_envs']} | {r['env_steps_per_s']:.3g} | {phys} | "
              f"{r.get('compile_s', '')} | {ratio} |")
    learning = [r for r in rows if "env_steps_per_s" not in r]
    if learning:
        print("\n| stage | threshold reached at env steps | train s | eval success | final eval | compile s |")
        print("|---|---|---|---|---|---|")
    for r in learning:
        print(learning_row(r))
    if isinstance(RESULTS.get("updates"), dict):
        print("\n| updates of | seeds | batch | ms per gradient step | kernels per step | compile s |")
        print("|---|---|---|---|---|---|")
        for name, r in RESULTS["updates"].items():
            if isinstance(r, dict):
                kern = f"{r['kernels_per_step']:.0f}" if "kernels_per_step" in r else "-"
                print(f"| {name} | {r['seeds']} | {r['batch_size']} | {r['ms_per_step']:.3f} | {kern} | "
                      f"{r['compile_s']} |")
    if RESULTS.get("push2"):
        print("\n| PandaPush2 | physics ms | converged | interactions to converge (median) | composed success "
              "(mean) | run s | compile s |")
        print("|---|---|---|---|---|---|---|")
        for name, r in RESULTS["push2"].items():
            print(push2_row(name, r))
    return rows


def learning_row(r: dict) -> str:
    """One markdown row of a learning stage: where it met its threshold (or '-'), and its last evaluation."""
    got = r["reached"] or {}
    steps = got.get("env_steps", got.get("env_steps_median"))
    at = f"{steps:,.0f}" if steps is not None else "not reached"
    ev = got.get("eval_success")
    final = r["final_eval"]
    final = ", ".join(f"{v:.3f}" for v in final) if isinstance(final, list) else (
        f"{final:.3f}" if final is not None else "-")
    return (f"| {r['stage']} | {at} | {got.get('wall_s', '-')} | {'-' if ev is None else f'{ev:.3f}'} | "
            f"{final} | {r['compile_s']} |")


if __name__ == "__main__":
    main()
