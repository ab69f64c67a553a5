"""Environment throughput, side by side in one run: our Door-Key and Search-and-Rescue vs the anchors.

Envs (``--envs``, any subset, in this order):

* ``doorkey`` / ``search_rescue``: ours (``envs_jax.gridworld``), default one-hot observation
  (uint8 [10, 10, 16] / [14, 14, 17]), gymnax-API auto-resetting ``step``.
* ``navix``: ``Navix-DoorKey-8x8-v0`` (navix; symbolic uint8 [8, 8, 3] full-grid observation, its own
  auto-reset, which regenerates the random layout).
* ``gymnax``: gymnax's ``FourRooms-misc`` (13 x 13) with ``use_visual_obs=True`` (float32 [13, 13, 2]
  grid image; gymnax has no MiniGrid-like env), gymnax's generic auto-reset ``step``.
  ``gymnax_coords`` is the same env with its default 4-number coordinate observation.
* MiniGrid (``--minigrid-steps 0`` skips it): gymnasium ``MiniGrid-DoorKey-8x8-v0`` (default 7x7x3
  partial observation), one env stepped in a Python loop, reset on episode end, random actions drawn
  before the timed loop.

Every JAX env runs the same harness: random actions, the observation computed every step and carried
(so XLA must materialise it), one ``jit`` of a ``lax.scan`` over time of ``vmap`` over the batch, the
batch split over all host devices on CPU (one XLA device per core) and a per-env checksum of rewards and
episode ends (no cross-device reduction per step). Per step and env, a counter-based hash of (seed, step,
env) gives the action and the env's step key (a raw uint32[2] key; see ``random_words``). Every setting
is compiled first, then all are timed in ``--runs`` (>= 3) interleaved rounds (round i: MiniGrid's i-th
run, then each JAX setting's i-th run, each >= ``--min-seconds``), so load changes on a shared machine hit
all of them alike. Reported: median steps/s, compile time separately, and the ratios ours / each anchor at
the same batch (and ours / MiniGrid, also round by round).

    python bench/env_throughput.py --json bench/env_throughput.json          # CPU default (minutes)
    python bench/env_throughput.py --large                                   # + 2^14 .. 2^18
    python bench/env_throughput.py --ci                                      # < 30 s smoke run
    python bench/env_throughput.py --batch-sizes 65536,262144,1048576 --minigrid-steps 0   # GPU

navix's package ``__init__`` imports its training code (distrax, rlax, wandb); the environments need
none of it, so when that import fails the training modules are stubbed out (see ``import_navix``).
``main(argv)`` returns the result dict; its ``rows`` are one row per (env, batch) with ``steps_per_s``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# One XLA CPU device per core, so the env batch is split over all cores (set before jax is imported).
os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._common import cpu_name  # noqa: E402

OURS = ("doorkey", "search_rescue")
ANCHORS = ("navix", "gymnax", "gymnax_coords")
ENVS = OURS + ANCHORS
DEFAULT_ENVS = ("doorkey", "search_rescue", "navix", "gymnax")
CPU_BATCHES = (1, 64, 256, 1024, 4096)
LARGE_BATCHES = (16384, 65536, 262144)
CI_BATCHES = (64,)
CI_ENVS = ("doorkey", "search_rescue", "gymnax")  # navix compiles for ~30 s on a 2-core CPU


def import_navix():
    """``import navix``; if its training-side imports (distrax, rlax, wandb, matplotlib) are missing, stub
    the modules that pull them in (``navix.agents``, ``navix.experiment``, ``navix.benchmarks``): the
    environments never use them."""
    try:
        import navix

        return navix
    except ImportError:
        import types

        for name in [m for m in sys.modules if m == "navix" or m.startswith("navix.")]:
            del sys.modules[name]
        for name in ("navix.agents", "navix.experiment", "navix.benchmarks"):
            stub = types.ModuleType(name)
            stub.__getattr__ = lambda attr: None  # any name imported from the stub is None
            stub.__path__ = []
            sys.modules[name] = stub
        import navix

        return navix


# ------------------------------------------------------------------------------------ env adapters
class Adapter:
    """One env behind the common harness: ``init(keys) -> carry`` and ``step(carry, keys, actions)``
    returning ``(carry, reward, done)``; the carry holds the observation, so it is computed every step."""

    name: str
    obs: str
    num_actions: int
    init: Callable[[jax.Array], Any]
    step: Callable[[Any, jax.Array, jax.Array], tuple[Any, jax.Array, jax.Array]]


def gymnax_adapter(env: Any, params: Any, name: str, obs: str) -> Adapter:
    a = Adapter()
    a.name, a.obs, a.num_actions = name, obs, int(env.num_actions)

    def init(keys):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        return state, obs

    def step(carry, keys, actions):
        state, _ = carry
        obs, state, reward, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            keys, state, actions, params
        )
        return (state, obs), reward, jnp.logical_or(term, trunc)

    a.init, a.step = init, step
    return a


def make_adapter(name: str, obs_impl: str = "auto") -> Adapter:
    if name == "doorkey":
        from envs_jax.gridworld.doorkey import DoorKey

        env = DoorKey(obs_impl=obs_impl)
        return gymnax_adapter(env, env.default_params, "doorkey", "onehot uint8 [10,10,16]")
    if name == "search_rescue":
        from envs_jax.gridworld.search_rescue import SearchRescue

        env = SearchRescue(obs_impl=obs_impl)
        return gymnax_adapter(env, env.default_params, "search_rescue", "onehot uint8 [14,14,17]")
    if name in ("gymnax", "gymnax_coords"):
        from gymnax.environments.misc.rooms import FourRooms

        visual = name == "gymnax"
        env = FourRooms(use_visual_obs=visual)
        obs = "visual float32 [13,13,2]" if visual else "coordinates int32 [4]"
        return gymnax_adapter(env, env.default_params, f"{name} FourRooms-misc", obs)
    if name == "navix":
        nx = import_navix()
        env = nx.make("Navix-DoorKey-8x8-v0")
        a = Adapter()
        a.name, a.obs, a.num_actions = "navix Navix-DoorKey-8x8-v0", "symbolic uint8 [8,8,3]", 6

        def init(keys):
            return jax.vmap(env.reset)(keys)

        def step(ts, keys, actions):
            ts = jax.vmap(env.step)(ts, actions)
            return ts, ts.reward, ts.step_type > 0

        a.init, a.step = init, step
        return a
    raise ValueError(f"unknown env {name!r}; allowed: {', '.join(ENVS)}")


# ----------------------------------------------------------------------------------------- harness
def fmix32(x: jax.Array) -> jax.Array:
    """murmur3's 32-bit finaliser: a cheap bijective integer hash with full avalanche."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def random_words(seed: jax.Array, t: jax.Array, batch: int) -> tuple[jax.Array, jax.Array]:
    """Counter-based random numbers for step ``t`` of every env: (keys uint32[B, 2], actions' bits uint32[B]).

    Hashes of (seed, step, env index). A threefry call per step (``jax.random.bits``) is, on CPU, a rolled
    while loop whose fixed cost per step was as large as the whole Door-Key step at batch 1024.
    """
    idx = jnp.arange(batch, dtype=jnp.uint32)
    base = fmix32(idx * jnp.uint32(0x9E3779B9) + t.astype(jnp.uint32) * jnp.uint32(0x632BE5AB) + seed)
    keys = jnp.stack([fmix32(base ^ jnp.uint32(0x68E31DA4)), fmix32(base ^ jnp.uint32(0xB5297A4D))], axis=1)
    return keys, fmix32(base ^ jnp.uint32(0x1B56C4E9))


