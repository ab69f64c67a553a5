"""Training throughput on Door-Key: our LSTS learner vs a PureJaxRL-style single-task PPO, env steps/s.

* ``ours``: the real LSTS program, ``jit(vmap(LSTSRun.chunk))`` exactly as ``lsts train`` runs it (edge
  tasks, teacher bookkeeping, PPO over the stack of E = 5 edge policies, masked per-edge update), for
  ``--iters`` PPO iterations per call, seeds vmapped.
* ``anchor``: PureJaxRL's PPO written out compactly below (one network, no edge axis, no teacher), on the
  raw Door-Key env with gymnax auto-reset and the same one-hot observation, the same network module as one
  of our edges, the same num_envs / num_steps / epochs / minibatches, seeds vmapped the same way.

env steps/s = seeds * num_envs * num_steps * iterations / seconds (median of ``--runs`` timed calls after
one warm-up call; the ahead-of-time compile is timed separately). The programs of one size (ours, the
anchor, the ablations) are timed in turns, so a slow spell of a shared machine hits all of them alike.
Prints a table, writes JSON after each group (``--json``).

    python -m bench.run train                                   # CPU default (small)
    python -m bench.run train --ci                              # < 30 s smoke
    python -m bench.run train --nets mlp --num-envs 256,1024,4096,16384 --json $OUT/train.json   # GPU
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402
from flax import struct  # noqa: E402

from bench._common import Report, csv_ints, csv_strs, median, print_table  # noqa: E402
from envs_jax import make  # noqa: E402
from lsts_jax.agents.networks import make_network  # noqa: E402
from lsts_jax.agents.ppo import PPOConfig  # noqa: E402
from lsts_jax.compile_cache import compiler_options  # noqa: E402
from lsts_jax.config import apply_overrides, parse_set_args, preset  # noqa: E402
from lsts_jax.curricula.lsts import make_run  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402

NET_PRESET = {"mlp": "quick", "paper": "paper"}  # which preset's network (and minibatch count) a net uses
LEARNERS = ("ours", "anchor")

#: ``--ablate``: extra rows of ours with one piece of the edge-task machinery switched off, to attribute the
#: gap to the anchor. Each changes results (it is a measurement of cost, not a faster equivalent).
ABLATIONS: dict[str, dict[str, str]] = {
    "no_rollback": {"ppo.rollback_kl": "none"},  # no rollback-KL check (its two extra forward passes)
    "no_greedy": {"greedy_fraction": "0"},  # no greedy share (one sampling path for every env)
    "completion": {"window_order": "completion", "confirm_learned": "false"},  # the ring only, no cohorts
    "no_avoid": {"task.avoid_other_edges": "false"},  # the edge test without the other out-edges
    "select": {"ppo.network.edge_apply": "select"},  # every edge's network on the batch, then select
    "fused": {"ppo.network.edge_apply": "fused"},  # select with one first-layer matmul (auto's GPU MLP mode)
    "present": {"ppo.network.edge_apply": "present"},  # one network per edge present (auto's choice on a CPU)
    "flat_adam": {"ppo.flat_adam": "true"},  # Adam's moments as one flat vector per edge (round-off only)
}
ABLATIONS["lean"] = {k: v for name in ("no_rollback", "no_greedy", "completion", "no_avoid")
                     for k, v in ABLATIONS[name].items()}


# ------------------------------------------------------------------------------ configuration
def lsts_config(net: str, num_envs: int, num_steps: int, iters: int, overrides: dict[str, str]):
    """The preset of ``net`` with the bench's batch shape; a budget no short run reaches."""
    cfg = preset(NET_PRESET[net], "doorkey")
    over = {"ppo.num_envs": str(num_envs), "ppo.num_steps": str(num_steps), "chunk_iterations": str(iters),
            "budget": str(2**31 - 1)} | overrides
    return apply_overrides(cfg, over)


# ------------------------------------------------------------------------------ ours
class Ours:
    """The LSTS program of ``lsts train``, one chunk of ``iters`` PPO iterations per call."""

    name = "ours"

    def __init__(self, net: str, num_envs: int, num_steps: int, iters: int, overrides: dict[str, str]):
        self.env, self.env_params = make("doorkey")
        self.spec = parse_spec(self.env.default_spec)
        self.config = lsts_config(net, num_envs, num_steps, iters, overrides)
        self.ppo = self.config.ppo
        self.run = make_run(self.config, self.env, self.env_params, self.spec)
        self.num_edges = self.run.num_edges
        self.init = jax.jit(jax.vmap(self.run.init))
        self.step = jax.jit(jax.vmap(self.run.chunk))

    @staticmethod
    def steps_done(state: Any) -> int:
        return int(jnp.sum(state.interactions))


