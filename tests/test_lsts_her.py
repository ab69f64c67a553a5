"""LSTS with DDPG + HER edges (curricula.lsts_her): reach-avoid outcomes, counting, focus, CLI errors.

The curriculum's program is exercised on ``TwoPoints``, a two-object goal-conditioned toy with PandaPush2's
interface (fast to compile); MJX PandaPush2 is used for labels of hand-set states and in one slow smoke run.
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax.points import RADIUS, TwoPointGoals
from lsts_jax import policies
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents import chunk_metrics
from lsts_jax.agents.ddpg_her import DDPGHERConfig
from lsts_jax.cli import main
from lsts_jax.curricula import lsts_her
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import TaskConfig, node_seen_table, step_outcome

SPEC = "(p1 ; p2) | (p2 ; p1)"  # edges: 0 q0-p1->q1, 1 q0-p2->q3, 2 q1-p2->q2, 3 q3-p1->q4


class TwoPoints(TwoPointGoals):
    """Two 2-D points and their targets; the action (dx, dy, s) moves point 1 if s > 0 else point 2 by
    ``speed`` * (dx, dy). p_i: point i within 0.1 of target i. Reset: point 1 on its target (p1 holds
    after any first step: speed is small), point 2 far from its target, so runs are deterministic enough
    to count exactly. PandaPush2's goal-conditioned interface, 2-D goals per object."""

    action_size, episode_length = 3, 5
    speed = 0.002

    def reset(self, key):
        g = jax.random.uniform(key, (2, 2), minval=-0.5, maxval=0.5)
        return self.state(jnp.stack([g[0], g[1] + 0.6]), g)

    def step(self, s, a):
        p = s.obs[:4].reshape(2, 2)
        d = self.speed * jnp.clip(a[:2], -1.0, 1.0)
        p = jnp.where((a[2] > 0) == jnp.array([True, False])[:, None], p + d, p)
        return self.state(p, s.obs[8:12])


TINY = lsts_her.LSTSHERConfig(
    teacher=teacher_lib.TeacherConfig(episodes_per_step=4, window=4),
    task=TaskConfig(edge_budget=5),
    ddpg=DDPGHERConfig(hidden=(8,), batch_size=8, n_batches=2, num_envs=2, buffer_episodes=8, env_batch="vmap"),
    budget=10_000,
    chunk_iterations=1,
)


@pytest.fixture(scope="module")
def run():
    return lsts_her.make_run(TINY, TwoPoints(), None, parse_spec(SPEC))


def _learned(t, edges, arrays, cfg=TINY.teacher):
    for e in edges:
        t = teacher_lib.on_learned(t, jnp.int32(e), arrays, cfg)
    return t


def _changed(a, b):
    """bool[E]: which edges' learner leaves differ between learner states a and b."""
    leaves = list(zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))
    return np.array([[not np.array_equal(x[e], y[e]) for x, y in leaves] for e in range(4)]).any(1)


# ---- (a) edge-episode outcomes: reach-avoid of the second edges -------------------------------------
def test_second_edge_success_needs_the_first_cube_to_stay():
    spec = parse_spec(SPEC)
    arrays = spec.arrays_for(("p1", "p2"))
    cfg = teacher_lib.TeacherConfig()
    t = _learned(teacher_lib.init(arrays, cfg), [0], arrays)  # q0 -p1-> q1 learned
    seen = node_seen_table(t, arrays)
    np.testing.assert_array_equal(seen[1], [True, False])
    judge = jax.jit(step_outcome, static_argnums=(4, 5))
    cases = {  # labels (p1, p2) -> (success, failure) of edge 2 = q1 -p2-> q2, reach-avoid on
        (True, True): (True, False),
        (False, True): (False, True),  # p2 reached but cube 1 knocked off its target
        (False, False): (False, True),
        (True, False): (False, False),  # still going
    }
    for lab, want in cases.items():
        got = judge(arrays, seen, jnp.int32(2), jnp.array(lab), True, True)
        assert tuple(bool(x) for x in got) == want, lab
    # without hold_reached the spec's plain "later p2" suffices
    assert tuple(map(bool, judge(arrays, seen, jnp.int32(2), jnp.array([False, True]), True, False))) == (
        True, False)
    # first edges: the other out-edge of q0 triggering is a failure (reach-avoid), unless switched off
    assert tuple(map(bool, judge(arrays, seen, jnp.int32(0), jnp.array([False, True]), True, True))) == (
        False, True)
    assert tuple(map(bool, judge(arrays, seen, jnp.int32(0), jnp.array([False, True]), False, True))) == (
        False, False)
    assert tuple(map(bool, judge(arrays, seen, jnp.int32(0), jnp.array([True, True]), True, True))) == (
        True, False)