def make_rollout(adapter: Adapter, batch: int, steps: int):
    """jit(scan of ``steps`` steps of ``batch`` envs); returns (fn, make_keys). See the module docstring."""
    devices = jax.devices()
    shard = None
    if len(devices) > 1 and batch % len(devices) == 0:
        mesh = jax.sharding.Mesh(np.array(devices), ("b",))
        shard = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("b"))
    n_act = adapter.num_actions

    def rollout(env_keys, key):
        carry = adapter.init(env_keys)
        seed = jax.random.bits(key, (), jnp.uint32)

        def body(c, t):
            carry, acc = c
            keys, bits = random_words(seed, t, batch)
            actions = (((bits >> 8) * n_act) >> 24).astype(jnp.int32)  # uniform in [0, n_act)
            carry, reward, done = adapter.step(carry, keys, actions)
            return (carry, acc + reward.astype(jnp.float32) + done), None

        (carry, acc), _ = jax.lax.scan(body, (carry, jnp.zeros(batch, jnp.float32)), jnp.arange(steps))
        return acc, carry

    def make_keys(seed: int):
        keys = jax.random.split(jax.random.PRNGKey(seed), batch)
        return jax.device_put(keys, shard) if shard is not None else keys

    fn = jax.jit(rollout, out_shardings=shard) if shard is not None else jax.jit(rollout)
    return fn, make_keys


