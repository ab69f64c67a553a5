"""Time to PandaPush 0.9 on one machine: panda-gym + SB3's tuned TQC against our DDPG + HER push config.

The anchor is what issue 5 compares with: panda-gym's PandaPush-v3 (PyBullet) trained by rl-baselines3-zoo's
tuned TQC (``her-defaults``: HER 'future' k = 4, batch 2048, gamma 0.95, lr 1e-3, tau 0.05, 512 x 3 networks,
2 critics, one gradient step per env step), which needs about 1e6 env steps to solve Push. Training that to
the end takes days on a small CPU, so both sides are timed at their steady training rate on this machine:

* ``sb3``: env steps per second of ``TQC.learn`` after ``learning_starts`` (env step + HER storage + one
  gradient step each), and the same before it (env and storage only);
* ``ours``: env steps per second of whole DDPG + HER cycles of ``panda_bench.PUSH`` (304 episodes of 50 steps,
  640 updates of 4,864) after its compile; on a CPU the envs run under ``lax.map`` (``env_batch=map``: XLA:CPU
  runs vmapped MJX slowly), the same algorithm.

Time to 0.9 = the env steps each needs (SB3: the ~1e6 its users report; ours: the 7.6e5 measured on an
H100 (bench/RESULTS.md, Panda), which do not depend on the device) / its rate here. torch and our JAX stack live in
different environments, so the SB3 side runs in ``--sb3-python`` (a Python with torch, stable-baselines3,
sb3-contrib, panda-gym and pybullet installed) as a subprocess::

    python bench/sb3_push_anchor.py --sb3-python PATH/TO/SB3/python --json sb3_push_anchor.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

OURS_STEPS_TO_09 = 7.6e5  # panda_bench.PUSH on an H100: both seeds >= 0.9 (bench/RESULTS.md, Panda)
SB3_STEPS_TO_09 = 1.0e6  # panda-gym + rl-zoo TQC, as its users report it (issue 5)


def sb3_rate(steps: int, learning_starts: int, seed: int = 0) -> dict:
    """TQC with rl-zoo's her-defaults on PandaPush-v3: env steps/s without and with its gradient steps."""
    import gymnasium as gym
    import panda_gym
    import sb3_contrib
    import stable_baselines3
    import torch
    from sb3_contrib import TQC
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        """perf_counter at the first step, at learning_starts and at the last step."""

        def __init__(self) -> None:
            super().__init__()
            self.marks: dict[int, float] = {}

        def _on_step(self) -> bool:
            if self.num_timesteps in (1, learning_starts, learning_starts + steps):
                self.marks[self.num_timesteps] = time.perf_counter()
            return True

    env = gym.make("PandaPush-v3")
    model = TQC(
        "MultiInputPolicy", env, buffer_size=1_000_000, batch_size=2048, gamma=0.95, learning_rate=1e-3,
        tau=0.05, learning_starts=learning_starts, train_freq=1, gradient_steps=1,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(goal_selection_strategy="future", n_sampled_goal=4),
        policy_kwargs=dict(net_arch=[512, 512, 512], n_critics=2), device="cpu", seed=seed, verbose=0,
    )
    clock = Clock()
    model.learn(total_timesteps=learning_starts + steps, callback=clock)
    m = clock.marks
    collect = (learning_starts - 1) / (m[learning_starts] - m[1])
    train = steps / (m[learning_starts + steps] - m[learning_starts])
    env.close()
    return {
        "side": "sb3",
        "algo": "TQC (sb3-contrib), rl-zoo her-defaults",
        "env": "PandaPush-v3 (panda-gym, PyBullet, 20 x 2 ms substeps)",
        "versions": {"torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__,
                     "sb3_contrib": sb3_contrib.__version__, "panda_gym": panda_gym.__version__},
        "torch_threads": torch.get_num_threads(),
        "timed_steps": steps,
        "learning_starts": learning_starts,
        "env_steps_per_s_no_updates": collect,
        "env_steps_per_s": train,
        "updates_per_env_step": 1.0,
        "steps_to_0.9": SB3_STEPS_TO_09,
        "steps_to_0.9_source": "~1e6, as panda-gym + SB3 users report it (issue 5); not run to the end here",
    }