def test_second_edge_outcomes_on_hand_set_push2_states():
    """PandaPush2's own labels of hand-built states, judged for q3 -p1-> q4 (cube 2 placed first)."""
    from envs_jax.panda.push2 import PandaPush2

    env = PandaPush2()
    spec = parse_spec(SPEC)
    arrays = spec.arrays_for(env.propositions)
    t = _learned(teacher_lib.init(arrays, TINY.teacher), [1], arrays)  # q0 -p2-> q3 learned
    seen = node_seen_table(t, arrays)
    targets = jnp.array([[0.1, 0.1, 0.02], [-0.1, -0.1, 0.02]])
    cubes = jnp.array([
        [[0.1, 0.12, 0.02], [-0.1, -0.1, 0.02]],  # both placed: success
        [[0.1, 0.12, 0.02], [0.0, -0.1, 0.02]],  # cube 1 placed, cube 2 pushed off: failure
        [[0.0, 0.1, 0.02], [-0.1, -0.11, 0.02]],  # cube 2 still placed, cube 1 on its way: neither
    ])

    @jax.jit
    def outcomes(cubes):
        def one(c):
            lab = env.labels(env.reset_with(c, targets))
            return lab, step_outcome(arrays, seen, jnp.int32(3), lab, True, True)

        return jax.lax.map(one, cubes)

    labels, (succ, fail) = outcomes(cubes)
    np.testing.assert_array_equal(labels, [[True, True], [True, False], [False, True]])
    np.testing.assert_array_equal(succ, [True, False, False])
    np.testing.assert_array_equal(fail, [False, True, False])


# ---- (b) the jitted program: counting, focus, roll-in, evaluation ------------------------------------
def test_other_targets_skips_object_i_in_order():
    from envs_jax.core import other_targets

    d = jnp.arange(12.0).reshape(2, 6)  # two samples of three 2-D targets
    np.testing.assert_array_equal(other_targets(d, 0, 2), d[:, 2:])
    np.testing.assert_array_equal(other_targets(d, 1, 2), d[:, [0, 1, 4, 5]])
    np.testing.assert_array_equal(other_targets(d, jnp.array([2, 1]), 2), [[0, 1, 2, 3], [6, 7, 10, 11]])


def test_an_edge_policy_sees_the_other_targets(run):
    """edge_context (default): an edge of proposition i sees the env's observation and every other target
    (never relabelled), so a held edge's constraint on the placed point is a function of its input; the
    stored episodes and the roll-in see the same; off, the observation alone."""
    key = jax.random.PRNGKey(0)
    s = run._reset(jax.random.split(key, 3))
    pts, targets = s.obs[:, :4], s.obs[:, 8:12]
    assert (run.context_size, run.obs_size) == (2, 6)
    for prop, other in ((0, slice(2, 4)), (1, slice(0, 2))):
        o, _, dg = run._views(s, jnp.int32(prop))
        np.testing.assert_array_equal(o, jnp.concatenate([pts, targets[:, other]], -1))
        np.testing.assert_array_equal(dg, targets[:, 2 * prop: 2 * prop + 2])
    state = jax.jit(run.init)(key)
    c = run.collect(state.learner, state.teacher, jnp.int32(1), key)  # q0 -p2-> q3: context = target 1
    obs = np.asarray(c.episodes.obs)
    assert obs.shape == (TINY.ddpg.num_envs, TINY.task.edge_budget + 1, 6)
    np.testing.assert_array_equal(obs[..., 4:], np.broadcast_to(obs[:, :1, 4:], obs[..., 4:].shape))
    off = lsts_her.make_run(replace(TINY, edge_context=False), TwoPoints(), None, parse_spec(SPEC))
    assert (off.context_size, off.obs_size) == (0, 4)
    np.testing.assert_array_equal(off._views(s, jnp.int32(1))[0], pts)


