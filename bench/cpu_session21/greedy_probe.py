"""Session 21: where does the greedy (argmax) policy chain fail on Door-Key? Train one main-job seed, then trace
four greedy chain episodes (agent position and heading per step). Usage (repo root):
``python bench/cpu_session21/greedy_probe.py``."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from envs_jax.registry import make  # noqa: E402
from lsts_jax.config import preset  # noqa: E402
from lsts_jax.curricula.lsts import make_run  # noqa: E402
from lsts_jax.evaluate import chain_episode  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402
from lsts_jax.train import train  # noqa: E402


def main() -> None:
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    cfg = preset("quick", "doorkey")
    summary, host = train(env, params, "doorkey", spec, cfg, seeds=[0], progress=False, return_state=True,
                          checkpoint=False)
    seed = summary["seeds"][0]
    print("sampled success", seed["success_rate"], "greedy success", seed["success_rate_greedy"], seed["path"])
    learner = make_run(cfg, env, params, spec).learner
    p, t = (jax.tree.map(lambda x: x[0], tree) for tree in (host.learner.params, host.teacher))
    arrays = spec.arrays_for(env.propositions)
    for k in range(4):
        ep = chain_episode(env, params, arrays, cfg.task, learner, p, t, jax.random.PRNGKey(k), greedy=True)
        n = int(ep.length)
        pos, heading = np.asarray(ep.states.agent_pos), np.asarray(ep.states.agent_dir)
        print(f"episode {k}: length {n}, accepted {bool(ep.accepted)}, edges {sorted(set(np.asarray(ep.edge[:n])))}")
        print("  (x, y, heading) of the first 12 steps:",
              [(int(pos[i][0]), int(pos[i][1]), int(heading[i])) for i in range(min(n, 12))],
              f"... step {n - 1}: {(int(pos[n - 1][0]), int(pos[n - 1][1]), int(heading[n - 1]))}")


if __name__ == "__main__":
    main()
