"""What the DiRL collapse scripts share (``dirl_collapse.py``, ``dirl_collapse_zoom.py``, ``dirl_spike_replay.py``,
the sessions' ``dirl_diag.py``): the DiRL row's program at the device call's settings, its state restored from a
row checkpoint, and a replica of one of its iterations' update."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from envs_jax.registry import make
from lsts_jax import experiment
from lsts_jax import teacher as teacher_lib
from lsts_jax.checkpoint import RunCheckpointer
from lsts_jax.cli import build_parser, table_plan
from lsts_jax.curricula.common import rollout
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import make_context


def build_dirl(overrides: list[str], dirl_envs: int) -> tuple[Any, Any]:
    """(run, config) of ``lsts table --env doorkey --preset quick --algos dirl --dirl-envs N --set ...``."""
    targs = build_parser().parse_args(["table", "--env", "doorkey", "--preset", "quick", "--algos", "dirl",
                                       "--dirl-envs", str(dirl_envs), *(f"--set={kv}" for kv in overrides)])
    _, _, settings = table_plan(targs)
    env, params = make("doorkey")
    return experiment.build("dirl", settings, env, params, parse_spec(env.default_spec))


def restore_row(run: Any, seeds: list[int], checkpoint_dir: str) -> Any:
    """The seed-stacked state of a DiRL row that ``lsts table`` checkpointed in ``checkpoint_dir``."""
    state = jax.jit(jax.vmap(run._init))(jnp.stack([jax.random.PRNGKey(s) for s in seeds]))
    restored = RunCheckpointer(checkpoint_dir).restore(state)
    if restored is None:
        raise SystemExit(f"no row checkpoint under {checkpoint_dir} (checkpoints are not committed)")
    return restored[0]


def replicate_update(run: Any, cfg: Any, s: Any) -> tuple[Any, jax.Array, Any, dict[str, jax.Array]]:
    """(traj [T, B], last_value, new learner state, update metrics) of the iteration ``run._iteration(s)``
    would take: the same keys, context, trainable edges, rollout and focus update (traceable)."""
    _, k_roll, k_upd = jax.random.split(s.key, 3)
    ctx = make_context(s.teacher, run.arrays, run._target(s.teacher, s.edge_interactions))
    trainable = s.teacher.status == teacher_lib.ACTIVE
    _, traj, _, last_value = rollout(run.learner, run.task_env, s.learner.params, s.envs, ctx, k_roll,
                                     cfg.ppo.num_steps, trainable=trainable)
    new, metrics = run.learner.update(s.learner, traj, last_value, k_upd, focus=run._focus(s.teacher))
    return traj, last_value, new, metrics


def edge_kl(run: Any, old_params: Any, new_params: Any, traj: Any, edge: int) -> tuple[jax.Array, jax.Array]:
    """(KL(old || new) per sample [T*B], exact over the actions; weights [T*B] of ``edge``'s learning samples)."""
    obs = traj.obs.reshape((-1,) + traj.obs.shape[2:])
    e = traj.edge.reshape(-1)
    w = (traj.learn & (traj.edge == edge)).reshape(-1).astype(jnp.float32)
    return run.learner.action_kl(old_params, new_params, obs, e), w