def test_one_cycle_counts_and_trains_only_the_sampled_edge(run):
    s0 = jax.jit(run.init)(jax.random.PRNGKey(0))
    e = int(s0.cur_edge)
    assert e in (0, 1)
    s1 = jax.jit(run.chunk)(s0)
    assert int(s1.iteration) == 1
    T, M = TINY.task.edge_budget, TINY.ddpg.num_envs
    assert int(s1.rollin_interactions) == 0  # q0 edges: no roll-in
    assert int(s1.interactions) == M * T == int(s1.edge_interactions.sum()) + int(s1.rollin_interactions)
    assert int(s1.edge_interactions[e]) == M * T and int(s1.edge_episodes[e]) == M
    assert s1.buffer.size.tolist() == [M if i == e else 0 for i in range(4)]
    np.testing.assert_array_equal(_changed(s0.learner, s1.learner), np.arange(4) == e)
    assert s1.learner.updates.tolist() == [TINY.ddpg.n_batches if i == e else 0 for i in range(4)]
    # e = q0 -p1-> q1 succeeds at once (cube 1 starts on target); q0 -p2-> q3 cannot within 5 steps
    assert int(s1.teacher.hist_count[e]) == M
    np.testing.assert_array_equal(s1.teacher.hist[e, :M], [1.0 if e == 0 else 0.0] * M)
    # outcome counts: e1 fails by reach-avoid (p1 holds from the first step: q0's other out-edge)
    assert s1.edge_outcomes[e].tolist() == ([M, 0, 0, 0] if e == 0 else [0, M, 0, 0])
    # the chunk's learner metrics (metrics.csv): one cycle of the sampled edge, finite losses, none elsewhere
    assert s1.stats.count.tolist() == [1.0 if i == e else 0.0 for i in range(4)]
    means, _ = chunk_metrics.means(s1.stats)
    assert means["critic_loss"][e] >= 0 and np.isfinite([means[k][e] for k in chunk_metrics.DDPG_METRICS]).all()
    assert np.isnan(means["actor_loss"][1 - e])


def test_second_edge_rolls_in_with_the_learned_edge(run):
    arrays = run.arrays
    s = jax.jit(run.init)(jax.random.PRNGKey(1))
    s = s.replace(teacher=_learned(s.teacher, [0], arrays), cur_edge=jnp.int32(2))
    s2 = jax.jit(run.chunk)(s)
    T, M = TINY.task.edge_budget, TINY.ddpg.num_envs
    # roll-in: e0's deterministic policy, p1 holds after one step; then T steps of e2 (p2 is out of reach)
    assert int(s2.rollin_interactions) == M
    assert int(s2.edge_interactions[2]) == M * T and int(s2.edge_interactions.sum()) == M * T
    assert int(s2.interactions) == M * T + M
    assert int(s2.edge_episodes[2]) == M and float(s2.step_episodes[2]) == M
    np.testing.assert_array_equal(_changed(s.learner, s2.learner), np.arange(4) == 2)
    # the composed chain q0 -> q1 -> q2: rolls e0 (1 step), then e2 times out (T steps); spec not met
    t_done = _learned(s.teacher, [2], arrays)
    ev = jax.jit(run.evaluator(episodes=3))(s2.replace(teacher=t_done), jax.random.PRNGKey(2))
    assert float(ev.success_rate) == 0.0 and ev.path.tolist()[:2] == [0, 2]
    assert int(ev.interactions) == 3 * (1 + T)