# ------------------------------------------------------------------------------ the anchor
@struct.dataclass
class AnchorTransition:
    done: jax.Array
    action: jax.Array
    value: jax.Array
    reward: jax.Array
    log_prob: jax.Array
    obs: jax.Array


@struct.dataclass
class AnchorState:
    params: Any
    opt_state: Any
    env_state: Any
    obs: jax.Array
    key: jax.Array
    steps: jax.Array  # int32: env steps taken


class Anchor:
    """PureJaxRL's ``make_train`` (ppo.py), minus logging: rollout scan, GAE, epochs of shuffled minibatches."""

    name = "anchor"
    num_edges = 1

    def __init__(self, net: str, num_envs: int, num_steps: int, iters: int, overrides: dict[str, str]):
        self.env, self.env_params = make("doorkey")
        ppo: PPOConfig = lsts_config(net, num_envs, num_steps, iters, overrides).ppo
        self.ppo, self.iters = ppo, iters
        self.network = make_network(ppo.network, self.env.num_actions)
        self.tx = optax.chain(optax.clip_by_global_norm(ppo.max_grad_norm), optax.adam(ppo.lr, eps=1e-5))
        self.init = jax.jit(jax.vmap(self._init))
        self.step = jax.jit(jax.vmap(self._run))

    # pieces (also cost-analysed one by one in bench/roofline.py)
    def act(self, params, obs, key):
        logits, value = self.network.apply(params, obs)
        action = jax.random.categorical(key, logits)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], -1)[:, 0]
        return action, log_prob, value

    def env_step(self, keys, env_state, action):
        obs, env_state, reward, term, trunc, _ = jax.vmap(self.env.step, in_axes=(0, 0, 0, None))(
            keys, env_state, action, self.env_params
        )
        return obs, env_state, reward, term | trunc

    def loss(self, params, traj: AnchorTransition, gae, targets):
        c = self.ppo
        logits, value = self.network.apply(params, traj.obs)
        logp_all = jax.nn.log_softmax(logits)
        log_prob = jnp.take_along_axis(logp_all, traj.action[:, None], -1)[:, 0]
        value_pred_clipped = traj.value + (value - traj.value).clip(-c.clip_eps, c.clip_eps)
        value_loss = 0.5 * jnp.maximum(jnp.square(value - targets), jnp.square(value_pred_clipped - targets)).mean()
        ratio = jnp.exp(log_prob - traj.log_prob)
        gae = (gae - gae.mean()) / (gae.std() + 1e-8)
        loss_actor = -jnp.minimum(ratio * gae, jnp.clip(ratio, 1.0 - c.clip_eps, 1.0 + c.clip_eps) * gae).mean()
        entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, -1).mean()
        return loss_actor + c.vf_coef * value_loss - c.ent_coef * entropy

    def minibatch_step(self, train, batch):
        params, opt_state = train
        traj, adv, targets = batch
        grads = jax.grad(self.loss)(params, traj, adv, targets)
        updates, opt_state = self.tx.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), None

    # the program
    def _init(self, key):
        k_net, k_env, key = jax.random.split(key, 3)
        obs, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(k_env, self.ppo.num_envs), self.env_params
        )
        params = self.network.init(k_net, obs[:1])
        return AnchorState(params=params, opt_state=self.tx.init(params), env_state=env_state, obs=obs, key=key,
                           steps=jnp.zeros((), jnp.int32))

    def _update_step(self, s: AnchorState, _):
        c = self.ppo

        def env_step(carry, _):
            env_state, obs, key = carry
            key, k_act, k_step = jax.random.split(key, 3)
            action, log_prob, value = self.act(s.params, obs, k_act)
            obs2, env_state, reward, done = self.env_step(jax.random.split(k_step, c.num_envs), env_state, action)
            return (env_state, obs2, key), AnchorTransition(done, action, value, reward, log_prob, obs)

        (env_state, obs, key), traj = jax.lax.scan(env_step, (s.env_state, s.obs, s.key), None, c.num_steps)
        _, last_val = self.network.apply(s.params, obs)

        def gae_step(carry, tr):
            gae, next_value = carry
            delta = tr.reward + c.gamma * next_value * (1 - tr.done) - tr.value
            gae = delta + c.gamma * c.gae_lambda * (1 - tr.done) * gae
            return (gae, tr.value), gae

        _, adv = jax.lax.scan(gae_step, (jnp.zeros_like(last_val), last_val), traj, reverse=True)
        targets = adv + traj.value

        def epoch(carry, _):
            train, key = carry
            key, k = jax.random.split(key)
            n = c.num_envs * c.num_steps
            perm = jax.random.permutation(k, n)
            batch = jax.tree.map(lambda x: x.reshape((n,) + x.shape[2:])[perm], (traj, adv, targets))
            mbs = jax.tree.map(lambda x: x.reshape((c.num_minibatches, -1) + x.shape[1:]), batch)
            train, _ = jax.lax.scan(self.minibatch_step, train, mbs)
            return (train, key), None

        ((params, opt_state), key), _ = jax.lax.scan(epoch, ((s.params, s.opt_state), key), None, c.update_epochs)
        return AnchorState(params=params, opt_state=opt_state, env_state=env_state, obs=obs, key=key,
                           steps=s.steps + c.num_envs * c.num_steps), None

    def _run(self, s: AnchorState) -> AnchorState:
        return jax.lax.scan(self._update_step, s, None, self.iters)[0]

    @staticmethod
    def steps_done(state: AnchorState) -> int:
        return int(jnp.sum(state.steps))


