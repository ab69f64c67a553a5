"""evaluate.chain_episode: the step-by-step episode of the policy chain (frames for animations)."""

from __future__ import annotations

import jax
import numpy as np

from envs_jax.gridworld import from_ascii, standing_on
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPO, PPOConfig
from lsts_jax.evaluate import chain_episode
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import TaskConfig


def test_chain_episode_frames_end_where_the_spec_first_holds():
    env = from_ascii("#####\n#A.G#\n#####", {"G": "goal"}, {"Goal": standing_on("goal")}, spec="Goal",
                     success="Goal")
    spec = parse_spec(env.default_spec)
    arrays = spec.arrays_for(env.propositions)
    tcfg = teacher_lib.TeacherConfig()
    teacher = teacher_lib.on_learned(teacher_lib.init(arrays, tcfg), 0, arrays, tcfg)  # the chain = edge 0
    assert bool(teacher.done)
    learner = PPO(PPOConfig(num_envs=2, num_steps=2, num_minibatches=1, network=NetworkConfig(hidden=8)),
                  env.num_actions, spec.num_edges)
    obs, _ = env.reset(jax.random.PRNGKey(0), env.default_params)
    params = learner.init(jax.random.PRNGKey(1), obs).params
    task = TaskConfig(edge_budget=60)
    run = jax.jit(lambda k: chain_episode(env, env.default_params, arrays, task, learner, params, teacher, k))
    labels = jax.jit(jax.vmap(env.labels))
    accepted = 0
    for seed in range(6):
        ep = jax.device_get(run(jax.random.PRNGKey(seed)))
        n = int(ep.length)
        assert 1 <= n <= 60
        assert tuple(np.asarray(ep.initial.agent_pos)) == env.start_pos
        assert (np.asarray(ep.edge[:n]) == 0).all()
        goal = np.asarray(labels(ep.states))[:, 0]
        if bool(ep.accepted):
            accepted += 1
            assert goal[n - 1] and not goal[: n - 1].any()  # the last frame is the first one on the goal
        else:
            assert n == 60 and not goal.any()
    assert accepted >= 1  # a random policy walks 2 cells east within 60 steps in some of the episodes