def test_failed_rollin_is_a_failure_of_the_target_edge(run):
    """q3 -p1-> q4 after q0 -p2-> q3: the roll-in fails at its first step (p1 holds there, so q0's other
    out-edge triggers: reach-avoid); the episodes are failures of e3, e3's phase is skipped (no data, no
    steps), and only the roll-in steps are counted."""
    s = jax.jit(run.init)(jax.random.PRNGKey(3))
    s = s.replace(teacher=_learned(s.teacher, [1], run.arrays), cur_edge=jnp.int32(3))
    s2 = jax.jit(run.chunk)(s)
    M = TINY.ddpg.num_envs
    assert int(s2.rollin_interactions) == M and int(s2.interactions) == M
    assert int(s2.edge_interactions.sum()) == 0 and int(s2.buffer.size[3]) == 0
    assert int(s2.teacher.hist_count[3]) == M and float(s2.teacher.hist[3, :M].sum()) == 0.0
    assert s2.edge_outcomes[3].tolist() == [0, 0, 0, M] and int(s2.edge_outcomes.sum()) == M
    assert not _changed(s.learner, s2.learner).any()


def test_greedy_fraction_gives_the_teacher_only_deterministic_episodes():
    """greedy_fraction = 0.5 of 4 envs: the last 2 act deterministically and are the teacher's outcomes;
    all 4 are stored and counted. (Also ``avoid_reward=False``: the ring's keep mask stays all True.)"""
    from lsts_jax.agents import ddpg_her

    cfg = replace(TINY, greedy_fraction=0.5, avoid_reward=False, ddpg=replace(TINY.ddpg, num_envs=4, random_eps=1.0))
    r = lsts_her.make_run(cfg, TwoPoints(), None, parse_spec(SPEC))
    assert r.greedy_envs == 2
    s0 = jax.jit(r.init)(jax.random.PRNGKey(0))
    e = int(s0.cur_edge)
    s1 = jax.jit(r.chunk)(s0)
    T = TINY.task.edge_budget
    assert int(s1.edge_interactions[e]) == 4 * T and int(s1.buffer.size[e]) == 4
    assert int(s1.teacher.hist_count[e]) == 2 and float(s1.step_episodes[e]) == 2.0
    assert bool(s1.buffer.keep.all())  # avoid_reward=False: no keep mask (with it, e1 would store False)
    assert e == 1  # ... and e1 is the sampled edge, so the line above is not vacuous
    # the stored actions: deterministic for envs 2, 3; random (random_eps = 1) for envs 0, 1
    b = s1.buffer
    x = jnp.concatenate([b.obs[e, :4, :T], jnp.broadcast_to(b.goal[e, :4, None], (4, T, 2))], -1)
    pi = ddpg_her.policy(s0.learner, x.reshape(4 * T, -1), jnp.full(4 * T, e)).reshape(4, T, -1)
    np.testing.assert_allclose(b.act[e, 2:4], pi[2:4], atol=1e-6)
    assert not np.allclose(b.act[e, :2], pi[:2], atol=1e-3)
    with pytest.raises(ValueError, match="greedy_fraction"):
        lsts_her.LSTSHERConfig(greedy_fraction=1.5)
    assert lsts_her.make_run(replace(TINY, greedy_fraction=0.01), TwoPoints(), None, parse_spec(SPEC)).greedy_envs == 1


class FastTwoPoints(TwoPoints):
    """TwoPoints with steps of 0.05: a random action sequence can knock point 1 off its target (0.1) in
    two steps, yet one step never does (0.05 * sqrt(2) < 0.1), so e0's roll-in still succeeds at once."""

    speed = 0.05