class JaxSetting:
    """One compiled (env, batch): ``prepare`` compiles, warms up and sizes a timed run; ``run_once`` times it."""

    def __init__(self, adapter: Adapter, batch: int, steps: int, min_seconds: float):
        self.adapter, self.batch, self.steps = adapter, batch, steps
        fn, self.make_keys = make_rollout(adapter, batch, steps)
        key = jax.random.PRNGKey(0)
        t0 = time.perf_counter()
        self.compiled = fn.lower(self.make_keys(0), key).compile()
        self.compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(self.compiled(self.make_keys(0), key))  # warm-up
        self.reps = max(1, int(np.ceil(min_seconds / max(time.perf_counter() - t0, 1e-6))))
        self.rates: list[float] = []

    def run_once(self) -> float:
        i = len(self.rates)
        keys = [self.make_keys(1000 * i + r + 1) for r in range(self.reps)]
        jax.block_until_ready(keys)
        t0 = time.perf_counter()
        for r in range(self.reps):
            out = self.compiled(keys[r], jax.random.PRNGKey(i * self.reps + r))
        jax.block_until_ready(out)
        self.rates.append(self.batch * self.steps * self.reps / (time.perf_counter() - t0))
        return self.rates[-1]

    def row(self) -> dict:
        return {"env": self.adapter.name, "obs": self.adapter.obs, "batch": self.batch, "scan_steps": self.steps,
                "calls_per_run": self.reps, "compile_s": self.compile_s,
                "steps_per_s": statistics.median(self.rates), "runs": list(self.rates)}


class MiniGridSetting:
    """gymnasium MiniGrid-DoorKey-8x8-v0, one env in a Python loop; ``run_once`` times ``steps`` steps."""

    def __init__(self, steps: int):
        import gymnasium as gym
        import minigrid  # noqa: F401  (registers the MiniGrid-* ids)

        self.version = getattr(minigrid, "__version__", "?")
        self.env = gym.make("MiniGrid-DoorKey-8x8-v0")
        self.rng = np.random.default_rng(0)
        self.env.reset(seed=0)
        self.steps, self.rates = steps, []

    def run_once(self) -> float:
        actions = self.rng.integers(0, self.env.action_space.n, self.steps)  # drawn before the timed loop
        t0 = time.perf_counter()
        for a in actions:
            _, _, term, trunc, _ = self.env.step(int(a))
            if term or trunc:
                self.env.reset()
        self.rates.append(self.steps / (time.perf_counter() - t0))
        return self.rates[-1]

    def row(self) -> dict:
        return {"env": "MiniGrid-DoorKey-8x8-v0", "version": self.version, "batch": 1,
                "obs": "partial uint8 [7,7,3]", "steps_per_run": self.steps,
                "steps_per_s": statistics.median(self.rates), "runs": list(self.rates)}


# ------------------------------------------------------------------------------------------- main
def _ints(text: str) -> list[int]:
    return [int(float(s)) for s in text.replace(" ", ",").split(",") if s.strip()]


