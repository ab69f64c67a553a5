"""Session 21: does an LSTS key edge's slowness follow its critic's initial offset (value head at gain 1.0)?

For seeds 0-19 this builds the LSTS run at the old init (``ppo.network.value_init_gain=1.0``), reads each key
edge's mean initial value V0 over 64 start states, and sets it beside the interactions that edge took in the
gain-1.0 rows (session 19's ``table_lsts_rbexact`` for seeds 0-9, this session's ``table_lsts_v1_s10-19``).
Usage (repo root): ``python bench/cpu_session21/v0_corr.py``; output in ``v0_corr.log``.
"""

from __future__ import annotations

import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.stats import mannwhitneyu, spearmanr  # noqa: E402

from envs_jax.registry import make  # noqa: E402
from lsts_jax.config import apply_overrides, parse_set_args, preset  # noqa: E402
from lsts_jax.curricula.common import reset_batch  # noqa: E402
from lsts_jax.curricula.lsts import make_run  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402
from lsts_jax.tasks import make_context  # noqa: E402

ROWS = ("bench/cpu_session19/table_lsts_rbexact", "bench/cpu_session21/table_lsts_v1_s10-19")


def main() -> None:
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    cfg = apply_overrides(preset("quick", "doorkey"), parse_set_args(["ppo.network.value_init_gain=1.0"]))
    run = make_run(cfg, env, params, spec)
    seeds = list(range(20))
    state = jax.jit(jax.vmap(run._init))(jnp.stack([jax.random.PRNGKey(s) for s in seeds]))

    def v0(s, edge):
        ctx = make_context(s.teacher, run.arrays, edge)
        batch = reset_batch(run.task_env, jax.random.PRNGKey(0), ctx, 64)
        return run.learner.apply(s.learner.params, batch.obs, batch.state.exec_edge)[1].mean()

    V = np.asarray(jax.jit(jax.vmap(lambda s: jnp.stack([v0(s, jnp.int32(0)), v0(s, jnp.int32(1))])))(state))
    took = {}
    for row in ROWS:
        with open(os.path.join(ROOT, row, "results.json")) as f:
            for s in json.load(f)["results"]["lsts"]["seeds"]:
                took[s["seed"]] = s["edge_interactions"]
    for i, s in enumerate(seeds):
        print(f"seed {s:2d}  V0(Key1) {V[i, 0]:+.3f}  V0(Key2) {V[i, 1]:+.3f}  "
              f"Key1 {took[s][0] / 1e3:7.0f}k  Key2 {took[s][1] / 1e3:7.0f}k")
    v = np.concatenate([V[:, 0], V[:, 1]])
    n = np.array([took[s][0] for s in seeds] + [took[s][1] for s in seeds])
    print("spearman V0 vs edge interactions (40 key edges):", spearmanr(v, n))
    slow = n > 1.5e5
    print("slow key edges (>1.5e5):", slow.sum(), "V0 of slow:", np.round(v[slow], 3),
          "V0>0 fraction all:", (v > 0).mean())
    print("MWU V0 slow > fast:", mannwhitneyu(v[slow], v[~slow], alternative="greater"))


if __name__ == "__main__":
    main()