def test_avoid_reward_stores_the_hold_constraint_and_the_outcomes_are_counted():
    """Edge 2 = q1 -p2-> q2 after q0 -p1-> q1, random actions: ``keep`` in e2's ring is exactly "point 1
    within 0.1 of target 1" per state (the HER reward is -1 where it is False), and the teacher's episodes
    are counted by outcome: broken where point 1 left first, time-outs otherwise (p2 is out of reach)."""
    M = 8
    cfg = replace(TINY, ddpg=replace(TINY.ddpg, num_envs=M, random_eps=1.0, buffer_episodes=M))
    r = lsts_her.make_run(cfg, FastTwoPoints(), None, parse_spec(SPEC))
    s = jax.jit(r.init)(jax.random.PRNGKey(4))
    s = s.replace(teacher=_learned(s.teacher, [0], r.arrays), cur_edge=jnp.int32(2))
    s2 = jax.jit(r.chunk)(s)
    assert int(s2.buffer.size[2]) == M and int(s2.rollin_interactions) == M
    # the targets of this cycle's resets (collect: reset key = first of split(k_roll, 3))
    k_roll = jax.random.split(s.key, 4)[1]
    starts = jax.vmap(FastTwoPoints().reset)(jax.random.split(jax.random.split(k_roll, 3)[0], M))
    target1 = np.asarray(starts.obs[:, 8:10])
    point1 = np.asarray(s2.buffer.obs[2, :, :, 0:2])  # [M, T+1, 2] from the rolled-in state on
    want = np.linalg.norm(point1 - target1[:, None], axis=-1) < RADIUS
    keep = np.asarray(s2.buffer.keep[2])
    np.testing.assert_array_equal(keep, want)
    assert keep[:, 0].all() and not keep.all()  # not vacuous: some episodes knock point 1 off
    broken = int((~keep[:, 1:]).any(1).sum())
    assert s2.edge_outcomes[2].tolist() == [0, broken, M - broken, 0]
    assert int(s2.edge_outcomes.sum()) == M


def test_policies_travel_without_the_replay_and_drive_the_same(run):
    """policies.to_bytes -> policies.restore into a fresh state of the same run: same actors, normalisers and
    teacher, so the chain drives the same; far smaller than the state; a mismatched run is refused.
    drive_trajectory takes drive's steps one by one."""
    s = jax.jit(run.chunk)(jax.jit(run.init)(jax.random.PRNGKey(0)))
    s = s.replace(teacher=_learned(s.teacher, [0, 2], run.arrays))  # a learned route q0 -> q1 -> q3
    data = policies.to_bytes(s)
    state_bytes = sum(x.nbytes for x in jax.tree.leaves(s))
    assert len(data) < state_bytes / 3
    fresh = jax.jit(run.init)(jax.random.PRNGKey(1))
    back = policies.restore(fresh, data)
    for a, b in ((back.learner.actor, s.learner.actor), (back.learner.actor_target, s.learner.actor),
                 (back.learner.obs_norm, s.learner.obs_norm), (back.teacher, s.teacher)):
        jax.tree.map(np.testing.assert_array_equal, a, b)
    key = jax.random.PRNGKey(3)
    states = run._reset(jax.random.split(key, 8))
    want = run.drive(s.learner, s.teacher, states, jnp.int32(3), key)
    got = run.drive(back.learner, back.teacher, states, jnp.int32(3), key)
    jax.tree.map(np.testing.assert_array_equal, got, want)
    other = run.drive(fresh.learner, s.teacher, states, jnp.int32(3), key)  # not vacuous: other policies differ
    assert not np.array_equal(np.asarray(other[0].obs), np.asarray(want[0].obs))
    two = jax.vmap(run.init)(jax.random.split(jax.random.PRNGKey(2), 2))  # a leading seed axis: other shapes
    with pytest.raises(ValueError, match="other shapes"):
        policies.restore(two, data)
    traj, node, status, length = run.drive_trajectory(s.learner, s.teacher, states, jnp.int32(3), key)
    final, reached, end_node, steps = want
    n = np.asarray(length)
    assert int(n.sum()) == int(steps) and (n >= 1).all()
    np.testing.assert_array_equal(np.asarray(status[-1] == 1), np.asarray(reached))
    np.testing.assert_array_equal(np.asarray(node[-1]), np.asarray(end_node))
    for m in range(8):  # each env's state after its length steps is drive's final state
        at = jax.tree.map(lambda x, m=m: x[n[m] - 1, m], traj)
        jax.tree.map(np.testing.assert_array_equal, at, jax.tree.map(lambda x, m=m: x[m], final))
        assert (np.asarray(status[: n[m] - 1, m]) == 0).all() and int(status[n[m] - 1, m]) != 0
    # an edge's own episode, step by step: p1 holds after any first step (edge 0 succeeds at once and stays
    # decided), p2 never does in T steps (edge 1 never succeeds)
    _, st0 = run.edge_trajectory(s.learner, s.teacher, states, jnp.int32(0), key)
    assert st0.shape == (TINY.task.edge_budget, 8) and (np.asarray(st0) == 1).all()
    _, st1 = run.edge_trajectory(s.learner, s.teacher, states, jnp.int32(1), key)
    assert not (np.asarray(st1) == 1).any() and (np.diff(np.asarray(st1), axis=0) >= 0).all()


