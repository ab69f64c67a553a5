"""Zoom into one DiRL edge collapse iteration by iteration: what the PPO update does as the edge fails.

``bench/dirl_collapse.py`` shows when an edge collapses (chunk resolution). This script runs the same seed to
``--from-chunk`` chunks, then steps one iteration at a time and prints, for the watched edge, what that
iteration's rollout and PPO update looked like (an exact replica of ``DiRL._iteration``'s rollout and update,
same keys): the edge's learning samples, their raw advantage std (before the per-edge normalisation and its
floor), the update's entropy and KL (mean and max over the samples), Adam's gradient scale (RMS of
sqrt(nu_hat)) and step size (RMS of the Adam direction), the parameter change, and the policy after the update
on a fixed set of 16 observations (the first 16 envs' when the zoom starts: ``obs16``).
Since session 20 PPO's default has the update rollback on (ppo.rollback_kl = 0.3); the session 17-18
runs had it off: add --set ppo.rollback_kl=none to reproduce them.
Usage: python bench/dirl_collapse_zoom.py --seed 1 --edge 1 --from-chunk 14 --iterations 80
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._dirl import build_dirl, edge_kl, replicate_update  # noqa: E402
from lsts_jax import teacher as teacher_lib  # noqa: E402
from lsts_jax.agents.ppo import gae  # noqa: E402


def rms(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in leaves) / sum(x.size for x in leaves))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--edge", type=int, default=1, help="edge to watch (0 = Key1, 1 = Key2 on Door-Key)")
    ap.add_argument("--dirl-envs", type=int, default=128)
    ap.add_argument("--from-chunk", type=int, default=14)
    ap.add_argument("--iterations", type=int, default=80)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args()
    run, cfg = build_dirl(a.set, a.dirl_envs)
    learner, e = run.learner, a.edge
    state = jax.jit(run._init)(jax.random.PRNGKey(a.seed))
    chunk = jax.jit(run._chunk)
    for _ in range(a.from_chunk):
        state = chunk(state)
    obs0 = state.envs.obs[:16]
    actor = ("Dense_0", "Dense_1", "Dense_2")

    def edge_actor(tree):
        return {k: jax.tree.map(lambda x: x[e], tree["params"][k]) for k in actor}

    @jax.jit
    def diag(s):
        """The iteration's rollout and update, replicated with the same keys, and what they show."""
        traj, last_value, new, metrics = replicate_update(run, cfg, s)
        adv, _ = gae(traj.reward, traj.value, traj.done, last_value, cfg.ppo.gamma, cfg.ppo.gae_lambda)
        w = (traj.learn & (traj.edge == e)).astype(jnp.float32)
        n = jnp.sum(w)
        mean = jnp.sum(adv * w) / jnp.maximum(n, 1)
        std = jnp.sqrt(jnp.sum(jnp.square(adv - mean) * w) / jnp.maximum(n, 1))
        kl, wf = edge_kl(run, s.learner.params, new.params, traj, e)
        kl_e = jnp.sum(kl * wf) / jnp.maximum(n, 1)
        kl_max = jnp.max(jnp.where(wf > 0, kl, 0.0))
        adam = new.opt_state[1][0]  # chain(clip, adam) -> ScaleByAdamState
        count = adam.count[e].astype(jnp.float32)
        mu_hat = jax.tree.map(lambda m: m / (1 - 0.9**count), edge_actor(adam.mu))
        nu_hat = jax.tree.map(lambda v: v / (1 - 0.999**count), edge_actor(adam.nu))
        step = jax.tree.map(lambda m, v: m / (jnp.sqrt(v) + 1e-5), mu_hat, nu_hat)
        dparam = jax.tree.map(lambda x, y: x - y, edge_actor(new.params), edge_actor(s.learner.params))
        p0 = jax.nn.softmax(learner.apply(new.params, obs0, jnp.full(obs0.shape[0], e, jnp.int32))[0])
        ent0 = -jnp.sum(p0 * jnp.log(p0 + 1e-12), -1).mean()
        rew = jnp.sum(traj.reward * w) / jnp.maximum(jnp.sum(w * traj.done), 1)
        return dict(n=n, adv_std=std, kl=kl_e, kl_max=kl_max, ent=metrics["entropy"][e],
                    g=rms(jax.tree.map(jnp.sqrt, nu_hat)), step=rms(step), dp=rms(dparam), ent0=ent0,
                    pf=p0[:, 2].mean(), ret=rew)

    it = jax.jit(run._iteration)
    print("iter  edge_steps  success  samples  adv_std  kl_mean  kl_max  batch_ent  grad_rms  adam_step_rms  "
          "dparam_rms  ent@obs16  P(F)@obs16  return/episode")
    for i in range(a.iterations):
        d = jax.device_get(diag(state))
        state = it(state)
        sr = np.asarray(teacher_lib.success_rate(state.teacher, cfg.teacher))
        print(f"{i:4d}  {int(state.edge_interactions[e]):10,d}  {sr[e]:.2f}  {int(d['n']):6d}  {d['adv_std']:.4f}  "
              f"{d['kl']:.2e}  {d['kl_max']:.2e}  {d['ent']:.4f}  {d['g']:.2e}  {d['step']:.3f}  {d['dp']:.2e}  "
              f"{d['ent0']:.3f}  {d['pf']:.2f}  {d['ret']:.3f}", flush=True)


if __name__ == "__main__":
    main()