BUILDERS = {"ours": Ours, "anchor": Anchor}


# ------------------------------------------------------------------------------ measurement
def prepare(learner: str, net: str, num_envs: int, seeds: int, num_steps: int, iters: int,
            overrides: dict[str, str]) -> dict[str, Any]:
    """Build the program and compile it ahead of time (init and step); thread-safe, for parallel compiles."""
    t0 = time.perf_counter()
    prog = BUILDERS[learner.split(":")[0]](net, num_envs, num_steps, iters, overrides)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    init = prog.init.lower(keys).compile(compiler_options())
    state_shape = jax.eval_shape(prog.init, keys)
    t1 = time.perf_counter()
    step = prog.step.lower(state_shape).compile(compiler_options())  # as `lsts train` compiles
    t2 = time.perf_counter()
    return {"prog": prog, "keys": keys, "init": init, "step": step, "build_s": t1 - t0, "compile_s": t2 - t1,
            "args": (learner, net, num_envs, seeds, num_steps, iters, overrides)}


def time_prepared(p: dict[str, Any], runs: int) -> dict[str, Any]:
    """One warm-up call, then ``runs`` timed calls of the compiled step; returns one result row."""
    return time_interleaved([p], runs)[0]


def time_interleaved(group: list[dict[str, Any]], runs: int) -> list[dict[str, Any]]:
    """Warm every program of ``group`` up, then time them in turns (A B C A B C ...), ``runs`` calls each.

    Taking turns spreads a slow spell of a shared machine over every program of the group instead of one,
    so the ratios of a group are measured under the same conditions. Returns one result row per program.
    """
    states = []
    for p in group:
        state = jax.block_until_ready(p["init"](p["keys"]))
        states.append(jax.block_until_ready(p["step"](state)))  # warm-up
    rates: list[list[float]] = [[] for _ in group]
    secs: list[list[float]] = [[] for _ in group]
    for _ in range(runs):
        for i, p in enumerate(group):
            before = p["prog"].steps_done(states[i])
            t = time.perf_counter()
            states[i] = jax.block_until_ready(p["step"](states[i]))
            dt = time.perf_counter() - t
            secs[i].append(dt)
            rates[i].append((p["prog"].steps_done(states[i]) - before) / dt)
    return [_row(p, r, s) for p, r, s in zip(group, rates, secs, strict=True)]


def _row(p: dict[str, Any], rates: list[float], secs: list[float]) -> dict[str, Any]:
    learner, net, num_envs, seeds, num_steps, iters, overrides = p["args"]
    prog = p["prog"]
    ppo = prog.ppo
    return {
        "learner": learner, "net": net, "num_envs": num_envs, "seeds": seeds, "num_steps": num_steps,
        "update_epochs": ppo.update_epochs, "num_minibatches": ppo.num_minibatches, "edges": prog.num_edges,
        "train_edges": getattr(getattr(prog, "config", None), "train_edges", "all") if learner != "anchor" else "-",
        "iters_per_call": iters, "steps_per_call": int(seeds * num_envs * num_steps * iters),
        "compile_s": round(p["compile_s"], 2), "build_s": round(p["build_s"], 2),
        "steps_per_s": median(rates), "runs_steps_per_s": rates, "runs_s": secs, "overrides": overrides,
    }