@pytest.mark.slow  # ~56 s cold on the 2-core CPU (the vmapped init / chunk / evaluator compiles)
def test_train_driver_writes_the_summary(tmp_path):
    from lsts_jax.algorithms import make_algo
    from lsts_jax.driver import train

    algo = make_algo("lsts", replace(TINY, chunk_iterations=2), TwoPoints(), None, parse_spec(SPEC))
    summary = train(algo, env_name="two_points", seeds=[0, 1], out=str(tmp_path), eval_episodes=2, progress=False,
                    max_chunks=2, checkpoint=False)
    assert (tmp_path / "summary.json").exists() and (tmp_path / "curves.csv").exists()
    assert (tmp_path / "policies.msgpack").stat().st_size > 0
    from lsts_jax.playback import load_run

    saved = load_run(tmp_path, env=TwoPoints())  # the run back from its directory: the same evaluation
    main_ev, _ = saved.evaluate()
    assert [float(r) for r in main_ev.success_rate] == [s["success_rate"] for s in summary["seeds"]]
    ep = saved.episode(0, jax.random.PRNGKey(0))
    assert len(ep.states) == len(ep.nodes) >= 1
    ep = saved.episode(0, jax.random.PRNGKey(0), edge=0)  # edge 0 from q0: p1 holds after the first step
    assert ep.outcome == "success" and len(ep.states) == 2 and ep.nodes == [0, 1]
    counts = saved.edge_outcomes(0, episodes=4)  # edge 0 succeeds at once; edge 1 never in 5 steps
    assert counts[0] == {"success": 4, "broken": 0, "timeout": 0, "rollin_failed": 0}
    assert counts[1]["success"] == 0 and sum(counts[1].values()) == 4
    for s in summary["seeds"]:
        assert s["interactions"] == sum(s["edge_interactions"]) + s["rollin_interactions"] > 0
        assert s["eval_episodes"] == 2 and s["success_rate"] == s["success_rate_greedy"]
        assert len(s["edge_outcomes"]) == 4 and list(s["edge_outcomes"][0]) == list(lsts_her.OUTCOMES)
        assert sum(sum(o.values()) for o in s["edge_outcomes"]) == sum(s["edge_episodes"])
    assert summary["learner"] == "ddpg_her"
    with pytest.raises(ValueError, match="'lsts_ct' needs a LSTSConfig"):
        make_algo("lsts_ct", TINY, TwoPoints(), None, parse_spec(SPEC))