def _strs(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def table(result: dict) -> str:
    """Markdown table: one line per batch, steps/s of every env, ratios ours / anchors."""
    rows = [r for r in result["rows"] if "steps_per_s" in r]
    mg = result.get("minigrid") or {}
    mg_rate = mg.get("steps_per_s", float("nan"))
    envs = list(dict.fromkeys(r["key"] for r in rows))
    ours = [e for e in envs if e.split("[")[0] in OURS]
    anchors = [e for e in envs if e.split("[")[0] in ANCHORS]
    head = ["batch"] + [f"{e} steps/s" for e in envs]
    ratio_cols = [(o, a) for o in ours for a in anchors]
    head += [f"{o} / {a}" for o, a in ratio_cols]
    if mg_rate == mg_rate:
        head += [f"{o} / MiniGrid" for o in ours]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---:" for _ in head) + "|"]
    by = {(r["key"], r["batch"]): r for r in rows}
    for b in sorted({r["batch"] for r in rows}):
        cells = [f"{b:,}"]
        for e in envs:
            r = by.get((e, b))
            cells.append(f"{r['steps_per_s']:,.0f}" if r else "-")
        for o, a in ratio_cols:
            ro, ra = by.get((o, b)), by.get((a, b))
            cells.append(f"{ro['steps_per_s'] / ra['steps_per_s']:.1f}x" if ro and ra else "-")
        if mg_rate == mg_rate:
            for o in ours:
                ro = by.get((o, b))
                cells.append(f"{ro['steps_per_s'] / mg_rate:,.0f}x" if ro else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def compile_table(result: dict) -> str:
    """Markdown table of compile seconds, one line per batch, one column per env."""
    rows = [r for r in result["rows"] if "compile_s" in r]
    envs = list(dict.fromkeys(r["key"] for r in rows))
    by = {(r["key"], r["batch"]): r for r in rows}
    lines = ["| batch | " + " | ".join(envs) + " |", "|" + "|".join("---:" for _ in range(len(envs) + 1)) + "|"]
    for b in sorted({r["batch"] for r in rows}):
        cells = [f"{by[(e, b)]['compile_s']:.2f}" if (e, b) in by else "-" for e in envs]
        lines.append(f"| {b:,} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default=None,
                    help=f"subset of {','.join(ENVS)} (default {','.join(DEFAULT_ENVS)}; --ci: {','.join(CI_ENVS)})")
    ap.add_argument("--batch-sizes", default=None, help=f"comma list (default {CPU_BATCHES}; --large adds more)")
    ap.add_argument("--large", action="store_true", help=f"also batch sizes {LARGE_BATCHES} (slow on CPU)")
    ap.add_argument("--obs-impl", default="auto",
                    help="our one-hot implementation(s): auto, words, compare (comma list: one row each)")
    ap.add_argument("--runs", type=int, default=3, help="timed runs per setting (median reported, >= 3)")
    ap.add_argument("--total-steps", type=int, default=1_000_000,
                    help="env steps per compiled call (scan length = total / batch, clamped to [64, 20000])")
    ap.add_argument("--min-seconds", type=float, default=0.5, help="each timed run repeats the call this long")
    ap.add_argument("--minigrid-steps", type=int, default=20_000, help="steps per timed MiniGrid run (0: skip)")
    ap.add_argument("--ci", action="store_true", help="smoke size: batch 64, short runs, no navix; < 30 s on CPU")
    ap.add_argument("--deadline", type=float, default=None,
                    help="seconds: start no new (env, batch) setting after this much wall time (rest: skipped)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here (rewritten after every row)")
    args = ap.parse_args(argv)
    if args.runs < 3:
        ap.error("--runs must be >= 3 (the median of at least three runs is reported)")
    envs = _strs(args.envs) if args.envs else list(CI_ENVS if args.ci else DEFAULT_ENVS)
    bad = [e for e in envs if e not in ENVS]
    if bad:
        ap.error(f"unknown env(s) {', '.join(bad)}; allowed: {', '.join(ENVS)}")
    impls = _strs(args.obs_impl)
    from envs_jax.gridworld.grid import OBS_IMPLS

    if any(i not in OBS_IMPLS for i in impls):
        ap.error(f"--obs-impl must be from {', '.join(OBS_IMPLS)}")
    if args.ci:
        batches = list(CI_BATCHES) if args.batch_sizes is None else _ints(args.batch_sizes)
        args.total_steps, args.min_seconds, args.minigrid_steps = 12_800, 0.05, min(args.minigrid_steps, 2_000)
        lo, hi = 64, 400
    else:
        batches = list(CPU_BATCHES) if args.batch_sizes is None else _ints(args.batch_sizes)
        if args.large:
            batches += [b for b in LARGE_BATCHES if b not in batches]
        lo, hi = 64, 20_000
    if any(b < 1 for b in batches):
        ap.error("--batch-sizes must be positive")

    dev = jax.devices()[0]
    result: dict[str, Any] = {
        "bench": "env",
        "machine": {"cpu": cpu_name(), "cores": os.cpu_count(), "platform": platform.platform(),
                    "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "devices": len(jax.devices())},
        "date": datetime.date.today().isoformat(),
        "jax": jax.__version__, "backend": jax.default_backend(),
        "config": {"envs": envs, "batches": batches, "obs_impl": impls, "runs": args.runs,
                   "total_steps": args.total_steps, "min_seconds": args.min_seconds, "ci": args.ci},
        "minigrid": None, "rows": [], "skipped": {}, "complete": False,
    }

    def flush():
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.json.with_suffix(args.json.suffix + ".tmp")
            tmp.write_text(json.dumps(result, indent=1, default=float))
            os.replace(tmp, args.json)

    print(f"{result['machine']['cpu']}, {result['machine']['cores']} cores, {result['machine']['device']} x "
          f"{result['machine']['devices']}, jax {jax.__version__}, {result['date']}", flush=True)
    mg_rate = float("nan")
    # 1) build and compile every setting; 2) time them in interleaved rounds (round i: MiniGrid's i-th run,
    # then every JAX setting's i-th run), so load changes on a shared machine hit all of them alike.
    minigrid = None
    if args.minigrid_steps > 0:
        try:
            minigrid = MiniGridSetting(args.minigrid_steps)
        except ImportError as e:  # e.g. an accelerator box without minigrid
            result["skipped"]["minigrid"] = f"not installed ({e})"
            print(f"MiniGrid skipped: {e}", flush=True)
    settings: list[tuple[str, str, JaxSetting]] = []
    t_start = time.perf_counter()
    for name in envs:
        for impl in impls if name in OURS else ["auto"]:
            key = name if name not in OURS or len(impls) == 1 else f"{name}[{impl}]"
            try:
                adapter = make_adapter(name, impl)
            except Exception as e:  # noqa: BLE001  (an anchor not installed, or not importable with this jax)
                result["skipped"][name] = f"{type(e).__name__}: {str(e)[:300]}"
                print(f"{name} skipped: {type(e).__name__}: {e}", flush=True)
                flush()
                break
            for b in batches:
                if args.deadline is not None and time.perf_counter() - t_start > args.deadline:
                    result["skipped"][f"{key}@{b}"] = f"--deadline {args.deadline:g} s reached"
                    continue
                steps = min(hi, max(lo, args.total_steps // b))
                try:
                    s = JaxSetting(adapter, b, steps, args.min_seconds)
                except Exception as e:  # noqa: BLE001  (e.g. out of memory at the largest batch: keep going)
                    result["skipped"][f"{key}@{b}"] = f"{type(e).__name__}: {str(e)[:300]}"
                    print(f"{key} batch {b} failed: {type(e).__name__}: {str(e)[:300]}", flush=True)
                    flush()
                    continue
                settings.append((key, impl, s))
                print(f"  compiled {key:22s} batch {b:>8,}: {s.compile_s:6.2f} s, {s.reps} call(s) of {steps} steps "
                      f"per timed run", flush=True)
    for i in range(args.runs):
        if minigrid is not None:
            minigrid.run_once()
        for key, _, s in settings:
            try:
                s.run_once()
            except Exception as e:  # noqa: BLE001
                result["skipped"][f"{key}@{s.batch}"] = f"{type(e).__name__}: {str(e)[:300]}"
        done = [(k, im, s) for k, im, s in settings if len(s.rates) == i + 1]
        result["minigrid"] = minigrid.row() if minigrid is not None else None
        mg_rate = (result["minigrid"] or {}).get("steps_per_s", float("nan"))
        result["rows"] = []
        for key, impl, s in done:
            r = s.row()
            r["key"], r["obs_impl"] = key, impl if key.split("[")[0] in OURS else None
            r["ratio_vs_minigrid"] = r["steps_per_s"] / mg_rate
            if minigrid is not None:  # the same ratio round by round (both timed back to back)
                r["ratio_vs_minigrid_rounds"] = [x / y for x, y in zip(s.rates, minigrid.rates, strict=False)]
            result["rows"].append(r)
        result["rounds"] = i + 1
        flush()
        print(f"round {i + 1}/{args.runs}: " + (f"MiniGrid {minigrid.rates[-1]:,.0f}; " if minigrid else "")
              + "; ".join(f"{k}@{s.batch} {s.rates[-1]:,.0f}" for k, _, s in done), flush=True)

    # ours / anchor ratios at the same batch, stored on our rows
    by = {(r["key"], r["batch"]): r for r in result["rows"]}
    for r in result["rows"]:
        if r["key"].split("[")[0] in OURS:
            for a in ANCHORS:
                ra = by.get((a, r["batch"]))
                if ra:
                    r[f"ratio_vs_{a}"] = r["steps_per_s"] / ra["steps_per_s"]
    result["table"] = table(result)
    result["compile_table"] = compile_table(result)
    result["complete"] = True
    flush()
    print()
    if result["minigrid"]:
        print(f"MiniGrid-DoorKey-8x8-v0 (minigrid {result['minigrid']['version']}, 1 env, Python loop): "
              f"{mg_rate:,.0f} steps/s")
    print(result["table"], flush=True)
    print("\ncompile seconds\n" + result["compile_table"], flush=True)
    for k, v in result["skipped"].items():
        print(f"skipped {k}: {v}")
    return result


if __name__ == "__main__":
    main()