def measure(learner: str, net: str, num_envs: int, seeds: int, num_steps: int, iters: int, runs: int,
            overrides: dict[str, str]) -> dict[str, Any]:
    """Compile (timed), one warm-up call, then ``runs`` timed calls; returns one result row."""
    return time_prepared(prepare(learner, net, num_envs, seeds, num_steps, iters, overrides), runs)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nets", default="mlp,paper", help="mlp (quick preset's) and/or paper (appendix E)")
    ap.add_argument("--num-envs", default="32,128", help="comma list, envs per seed")
    ap.add_argument("--paper-num-envs", default=None, help="num_envs for the paper net (default: --num-envs)")
    ap.add_argument("--seeds", default="2", help="seeds vmapped in one program (a list, 1,8: one row each)")
    ap.add_argument("--num-steps", type=int, default=32)
    ap.add_argument("--iters", type=int, default=4, help="PPO iterations per timed call")
    ap.add_argument("--runs", type=int, default=3, help="timed calls (median reported, >= 3)")
    ap.add_argument("--learners", default="ours,anchor")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="LSTS config override for ours (and the PPO shape of both), e.g. train_edges=current")
    ap.add_argument("--ablate", default="", help=f"comma list of extra ours rows: {', '.join(ABLATIONS)} "
                    "(each switches one piece off or another implementation on; 'lean': all four of no_rollback, "
                    "no_greedy, completion, no_avoid)")
    ap.add_argument("--compile-workers", type=int, default=1,
                    help="> 1: compile every configuration first, in this many threads, then time them one by one")
    ap.add_argument("--ci", action="store_true", help="CPU smoke size: mlp, 16 envs, 1 seed, 2 iterations")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.ci:
        a.nets, a.num_envs, a.seeds, a.iters, a.num_steps = "mlp", "16", "1", 2, 16
    if a.runs < 3:
        ap.error("--runs must be >= 3 (medians of at least 3 runs are reported)")
    learners = csv_strs(a.learners)
    bad = [x for x in learners if x not in LEARNERS]
    if bad:
        ap.error(f"--learners: unknown {bad}; allowed {LEARNERS}")
    overrides = parse_set_args(a.set)
    ablations = csv_strs(a.ablate) if a.ablate else []
    bad = [x for x in ablations if x not in ABLATIONS]
    if bad:
        ap.error(f"--ablate: unknown {bad}; allowed {', '.join(ABLATIONS)}")
    report = Report("train_throughput", a.json, vars(a))
    m = report.data["machine"]
    print(f"{m['device']} ({m['cpu']}, {m['cores']} cores), jax {m['jax']}, {m['date']}", flush=True)
    configs = []
    for net in csv_strs(a.nets):
        sizes = csv_ints(a.paper_num_envs) if (net == "paper" and a.paper_num_envs) else csv_ints(a.num_envs)
        for n in sizes:
            for seeds in csv_ints(a.seeds):
                for learner in learners:
                    configs.append((learner, net, n, seeds, a.num_steps, a.iters, overrides))
                for name in ablations if "ours" in learners else []:
                    configs.append((f"ours:{name}", net, n, seeds, a.num_steps, a.iters,
                                    overrides | ABLATIONS[name]))
    groups: dict[tuple, list[tuple]] = {}  # (net, num_envs, seeds): ours, the anchor and the ablations
    for c in configs:
        groups.setdefault((c[1], c[2], c[3]), []).append(c)
    if a.compile_workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        t = time.perf_counter()
        with ThreadPoolExecutor(a.compile_workers) as pool:
            futures = {k: [pool.submit(prepare, *c) for c in cs] for k, cs in groups.items()}
            prepared = {k: [f.result() for f in fs] for k, fs in futures.items()}
        report.set("parallel_compile_wall_s", time.perf_counter() - t)
        print(f"compiled {len(configs)} programs in {time.perf_counter() - t:.1f} s ({a.compile_workers} threads)",
              flush=True)
        todo = iter(prepared.values())
    else:
        todo = ([prepare(*c) for c in cs] for cs in groups.values())
    rows = []
    for group in todo:  # one group's programs are timed in turns
        timed = time_interleaved(group, a.runs)
        for p in group:
            p.clear()  # free the compiled programs and their buffers
        anchor = next((r for r in timed if r["learner"] == "anchor"), None)
        for r in timed:
            r["compile_parallel"] = a.compile_workers > 1
            r["timing"] = "interleaved"
            if anchor is not None:
                r["ratio_vs_anchor"] = r["steps_per_s"] / anchor["steps_per_s"]
                # the median over the turns of this call's rate / the anchor's call beside it (less noisy)
                r["ratio_vs_anchor_paired"] = median([x / y for x, y in zip(
                    r["runs_steps_per_s"], anchor["runs_steps_per_s"], strict=True)])
            rows.append(r)
            report.add(r)
    report.flush()
    print()
    print_table(rows, [("learner", "learner"), ("net", "net"), ("num_envs", "num_envs"), ("seeds", "seeds"),
                       ("edges", "E"), ("train_edges", "trained"), ("steps_per_s", "env steps/s (median)"),
                       ("compile_s", "compile s"), ("ratio_vs_anchor", "ours / anchor")])
    report.finish()
    return rows


if __name__ == "__main__":
    main()