def test_config_and_spec_validation():
    with pytest.raises(ValueError, match="start='rollin'"):
        lsts_her.LSTSHERConfig(task=TaskConfig(start="reset"))
    with pytest.raises(ValueError, match="continue_tasks"):
        lsts_her.LSTSHERConfig(task=TaskConfig(continue_tasks=True))
    with pytest.raises(ValueError, match="exactly one positive proposition"):
        lsts_her.make_run(TINY, TwoPoints(), None, parse_spec("p1 & p2"))


# ---- (c) the command line ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args, needle",
    [
        (["--algo", "lsts_ct"], "not supported on panda_push2"),
        (["--set", "task.start=reset"], "task.start='reset' is not supported with DDPG + HER"),
        (["--set", "ddpg.nope=1"], "unknown config field 'ddpg.nope'"),
        (["--set", "ddpg.num_envs=0"], "ddpg.num_envs"),
        (["--spec", "p1 ; p3"], "cannot label 'p3'"),
        (["--spec", "p1 & p2"], "exactly one positive proposition"),
        (["--set", "greedy_fraction=2"], "greedy_fraction must be in [0, 1]"),
        (["--set", "ddpg.target_every=-1"], "ddpg.target_every must be an integer >= 0"),
        (["--env-set", "substeps=20"], "unknown option 'substeps' for environment 'panda_push2'; allowed"),
        (["--env-set", "n_substeps=two"], "n_substeps must be an integer"),
        (["--env-set", "n_substeps=0"], "n_substeps must be >= 1"),
        (["--env-set", "n_substeps"], "--env-set expects key=value"),
    ],
)
def test_cli_panda_bad_input_is_one_line(args, needle, capsys, tmp_path):
    code = main(["train", "--env", "panda_push2", "--out", str(tmp_path), "--no-progress", *args])
    err = capsys.readouterr().err
    assert code == 2, err
    assert needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_env_options_are_typed_from_the_constructor():
    """``--env-set`` text becomes the constructor's types (a None default takes its annotation's type)."""
    from lsts_jax.config import parse_env_options as parse_options

    assert parse_options("panda_push2", {"n_substeps": "20", "ik_damping": "0.1", "solver_iterations": "8"}) == {
        "n_substeps": 20, "ik_damping": 0.1, "solver_iterations": 8}
    assert parse_options("panda_push2", {"solver_iterations": "None"}) == {"solver_iterations": None}
    assert parse_options("doorkey", {"obs_mode": "minigrid", "max_steps_in_episode": "100"}) == {
        "obs_mode": "minigrid", "max_steps_in_episode": 100}
    with pytest.raises(ValueError, match="allowed"):
        parse_options("doorkey", {"n_substeps": "20"})


# ---- the real env, once (slow on CPU: two MJX step compiles in one program) -------------------------------
@pytest.mark.slow  # ~190 s cold on the 2-core CPU
def test_push2_program_smoke():
    from envs_jax.panda.push2 import PandaPush2

    cfg = replace(TINY, task=TaskConfig(edge_budget=3), ddpg=replace(TINY.ddpg, env_batch="map"))
    r = lsts_her.make_run(cfg, PandaPush2(), None, parse_spec(SPEC))
    s0 = jax.jit(r.init)(jax.random.PRNGKey(0))
    s1 = jax.jit(r.chunk)(s0)
    e = int(s0.cur_edge)
    assert int(s1.interactions) == 2 * 3 == int(s1.edge_interactions[e])
    np.testing.assert_array_equal(_changed(s0.learner, s1.learner), np.arange(4) == e)


def test_paper_preset_syncs_every_40_updates_and_gives_the_teacher_greedy_episodes():
    from lsts_jax.config import preset

    cfg = preset("paper", "panda_push2")
    assert cfg.greedy_fraction == 0.25 and cfg.ddpg.target_every == 40 == cfg.ddpg.n_batches


