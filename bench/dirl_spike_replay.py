"""Replay one DiRL collapse from the iteration before it, under PPO variants, from the same state.

``bench/dirl_collapse_zoom.py`` showed the collapse is one PPO update: after ~1e6 steps of a converged,
near-deterministic edge (approximate KL per update ~1e-8), a single update moves the policy by KL ~3.
This script runs the program (default config plus ``--base`` overrides) to that iteration (the first whose
update has KL > ``--spike-kl`` on the watched edge), then continues the SAME state for ``--iterations``
iterations with each variant (``--variant NAME:KEY=VALUE,...``, lsts table --set overrides that keep the
state's shapes) and prints the spike update's KL, the largest per-update KL after it and the edge's windowed
success along the way.
Since session 20 PPO's default has the update rollback on (ppo.rollback_kl = 0.3); the session 17-18
runs had it off: add --base ppo.rollback_kl=none to reproduce them.
Usage: python bench/dirl_spike_replay.py --seed 1 --edge 1 --from-chunk 14 \\
           --variant default: --variant kl:ppo.target_kl=0.02 --variant lr:ppo.lr=2.5e-4
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._dirl import build_dirl, edge_kl, replicate_update  # noqa: E402
from lsts_jax import teacher as teacher_lib  # noqa: E402


def kl_probe(run, cfg, edge: int):
    """jit(state -> KL of this iteration's update on ``edge``'s samples), same keys as ``_iteration``."""

    @jax.jit
    def probe(s):
        traj, _, new, _ = replicate_update(run, cfg, s)
        kl, w = edge_kl(run, s.learner.params, new.params, traj, edge)
        return jnp.sum(kl * w) / jnp.maximum(jnp.sum(w), 1.0)

    return probe


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--edge", type=int, default=1)
    ap.add_argument("--dirl-envs", type=int, default=128)
    ap.add_argument("--from-chunk", type=int, default=14)
    ap.add_argument("--search", type=int, default=200, help="iterations to search for the spike")
    ap.add_argument("--spike-kl", type=float, default=0.1)
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...")
    ap.add_argument("--base", action="append", default=[], metavar="KEY=VALUE",
                    help="override of the run that is searched for the spike (variants add theirs to it)")
    a = ap.parse_args()
    run, cfg = build_dirl(a.base, a.dirl_envs)
    state = jax.jit(run._init)(jax.random.PRNGKey(a.seed))
    chunk, it, probe = jax.jit(run._chunk), jax.jit(run._iteration), kl_probe(run, cfg, a.edge)
    for _ in range(a.from_chunk):
        state = chunk(state)
    for i in range(a.search):
        kl = float(probe(state))
        if kl > a.spike_kl:
            print(f"spike: iteration {i} after chunk {a.from_chunk}, edge {a.edge} at "
                  f"{int(state.edge_interactions[a.edge]):,d} learning steps, base {a.base} update KL {kl:.3g}",
                  flush=True)
            break
        state = it(state)
    else:
        print(f"no update with KL > {a.spike_kl} in {a.search} iterations")
        return
    spike_state = state
    for spec in a.variant or ["default:"]:
        name, _, kvs = spec.partition(":")
        vrun, vcfg = build_dirl(a.base + [kv for kv in kvs.split(",") if kv], a.dirl_envs)
        vit, vprobe = jax.jit(vrun._iteration), kl_probe(vrun, vcfg, a.edge)
        s, kls, srs, t0 = spike_state, [], [], time.time()
        for _ in range(a.iterations):
            kls.append(float(vprobe(s)))
            s = vit(s)
            srs.append(float(teacher_lib.success_rate(s.teacher, vcfg.teacher)[a.edge]))
        kls, srs = np.array(kls), np.array(srs)
        print(f"{name:12s} spike-update KL {kls[0]:.3g}  max KL after {kls[1:].max():.3g}  "
              f"success min {srs.min():.2f} final {srs[-1]:.2f}  at iterations 10/50/100/last "
              f"{srs[min(9, len(srs) - 1)]:.2f} {srs[min(49, len(srs) - 1)]:.2f} {srs[min(99, len(srs) - 1)]:.2f} "
              f"{srs[-1]:.2f}  ({time.time() - t0:.0f}s)", flush=True)


if __name__ == "__main__":
    main()