def ours_rate(cycles: int, env_batch: str | None) -> dict:
    """Whole DDPG + HER cycles of panda_bench's PUSH config on this machine (median of ``cycles`` calls)."""
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from dataclasses import replace
    from statistics import median

    import jax

    from bench.panda_bench import PUSH
    from envs_jax.panda.push import PandaPush
    from lsts_jax.agents.ddpg_her import make_trainer

    if env_batch is None:
        env_batch = "map" if jax.default_backend() == "cpu" else "vmap"
    cfg = replace(PUSH, eval_envs=0, env_batch=env_batch)
    env = PandaPush()
    tr = make_trainer(env, cfg)
    t = time.perf_counter()
    carry = jax.block_until_ready(tr.init(jax.random.PRNGKey(0)))
    carry, m = tr.run(carry, 1)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t
    times = []
    for _ in range(cycles):
        t = time.perf_counter()
        carry, m = tr.run(carry, 1)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t)
        print(f"  ours: one cycle in {times[-1]:.1f}s", flush=True)
    per_cycle = cfg.num_envs * env.episode_length
    return {
        "side": "ours",
        "algo": "DDPG + HER (lsts_jax.agents.ddpg_her), bench/panda_bench.py's PUSH",
        "env": f"PandaPush (MJX, {env.n_substeps} substeps of {1000 * env.mj_model.opt.timestep:g} ms)",
        "device": str(jax.devices()[0].device_kind),
        "jax": jax.__version__,
        "env_batch": env_batch,
        "config": {"num_envs": cfg.num_envs, "n_batches": cfg.n_batches, "batch_size": cfg.batch_size,
                   "target_every": cfg.target_every, "gamma": cfg.gamma},
        "compile_s": round(compile_s, 1),
        "cycle_s": times,
        "env_steps_per_s": per_cycle / median(times),
        "updates_per_env_step": cfg.n_batches / per_cycle,
        "steps_to_0.9": OURS_STEPS_TO_09,
        "steps_to_0.9_source": "panda_bench.PUSH on an H100 (bench/RESULTS.md, Panda): both seeds >= 0.9 at 7.6e5",
    }


def table(rows: list[dict]) -> str:
    lines = ["| side | env steps/s here (training) | updates per env step | env steps to 0.9 | time to 0.9 here |",
             "|---|---|---|---|---|"]
    for r in rows:
        t = r["steps_to_0.9"] / r["env_steps_per_s"]
        r["time_to_0.9_s"] = t
        lines.append(f"| {r['side']} | {r['env_steps_per_s']:,.1f} | {r['updates_per_env_step']:.3f} | "
                     f"{r['steps_to_0.9']:.2g} | {t:,.0f} s ({t / 3600:.1f} h) |")
    if len(rows) == 2:
        lines.append(f"\nours / sb3, time to 0.9 on this machine: "
                     f"{rows[0]['time_to_0.9_s'] / rows[1]['time_to_0.9_s']:.0f}x less for ours")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--side", choices=("both", "sb3", "ours"), default="both")
    p.add_argument("--sb3-python", default=sys.executable,
                   help="a Python with torch, stable-baselines3, sb3-contrib, panda-gym, pybullet")
    p.add_argument("--sb3-steps", type=int, default=200, help="timed env steps with a gradient step each")
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument("--cycles", type=int, default=3, help="timed DDPG + HER cycles of ours (median)")
    p.add_argument("--env-batch", choices=("vmap", "map"), default=None, help="ours: default map on a CPU")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.sb3_steps < 1 or a.learning_starts < 2 or a.cycles < 1:
        p.error("--sb3-steps and --cycles must be >= 1, --learning-starts >= 2")
    rows = []
    if a.side in ("both", "sb3"):
        if a.side == "sb3":
            rows.append(sb3_rate(a.sb3_steps, a.learning_starts))
        else:
            with tempfile.TemporaryDirectory() as d:
                out = os.path.join(d, "sb3.json")
                cmd = [a.sb3_python, os.path.abspath(__file__), "--side", "sb3", "--sb3-steps", str(a.sb3_steps),
                       "--learning-starts", str(a.learning_starts), "--json", out]
                try:
                    proc = subprocess.run(cmd, capture_output=True, text=True)
                except OSError as e:
                    raise SystemExit(f"--sb3-python {a.sb3_python}: cannot run it ({e})") from None
                if proc.returncode != 0:
                    tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
                    raise SystemExit(f"the SB3 side failed in {a.sb3_python} (--sb3-python: a Python with torch, "
                                     f"stable-baselines3, sb3-contrib, panda-gym and pybullet): " + " / ".join(tail))
                with open(out) as f:
                    rows.extend(json.load(f)["rows"])
        print(f"  sb3: {rows[0]['env_steps_per_s']:.2f} env steps/s with updates, "
              f"{rows[0]['env_steps_per_s_no_updates']:.0f} without", flush=True)
    if a.side in ("both", "ours"):
        rows.append(ours_rate(a.cycles, a.env_batch))
    print(table(rows))
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            json.dump({"rows": rows, "args": vars(a), "machine": os.uname().machine, "cpus": os.cpu_count()}, f,
                      indent=1)
    return rows


if __name__ == "__main__":
    main()