def test_cli_prints_the_edge_outcomes(capsys):
    from lsts_jax.cli import _print_final_table

    seed = {"seed": 0, "converged": False, "interactions": 10, "rollin_interactions": 2, "success_rate": 0.0,
            "success_rate_greedy": 0.0, "path": [], "learned_edges": [0], "discarded_edges": [],
            "edge_outcomes": [dict(zip(lsts_her.OUTCOMES, (5, 1, 2, 0), strict=True)),
                              dict(zip(lsts_her.OUTCOMES, (0, 3, 0, 4), strict=True))]}
    agg = {"converged_fraction": 0.0, "interactions_mean": 10, "interactions_std": 0, "success_mean": 0.0,
           "success_std": 0.0, "success_greedy_mean": 0.0}
    _print_final_table({"algo": "lsts", "env": "two_points", "spec": SPEC, "seeds": [seed], "aggregate": agg,
                        "compile_seconds": 1.0, "wall_seconds": 2.0, "device": "cpu",
                        "edges": ["q0->q1 p1", "q1->q2 p2"]})
    out = capsys.readouterr().out
    assert "seed 0 outcomes (success/broken/timeout/failed roll-in): q0->q1 p1 5/1/2/0, q1->q2 p2 0/3/0/4" in out


@pytest.mark.slow  # ~90 s on the 2-core CPU: two small LSTS + DDPG/HER runs to 6e4 interactions
def test_avoid_reward_teaches_the_second_edge_to_spare_the_placed_point(tmp_path):
    """The Detour toy of bench/avoid_reward_toy.py at a third of its budget: the straight path to target 2 drags
    point 1 off its target. Without avoid_reward the second edge's teacher window stays at 0 and most of
    its episodes end broken; with it the learner detours."""
    import csv
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.avoid_reward_toy import Detour, config
    from lsts_jax.algorithms import make_algo
    from lsts_jax.driver import train

    last = {}
    for avoid in (False, True):
        out = tmp_path / str(avoid)
        algo = make_algo("lsts", replace(config(60_000), avoid_reward=avoid), Detour(), None, parse_spec("p1 ; p2"))
        s = train(algo, env_name="detour", seeds=[0, 1], out=str(out), eval_episodes=50, progress=False,
                  checkpoint=False)
        with open(out / "curves.csv") as f:
            last[avoid] = {int(r["seed"]): float(r["success_rate"]) for r in csv.DictReader(f) if r["edge"] == "1"}
        broken = [x["edge_outcomes"][1]["broken"] / max(sum(x["edge_outcomes"][1].values()), 1) for x in s["seeds"]]
        if not avoid:
            assert min(broken) > 0.7, broken
    assert max(last[False].values()) <= 0.1, last
    assert min(last[True].values()) >= 0.5, last


@pytest.mark.slow
def test_avoid_reward_toy_script_runs(tmp_path):  # two small programs compile: about 40 s beside another test process
    """bench/avoid_reward_toy.py end to end at a tiny budget: one row per (setting, seed) with the second
    edge's outcome shares, and its JSON."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench import avoid_reward_toy

    rows = avoid_reward_toy.main(["--seeds", "1", "--budget", "400", "--no-edge-context",
                                  "--json", str(tmp_path / "a.json")])
    assert [r["avoid_reward"] for r in rows] == [False, True]
    assert all(r["interactions"] >= 400 for r in rows)
    for r in rows:  # the second edge's outcome shares: none yet, or summing to 1
        shares = sum(r[f"e1_{k}"] for k in ("success", "broken", "timeout", "rollin_failed"))
        assert (r["e1_episodes"] == 0 and shares == 0) or abs(shares - 1) < 1e-9, r
    saved = json.loads((tmp_path / "a.json").read_text())
    assert saved["edge_context"] is False and len(saved["rows"]) == 2
