"""Baselines: DiRL's Dijkstra, QRM's counterfactual targets, GSRS potentials, exact interaction counts."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax.registry import make
from lsts_jax import cohorts
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.algorithms import ALGOS, config_of
from lsts_jax.config import load_config
from lsts_jax.curricula import dirl, gsrs, qrm, scratch, tscl
from lsts_jax.curricula.base import SuccessEvaluation
from lsts_jax.evaluate import EvalResult
from lsts_jax.experiment import format_ttest, markdown_table, ttest
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import FullTaskEnv

TINY_PPO = PPOConfig(num_envs=4, num_steps=8, update_epochs=1, num_minibatches=1,
                     network=NetworkConfig(hidden=16))


@pytest.fixture(scope="module")
def doorkey():
    env, params = make("doorkey")
    return env, params, parse_spec(env.default_spec)


def _edge(spec, src, props):
    return next(i for i, (s, _, p) in enumerate(spec.edges) if s == src and p == frozenset(props))


# ------------------------------------------------------------------------------------------ DiRL
def test_dijkstra_picks_highest_product_path():
    spec = parse_spec("(a | b) ; c")  # q0 -a-> q1 -c-> q3, q0 -b-> q2 -c-> q3
    arr = spec.arrays
    order = jnp.asarray(dirl.topological_edge_order(spec))
    e_a, e_b = _edge(spec, 0, {"a"}), _edge(spec, 0, {"b"})
    e_ac = next(i for i, (s, _, _) in enumerate(spec.edges) if s == spec.edges[e_a][1])
    e_bc = next(i for i, (s, _, _) in enumerate(spec.edges) if s == spec.edges[e_b][1])
    sr = np.zeros(spec.num_edges, np.float32)
    sr[[e_a, e_ac, e_b, e_bc]] = [0.9, 0.5, 0.5, 0.99]  # 0.45 vs 0.495: the b route wins
    cost = -jnp.log(jnp.asarray(sr))
    dist, pred = dirl.shortest_paths(cost, jnp.ones(spec.num_edges, bool), arr, order)
    goal = int(np.flatnonzero(np.asarray(arr.accepting))[0])
    assert int(pred[goal]) == e_bc and int(pred[spec.edges[e_b][1]]) == e_b
    assert float(jnp.exp(-dist[goal])) == pytest.approx(0.495, rel=1e-5)
    assert float(dirl.chain_success(jnp.asarray(sr), arr, order)) == pytest.approx(0.495, rel=1e-5)
    # swap the second hop: now the a route wins; an unusable edge is never relaxed
    sr[[e_ac, e_bc]] = [0.99, 0.5]
    _, pred = dirl.shortest_paths(-jnp.log(jnp.asarray(sr)), jnp.ones(spec.num_edges, bool), arr, order)
    assert int(pred[goal]) == e_ac
    usable = jnp.ones(spec.num_edges, bool).at[e_ac].set(False)
    dist, pred = dirl.shortest_paths(-jnp.log(jnp.asarray(sr)), usable, arr, order)
    assert int(pred[goal]) == e_bc
    dist, pred = dirl.shortest_paths(cost, jnp.zeros(spec.num_edges, bool), arr, order)
    assert np.isinf(np.asarray(dist)[1:]).all() and (np.asarray(pred) == -1).all()


def test_topological_edge_order_sources_in_order(doorkey):
    spec = doorkey[2]
    order = dirl.topological_edge_order(spec)
    assert sorted(order.tolist()) == list(range(spec.num_edges))
    seen_dst = set()
    for e in order:  # every edge's source was entered by an earlier edge (or is q0)
        s, d, _ = spec.edges[e]
        assert s == 0 or s in seen_dst
        seen_dst.add(d)


# ------------------------------------------------------------------------------------------ GSRS
def test_gsrs_potentials_and_shaping(doorkey):
    env, _, spec = doorkey
    arr = spec.arrays_for(env.propositions)
    phi = np.asarray(gsrs.potential(arr, scale=1.0))
    hops = np.asarray(arr.hops_to_accept)
    np.testing.assert_allclose(phi, -hops / hops.max(), rtol=1e-6)
    assert phi[0] == pytest.approx(-1.0) and phi[np.asarray(arr.accepting)].max() == 0.0
    q3 = spec.edges[_edge(spec, 0, {"Key2"})][1]
    q3 = spec.edges[next(i for i, (s, _, _) in enumerate(spec.edges) if s == q3)][1]  # the Door node
    goal = int(np.flatnonzero(np.asarray(arr.accepting))[0])
    r = gsrs.shaping_reward(jnp.asarray(phi), jnp.array([q3, 0, goal]), jnp.array([goal, 0, goal]), 0.9)
    np.testing.assert_allclose(np.asarray(r), [1.0 / 3.0, 0.1, 0.0], rtol=1e-5)
    # terminal Phi = 0 ("zero"): dying in q0 pays -Phi(q0) = 1 at once; a step that does not end is unchanged
    done = jnp.array([True, True, False])
    r = gsrs.shaping_reward(jnp.asarray(phi), jnp.array([q3, 0, 0]), jnp.array([goal, 0, 0]), 0.9, done)
    np.testing.assert_allclose(np.asarray(r), [1.0 / 3.0, 1.0, 0.1], rtol=1e-5)


def test_gsrs_zero_terminal_shaping_return_is_the_same_for_every_episode(doorkey):
    """With ``shaping_terminal="zero"`` the discounted shaping return of any episode is -Phi(q0): a short
    episode that dies in q0, a long one that times out and one that progresses before dying. With "keep"
    it is gamma^T Phi(q_T) - Phi(q0), which pays for living long (the lazy optimum gsrs_probe.py shows)."""
    env, _, spec = doorkey
    arr = spec.arrays_for(env.propositions)
    phi = gsrs.potential(arr, scale=1.0)
    gamma = 0.99
    q_key = spec.edges[_edge(spec, 0, {"Key2"})][1]

    def shaped_return(nodes, zero):
        nodes = jnp.asarray(nodes)
        done = jnp.zeros(len(nodes) - 1, bool).at[-1].set(True)
        r = gsrs.shaping_reward(phi, nodes[:-1], nodes[1:], gamma, done if zero else None)
        return float(jnp.sum(gamma ** jnp.arange(len(r)) * r))

    episodes = [[0, 0, 0], [0] * 501, [0, q_key, q_key, q_key]]
    zero = [shaped_return(e, True) for e in episodes]
    np.testing.assert_allclose(zero, [1.0] * 3, rtol=1e-5)
    keep = [shaped_return(e, False) for e in episodes]
    assert keep[1] > keep[0] and keep[1] == pytest.approx(1 - gamma ** 500, rel=1e-4)


def test_gsrs_shaping_terminal_is_validated():
    from lsts_jax.curricula.scratch import FullTaskConfig

    assert FullTaskConfig().shaping_terminal == "zero"  # the policy-invariant form; "keep" is the literal one
    with pytest.raises(ValueError, match="shaping_terminal must be one of 'keep', 'zero'"):
        FullTaskConfig(shaping_terminal="none")


# ------------------------------------------------------------------------------------------ QRM
def test_qrm_counterfactual_targets(doorkey):
    env, params, spec = doorkey
    arr = spec.arrays_for(env.propositions)
    fenv = FullTaskEnv(env, params, arr)
    P, N, A = len(env.propositions), arr.num_nodes, 6
    lab = lambda *names: jnp.array([p in names for p in env.propositions])
    q1, q2 = spec.edges[_edge(spec, 0, {"Key1"})][1], spec.edges[_edge(spec, 0, {"Key2"})][1]
    q3 = spec.edges[next(i for i, (s, _, _) in enumerate(spec.edges) if s == q2)][1]
    q4 = int(np.flatnonzero(np.asarray(arr.accepting))[0])
    q_next = jnp.arange(N * A, dtype=jnp.float32).reshape(1, N, A).repeat(3, 0) / 100.0
    vmax = np.asarray(q_next[0].max(-1))  # max_a Q(s', q')
    labels = jnp.stack([lab("Key2", "Door"), lab("Goal"), lab("Goal")])
    fail = jnp.array([False, False, True])
    target, reward, valid = qrm.counterfactual_targets(q_next, labels, fail, arr, fenv.advance, 0.9)
    t, r, v = np.asarray(target), np.asarray(reward), np.asarray(valid)
    assert labels.shape == (3, P)
    # transition 0: carrying Key2 with the door open: q0 -> q2, q1 -> q3, q2 -> q3, q3 stays; no reward
    np.testing.assert_allclose(t[0, [0, q1, q2, q3]], 0.9 * vmax[[q2, q3, q3, q3]], rtol=1e-6)
    assert r[0].sum() == 0
    # transition 1: standing on the goal: only q3 enters the accepting node (reward 1, terminal)
    assert r[1, q3] == 1.0 and t[1, q3] == 1.0 and r[1].sum() == 1.0
    assert t[1, 0] == pytest.approx(0.9 * vmax[0]) and t[1, q1] == pytest.approx(0.9 * vmax[q1])
    # transition 2: the env failed (lava): every node is terminal
    np.testing.assert_allclose(t[2], r[2])
    # the accepting node has no head to learn
    assert not v[:, q4].any() and v[:, [0, q1, q2, q3]].all()


def test_qrm_replay_ring():
    buf = qrm.replay_init(5, jnp.zeros(2), 3)
    for k in range(3):
        m = 2
        buf = qrm.replay_add(buf, jnp.full((m, 2), k), jnp.full(m, k), jnp.full((m, 2), k),
                             jnp.zeros((m, 3), bool), jnp.zeros(m, bool))
    assert int(buf.size) == 5 and int(buf.ptr) == 1
    np.testing.assert_array_equal(np.asarray(buf.action), [2, 0, 1, 1, 2])  # the last batch wrapped around


# ------------------------------------------------------------------------------ runs on Door-Key
def _run_chunks(run, chunks, seeds=(0, 1)):
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    state = jax.jit(jax.vmap(run.init))(keys)
    chunk = jax.jit(jax.vmap(run.chunk))
    for _ in range(chunks):
        state = chunk(state)
    return jax.device_get(state)


@pytest.mark.parametrize("mod", [scratch, gsrs])
def test_full_task_runs_count_interactions(doorkey, mod):
    env, params, spec = doorkey
    cfg = scratch.FullTaskConfig(ppo=TINY_PPO, episode_budget=20, budget=10**6, chunk_iterations=3)
    s = _run_chunks(mod.make_run(cfg, env, params, spec), 2)
    np.testing.assert_array_equal(s.iteration, [6, 6])
    np.testing.assert_array_equal(s.interactions, s.iteration * TINY_PPO.num_envs * TINY_PPO.num_steps)
    np.testing.assert_array_equal(s.curve.length, [2, 2])
    # every 20-step episode ended (time-outs at least): 4 envs x 48 steps / 20 >= 8 outcomes recorded
    assert (s.outcomes.hist_count[:, 0] >= 8).all()
    # ... and each one was also filed under its start bucket (the ring is large enough to keep them all)
    np.testing.assert_array_equal(s.cohorts.n.sum((1, 2)), s.outcomes.hist_count[:, 0])
    np.testing.assert_array_equal(s.cohorts.s.sum((1, 2)), s.successes)
    # the oldest running episode started at most 20 steps before the end (48 steps = 6 buckets of 8)
    steps = TINY_PPO.num_steps
    assert ((s.cohorts.oldest[:, 0] >= (6 * steps - 20) // steps) & (s.cohorts.oldest[:, 0] <= 6)).all()


@pytest.mark.slow  # over 30 s on a 2-core CPU with a cold compilation cache
def test_dirl_expands_and_counts(doorkey):
    env, params, spec = doorkey
    K = 64
    cfg = dirl.DiRLConfig(ppo=TINY_PPO, edge_interactions=K, budget=10**6, chunk_iterations=4)
    run = dirl.make_run(cfg, env, params, spec)
    s = _run_chunks(run, 3)
    np.testing.assert_array_equal(s.interactions, s.iteration * TINY_PPO.num_envs * TINY_PPO.num_steps)
    k1, k2 = _edge(spec, 0, {"Key1"}), _edge(spec, 0, {"Key2"})
    sr = jax.vmap(lambda t: teacher_lib.success_rate(t, cfg.teacher))(s.teacher)
    for i in range(2):
        st = s.teacher.status[i]
        # q0's two out-edges got their K learning steps (balanced: neither far beyond the other) and are
        # trained, with no learning steps anywhere else
        assert st[k1] == teacher_lib.LEARNED and st[k2] == teacher_lib.LEARNED
        assert (s.edge_interactions[i, [k1, k2]] >= K).all()
        assert s.edge_interactions[i].sum() == s.edge_interactions[i, [k1, k2]].sum()
        assert s.edge_interactions[i].sum() + s.rollin_interactions[i] <= s.interactions[i]
        # the tiny random policies never pick up a key, so both Key nodes are dead ends: the run stops at the
        # end of q0's expansion (stuck, not converged) instead of training edges that no roll-in reaches
        # until the budget is spent (the expanding case: test_dirl_does_not_expand_a_node_behind_...)
        assert float(sr[i, k1]) == 0.0 and float(sr[i, k2]) == 0.0
        assert bool(s.stuck[i]) and bool(s.finished[i]) and int(s.converged_at[i]) == -1
        assert int(s.iteration[i]) < 12 and int(s.expanded[i].sum()) == 1
    # the evaluation of a DiRL run that popped no accepting node is 0
    evaluate = run.evaluator(4)
    ev = jax.jit(jax.vmap(lambda st, k: evaluate(st, k).success_rate))(s, jnp.stack([jax.random.PRNGKey(0)] * 2))
    np.testing.assert_array_equal(np.asarray(ev), [0.0, 0.0])


@pytest.mark.slow  # two DiRL programs compile: over 30 s on a 2-core CPU with a cold compilation cache
def test_dirl_focus_updates_match_full_updates(doorkey):
    """Updating only the expanded node's out-edges (a K-stack, K = max out-degree = 2 on Door-Key) trains
    exactly what the all-edge masked update trains: same teacher path, same parameters to float tolerance."""
    from dataclasses import replace

    env, params, spec = doorkey
    cfg = dirl.DiRLConfig(ppo=TINY_PPO, edge_interactions=64, budget=10**6, chunk_iterations=4)
    focused = dirl.make_run(cfg, env, params, spec)
    assert focused.focus_size == 2
    full = dirl.make_run(replace(cfg, focus_updates=False), env, params, spec)
    assert full.focus_size is None
    a, b = _run_chunks(focused, 3), _run_chunks(full, 3)
    np.testing.assert_array_equal(a.teacher.status, b.teacher.status)
    np.testing.assert_array_equal(a.edge_interactions, b.edge_interactions)
    for x, y in zip(jax.tree.leaves(a.learner.params), jax.tree.leaves(b.learner.params), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-4, atol=2e-5)


def _outcomes(teacher, success, config):
    """``teacher`` with every edge's outcome window full of ``success[e]`` (0 or 1) and enough of them."""
    hist = jnp.tile(jnp.asarray(success, jnp.float32)[:, None], (1, config.history))
    return teacher.replace(hist=hist, hist_count=jnp.full(hist.shape[0], 10 * config.history + 1, jnp.int32))


def test_path_converged_checks_every_edge_back_to_q0():
    spec = parse_spec("(a | b) ; c")  # q0 -a-> q1 -c-> q3, q0 -b-> q2 -c-> q3
    arr, cfg = spec.arrays, teacher_lib.TeacherConfig(window=4)
    e_a, e_b = _edge(spec, 0, {"a"}), _edge(spec, 0, {"b"})
    q1, q2 = spec.edges[e_a][1], spec.edges[e_b][1]
    e_ac = next(i for i, (s, _, _) in enumerate(spec.edges) if s == q1)
    e_bc = next(i for i, (s, _, _) in enumerate(spec.edges) if s == q2)
    goal = spec.edges[e_ac][1]
    sr = np.zeros(spec.num_edges, np.float32)
    sr[[e_a, e_ac, e_b]] = 1.0  # e_bc never succeeded
    t = _outcomes(teacher_lib.init(arr, cfg), sr, cfg)
    fn = jax.jit(dirl.path_converged, static_argnums=3)

    def tree(*edges):
        inc = np.full(arr.num_nodes, -1, np.int32)
        for e in edges:
            inc[spec.edges[e][1]] = e
        reached = (inc >= 0) | (np.arange(arr.num_nodes) == 0)
        return t.replace(incoming=jnp.asarray(inc), reached=jnp.asarray(reached))

    assert bool(fn(tree(e_a, e_ac), arr, goal, cfg))  # every path edge passes
    assert not bool(fn(tree(e_b, e_bc), arr, goal, cfg))  # last edge never succeeded
    assert bool(fn(tree(e_b, e_bc), arr, q2, cfg)) and bool(fn(tree(), arr, 0, cfg))  # prefix; q0: empty
    assert not bool(fn(tree(e_a), arr, goal, cfg))  # goal not reached
    few = tree(e_a, e_ac).replace(hist_count=jnp.full(spec.num_edges, cfg.window, jnp.int32))
    assert not bool(fn(few, arr, goal, cfg))  # the test wants more than min_count outcomes
    # vmappable over seeds
    both = jax.tree.map(lambda x, y: jnp.stack([x, y]), tree(e_a, e_ac), tree(e_b, e_bc))
    np.testing.assert_array_equal(jax.vmap(lambda s: dirl.path_converged(s, arr, goal, cfg))(both), [True, False])


@pytest.mark.parametrize("stop_on_converge", [False, True], ids=["dirl", "dirl_c"])
def test_dirl_pop_on_a_failing_path_ends_but_does_not_converge(doorkey, stop_on_converge):
    """Costs are capped at -log(min_success), so Dijkstra pops an accepting node over a never-successful edge:
    the run ends there (done, finished) but is not converged (converged_at -1); with passing edges it is."""
    env, params, spec = doorkey
    # the outcomes are written into the teacher's ring by hand, so the test reads the ring (completion order)
    cfg = dirl.DiRLConfig(ppo=TINY_PPO, edge_interactions=64, budget=10**6, chunk_iterations=4,
                          stop_on_converge=stop_on_converge, window_order="completion")
    run = dirl.make_run(cfg, env, params, spec)
    arr = spec.arrays
    s0 = jax.jit(run.init)(jax.random.PRNGKey(0))
    # every edge trained, every non-accepting node expanded: Dijkstra's next pop is an accepting node
    base = s0.replace(teacher=s0.teacher.replace(status=jnp.full(spec.num_edges, teacher_lib.LEARNED, jnp.int32)),
                      expanded=~arr.accepting, interactions=jnp.asarray(1234, jnp.int32))
    into_goal = np.asarray(arr.accepting)[np.asarray(arr.edge_dst)]
    pop = jax.jit(run._pop)
    for success, conv in ((np.ones(spec.num_edges), True), (np.where(into_goal, 0.0, 1.0), False)):
        s = pop(base.replace(teacher=_outcomes(base.teacher, success, cfg.teacher)))
        assert bool(s.teacher.done) and bool(s.finished) and bool(arr.accepting[int(s.teacher.final_node)])
        assert bool(run.converged(s)) == conv
        assert int(s.converged_at) == (1234 if conv else -1)


@pytest.mark.parametrize("stop_on_converge", [False, True], ids=["dirl", "dirl_c"])
def test_dirl_does_not_expand_a_node_behind_never_successful_edges(doorkey, stop_on_converge):
    """Both Door edges trained and never successful: the Door node is a dead end (roll-ins cannot reach it, so
    its Goal edge would get no learning steps and the run would burn its whole budget). The pop stops the run
    (stuck, finished, not converged) instead of training the Goal edge; with successful Door edges it expands."""
    env, params, spec = doorkey
    cfg = dirl.DiRLConfig(ppo=TINY_PPO, edge_interactions=64, budget=10**6, chunk_iterations=4,
                          stop_on_converge=stop_on_converge)
    run = dirl.make_run(cfg, env, params, spec)
    arr = spec.arrays
    k1, k2 = _edge(spec, 0, {"Key1"}), _edge(spec, 0, {"Key2"})
    q1, q2 = spec.edges[k1][1], spec.edges[k2][1]
    into_door = [i for i, (src, _, _) in enumerate(spec.edges) if src in (q1, q2)]
    door = spec.edges[into_door[0]][1]
    goal_edges = [i for i, (src, _, _) in enumerate(spec.edges) if src == door]
    assert len(into_door) == 2 and goal_edges and not bool(arr.accepting[door])
    s0 = jax.jit(run.init)(jax.random.PRNGKey(0))
    status = np.full(spec.num_edges, teacher_lib.INACTIVE, np.int32)
    status[[k1, k2, *into_door]] = teacher_lib.LEARNED
    expanded = np.zeros(arr.num_nodes, bool)
    expanded[[0, q1, q2]] = True
    base = s0.replace(teacher=s0.teacher.replace(status=jnp.asarray(status)), expanded=jnp.asarray(expanded))
    pop = jax.jit(run._pop)
    for door_success, dead in ((0.0, True), (1.0, False)):
        success = np.ones(spec.num_edges, np.float32)
        success[into_door] = door_success
        s = pop(base.replace(teacher=_outcomes(base.teacher, success, cfg.teacher)))
        assert bool(s.stuck) == dead and bool(s.finished) == dead and not bool(s.teacher.done)
        assert not bool(run.converged(s)) and bool(s.expanded[door]) == (not dead)
        active = np.asarray(s.teacher.status) == teacher_lib.ACTIVE
        assert active[goal_edges].all() == (not dead) and active.sum() == (0 if dead else len(goal_edges))


def test_tscl_and_qrm_run(doorkey):
    env, params, spec = doorkey
    tcfg = tscl.TSCLConfig(ppo=TINY_PPO, episode_budget=20, episodes_per_step=4, budget=10**6, chunk_iterations=3)
    run = tscl.make_run(tcfg, env, params, spec)
    s = _run_chunks(run, 1, seeds=(0,))
    assert int(s.interactions[0]) == 3 * TINY_PPO.num_envs * TINY_PPO.num_steps
    assert (s.teacher.status[0] == teacher_lib.ACTIVE).all()  # tasks are never learned or discarded
    assert spec.text != run.spec.text and run.spec.num_edges == 4
    # every recorded learning episode is in the start-ordered cohorts too, under its own task
    np.testing.assert_array_equal(s.cohorts.n[0].sum(1), s.edge_episodes[0])
    # one curve row per chunk: the Goal task's start-ordered windowed success (the default window)
    assert int(s.curve.length[0]) == 1 and int(s.curve.interactions[0, 0]) == int(s.interactions[0])
    goal_rate = cohorts.window_rate(jax.tree.map(lambda x: x[0], s.cohorts), tcfg.window)[0][run.target]
    assert float(s.curve.success[0, 0]) == float(goal_rate)
    qcfg = qrm.QRMConfig(num_envs=4, num_steps=4, batch_size=8, buffer_capacity=64, learning_starts=16,
                         hidden=16, episode_budget=20, chunk_iterations=5, target_every=2)
    s = _run_chunks(qrm.make_run(qcfg, env, params, spec), 2, seeds=(0,))
    assert int(s.interactions[0]) == 10 * 16 and int(s.buffer.size[0]) == 64 and not bool(s.nan[0])
    assert int(s.cohorts.n[0].sum()) == int(s.outcomes.hist_count[0, 0]) > 0
    assert int(s.completion_passed_at[0]) == -1  # a random policy passes neither test


# ------------------------------------------------------------------------------ table / t-test
def _fake(succ, conv_at=None):
    seeds = [{"seed": i, "converged": conv_at is not None, "converged_at": conv_at, "interactions": conv_at or 100,
              "success_rate": s, "curve": {"interactions": [], "success": []}} for i, s in enumerate(succ)]
    a = np.array(succ)
    return {"seeds": seeds, "aggregate": {"success_mean": a.mean(), "success_std": a.std(),
                                          "converged_fraction": float(conv_at is not None)}}


def test_table_footer_sums_row_walls_and_names_devices():
    """A resumed table joins rows from several calls: the footer sums the rows' walls, groups by device."""
    res = {"lsts": _fake([0.9], conv_at=1000), "dirl_c": _fake([0.9], conv_at=2000), "qrm": _fake([0.0])}
    for algo, wall, dev in [("lsts", 30.0, "gpu:A"), ("dirl_c", 40.5, "gpu:A"), ("qrm", 100.0, "gpu:B")]:
        res[algo].update(wall_seconds=wall, device=dev)
    md = markdown_table(res, 1000)
    assert "Wall time: 170 s for the 3 rows" in md
    assert "Rows ran on: gpu:A (LSTS, DiRL^c); gpu:B (QRM)." in md
    assert "Wall time" not in markdown_table({"lsts": _fake([0.9], conv_at=1000)}, 1000)
    assert "Wall time: 170 s for the 3 rows" in markdown_table(res, 1000, table_wall=165.0)  # one after another
    concurrent = markdown_table(res, 1000, table_wall=101.0)  # rows run at once (--rows-at-once)
    assert "Wall time: 101 s for the table, its 3 rows running at the same time" in concurrent
    assert "sum to 170 s" in concurrent


def test_table_and_ttest():
    res = {"lsts": _fake([0.95, 0.97, 0.96], conv_at=6_000_000), "scratch": _fake([0.0, 0.01, 0.0]),
           "qrm": _fake([0.05, 0.1, 0.02])}
    t = ttest(res)
    assert t["baseline"] == "qrm" and t["significant_95"] and t["p"] < 0.05
    md = markdown_table(res, 50_000_000)
    assert "| LSTS | (6.000 +- 0.000) e6 | 0.96 +- 0.01 | 100% | (6.12 +- 0.25) e6 |" in md
    assert "| QRM | 5e+07 budget |" in md
    bare = markdown_table(res, 50_000_000, with_paper=False)  # envs other than Door-Key: no paper columns
    assert "paper" not in bare and "| LSTS | (6.000 +- 0.000) e6 | 0.96 +- 0.01 | 100% |" in bare
    # constant samples (e.g. every seed at 0 after a tiny budget): scipy gives nan, the line says why
    flat = ttest({"lsts": _fake([0.0, 0.0]), "scratch": _fake([0.0, 0.0])})
    assert not flat["significant_95"]
    assert "undefined" in format_ttest(flat) and "p = nan" not in format_ttest(flat)
    assert "significant at 95 %" in format_ttest(t)
    # each sample constant but the means differ (the quick table: 2 LSTS seeds at 0.91, 2 DiRL seeds at 1.00):
    # scipy says t = -inf, p = 0; that is no evidence, so the test is undefined too
    split = ttest({"lsts": _fake([0.91, 0.91]), "dirl": _fake([1.0, 1.0])})
    assert not split["significant_95"] and not np.isfinite(split["p"])
    assert "undefined" in format_ttest(split) and "significant" not in format_ttest(split)


def test_ttest_on_interactions_picks_the_cheapest_baseline():
    """The Door-Key case at the paper's budget: flat PPO ends at success 1.00 (best on success) but needs ~6x LSTS's
    interactions; the second test compares LSTS with the baseline that needs the fewest interactions."""
    from lsts_jax.experiment import ttest_interactions

    def with_interactions(r, xs):
        for seed, x in zip(r["seeds"], xs, strict=True):
            seed["interactions"] = x
        return r

    res = {"lsts": with_interactions(_fake([0.92, 0.95, 0.90], conv_at=1), [1.5e5, 1.7e5, 1.6e5]),
           "scratch": with_interactions(_fake([1.0, 1.0, 1.0], conv_at=1), [9e5, 6e5, 1.2e6]),
           "dirl_c": with_interactions(_fake([0.93, 0.94, 0.95], conv_at=1), [2.0e6, 2.5e6, 1.8e6]),
           "qrm": with_interactions(_fake([0.0, 0.0, 0.0]), [5e7, 5e7, 5e7])}
    assert ttest(res)["baseline"] == "scratch"  # best on success
    t = ttest_interactions(res)
    assert t["baseline"] == "scratch" and t["field"] == "interactions_to_converge" and t["t"] < 0
    assert t["significant_95"]
    assert t["lsts_mean"] == pytest.approx(1.6e5) and t["baseline_mean"] == pytest.approx(9e5)
    line = format_ttest(t)
    assert line.startswith("t-test (unpaired, interactions to converge") and "LSTS 1.6e+05 vs scratch 9e+05" in line
    assert ttest_interactions({"lsts": res["lsts"]}) is None
    # Rows that trained on to an evaluation budget spent it all: the test reads when they converged.
    for r in res.values():
        for seed in r["seeds"]:
            seed["interactions_to_converge"], seed["interactions"] = seed["interactions"], 5e7
    assert ttest_interactions(res)["lsts_mean"] == pytest.approx(1.6e5)


def test_table_cli_rejects_unknown_algo(capsys):
    from lsts_jax.cli import main

    assert main(["table", "--quick", "--algos", "lsts,foo"]) == 2
    assert "unknown foo" in capsys.readouterr().err


class _FakeAlgo(SuccessEvaluation):
    """The ``Algorithm`` surface ``run_algorithm`` needs, around a hand-written state (tests of the driver)."""

    learner = "ppo"

    def __init__(self, spec, name="scratch", budget=10_000):
        self.name, self.spec, self.config = name, spec, scratch.FullTaskConfig(budget=budget)

    def running(self, s):  # a run without ``train_until``: it stops at convergence, a NaN or the budget
        return ~self.converged(s) & ~s.finished & (s.interactions < self.config.budget)


def test_run_algorithm_stops_finished_seeds_and_reports_edge_interactions(doorkey):
    """A seed that ends without converging (DiRL on a failing path) stops the driver's loop; per-seed entries
    carry ``edge_interactions`` where the state counts them."""
    from flax import struct

    from lsts_jax import experiment
    from lsts_jax.curricula.scratch import curve_append, curve_init

    @struct.dataclass
    class State:
        interactions: jax.Array
        nan: jax.Array
        done: jax.Array
        converged_at: jax.Array
        edge_interactions: jax.Array
        curve: object

        @property
        def finished(self):
            return self.done | self.nan

    class Run(_FakeAlgo):  # ends at 300 interactions, not converged; keeps counting if stepped on
        def init(self, key):
            z = jnp.zeros((), jnp.int32)
            return State(z, jnp.array(False), jnp.array(False), z - 1, jnp.zeros(2, jnp.int32), curve_init(8))

        def chunk(self, s):
            i = s.interactions + 100
            return s.replace(interactions=i, done=i >= 300, edge_interactions=s.edge_interactions + jnp.array([60, 40]),
                             curve=curve_append(s.curve, i, jnp.float32(0.0)))

        def converged(self, s):
            return s.converged_at >= 0

        def make_evaluate(self, episodes):
            return lambda s, key: jnp.float32(0.0)

    _, _, spec = doorkey
    r = experiment.run_algorithm(Run(spec, "dirl"), [0, 1], progress=False)
    for seed in r["seeds"]:
        assert seed["interactions"] == 300 and not seed["converged"] and seed["converged_at"] is None
        assert seed["edge_interactions"] == [180, 120]
    assert experiment.seed_extras(object(), 0) == {}  # no invented numbers for edge-less algorithms


def _configs(algos, **overrides):
    from lsts_jax import experiment

    return experiment.table_configs(algos, "doorkey", "quick", "quick", {"budget": 10_000, **overrides})


def test_table_writes_after_each_algorithm_and_resumes(doorkey, tmp_path, monkeypatch):
    """results.json is rewritten after every algorithm; --resume runs only the missing ones."""
    import json

    from lsts_jax import experiment
    from lsts_jax.config import to_dict

    env, params, spec = doorkey
    ran = []

    def fake_run(algo, *args, **kwargs):
        ran.append(algo.name)
        row = _fake([0.9, 0.95], conv_at=1000) if algo.name == "lsts" else _fake([0.0, 0.1])
        return row | {"config": json.loads(json.dumps(to_dict(config_of(algo))))}

    monkeypatch.setattr(experiment, "run_algorithm", fake_run)
    monkeypatch.setattr(experiment, "plot_curves", lambda *a, **k: None)
    monkeypatch.setattr(experiment, "precompile", lambda *a, **k: None)  # the fake rows run no programs
    out = str(tmp_path / "t")
    experiment.run_table(env, params, "doorkey", spec, _configs(["lsts", "scratch"]), [0, 1], out=out,
                         progress=False)
    first = json.loads((tmp_path / "t" / "results.json").read_text())
    assert first["complete"] and list(first["results"]) == ["lsts", "scratch"]
    ran.clear()
    s = experiment.run_table(env, params, "doorkey", spec, _configs(["lsts", "scratch", "gsrs"]), [0, 1],
                             out=out, progress=False, resume=True)
    assert ran == ["gsrs"] and list(s["results"]) == ["lsts", "scratch", "gsrs"] and s["ttest"] is not None
    with pytest.raises(ValueError, match="different seeds"):
        experiment.run_table(env, params, "doorkey", spec, _configs(["lsts"]), [0, 1, 2], out=out,
                             progress=False, resume=True)


def _fake_table_runs(monkeypatch, drop: dict[str, tuple[str, ...]]) -> list[str]:
    """Replace ``run_algorithm`` by a fake whose rows store the row's config, less the fields ``drop`` names
    per algorithm, as a row written before those fields existed would; returns the algorithms it ran."""
    import json

    from lsts_jax import experiment
    from lsts_jax.config import to_dict

    ran: list[str] = []

    def fake_run(algo, *args, **kwargs):
        ran.append(algo.name)
        row = _fake([0.9, 0.95], conv_at=1000)
        row["config"] = json.loads(json.dumps(to_dict(config_of(algo))))
        for field in drop.get(algo.name, ()):  # dotted paths reach nested fields
            *parents, leaf = field.split(".")
            node = row["config"]
            for p in parents:
                node = node[p]
            node.pop(leaf)
        return row

    monkeypatch.setattr(experiment, "run_algorithm", fake_run)
    monkeypatch.setattr(experiment, "plot_curves", lambda *a, **k: None)
    monkeypatch.setattr(experiment, "precompile", lambda *a, **k: None)  # the fake rows run no programs
    return ran


def test_table_resume_reuses_a_row_only_when_its_config_equals_todays(doorkey, tmp_path, monkeypatch):
    """--resume keeps a row whose stored config equals today's and runs a changed row again: a DiRL-scoped
    override reaches DiRL's config only, so the LSTS row stays and the DiRL row is rerun; a stored config that
    lacks a field (written before it existed) is a different config too."""
    from lsts_jax import experiment

    env, params, spec = doorkey
    ran = _fake_table_runs(monkeypatch, {"tscl": ("window_order",)})
    kw = dict(out=str(tmp_path / "t"), progress=False)
    algos = ["lsts", "dirl", "tscl"]
    experiment.run_table(env, params, "doorkey", spec, _configs(algos), [0, 1], **kw)
    assert ran == algos
    ran.clear()
    experiment.run_table(env, params, "doorkey", spec, _configs(algos), [0, 1], resume=True, **kw)
    assert ran == ["tscl"]  # its stored config lacks window_order
    ran.clear()
    s = experiment.run_table(env, params, "doorkey", spec, _configs(algos, **{"dirl.ppo.num_envs": 8}), [0, 1],
                             resume=True, **kw)
    assert ran == ["dirl", "tscl"] and list(s["results"]) == algos
    assert s["results"]["lsts"]["device"]  # resumed rows keep (or inherit) the device they ran on
    lsts_cfg = _configs(["lsts"])["lsts"]
    assert experiment.stale_fields(s["results"]["lsts"], lsts_cfg) == []
    assert experiment.stale_fields(s["results"]["lsts"], _configs(["lsts"], **{"ppo.lr": 3e-4})["lsts"]) == ["ppo.lr"]


def test_table_overrides_reach_every_ppo_algorithm():
    """``lsts table --set``: shared overrides change the PPO of LSTS, DiRL and the full-task baselines, keep
    the shared budget, and leave QRM's own config alone; scoped ones set one algorithm's env batch."""
    cfgs = _configs(["lsts", "dirl_c", "scratch", "gsrs", "tscl", "qrm"], budget=12_345,
                    **{"ppo.ent_coef": "0.02", "ppo.gae_lambda": "1.0"})
    for algo, cfg in cfgs.items():
        assert cfg.budget == 12_345, algo
        if algo != "qrm":
            assert cfg.ppo.ent_coef == 0.02 and cfg.ppo.gae_lambda == 1.0, algo
    plain = _configs(["scratch"])["scratch"]
    assert plain.ppo.ent_coef != 0.02
    wide = _configs(["lsts", "dirl", "dirl_c", "scratch"],
                    **{"dirl.ppo.num_envs": 48, "dirl_c.ppo.num_envs": 48, "scratch.ppo.num_envs": 40})
    assert wide["dirl"].ppo.num_envs == wide["dirl_c"].ppo.num_envs == 48
    assert wide["scratch"].ppo.num_envs == 40 and wide["lsts"].ppo.num_envs == plain.ppo.num_envs
    # the table's sizes: DiRL's K is preset data, set by a shared key only DiRL has
    assert _configs(["dirl"])["dirl"].edge_interactions == 40_000
    assert _configs(["dirl"], edge_interactions=1000)["dirl"].edge_interactions == 1000


def test_table_overrides_scoped_to_one_algorithm(capsys):
    """``--set gsrs.shaping_terminal=zero`` / ``--set qrm.lr=...``: a key that starts with an algorithm's name
    sets that algorithm's own config only; a bad scoped key is a one-line error that names the algorithm,
    before anything is traced."""
    from lsts_jax import cli

    cfgs = _configs(list(ALGOS), **{"gsrs.shaping_terminal": "keep", "qrm.lr": "0.0002", "ppo.ent_coef": "0.02"})
    assert cfgs["gsrs"].shaping_terminal == "keep" and cfgs["scratch"].shaping_terminal == "zero"  # zero: default
    assert cfgs["gsrs"].ppo.ent_coef == cfgs["scratch"].ppo.ent_coef == 0.02  # the shared key still reaches both
    assert cfgs["qrm"].lr == 0.0002 and _configs(["qrm"])["qrm"].lr != 0.0002
    for bad, needle in (("gsrs.shaping_terminl=zero", "gsrs: unknown config field 'shaping_terminl'"),
                        ("gsrs.shaping_terminal=none", "gsrs: shaping_terminal must be one of 'keep', 'zero'")):
        assert cli.main(["table", "--quick", "--algos", "lsts", "--out", "x", "--set", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1


def test_table_convergence_test_is_shared_by_every_algorithm():
    """``--set teacher.threshold=`` / ``teacher.window=`` set the one convergence test of the whole table:
    LSTS's edges, DiRL^c's edges and the full-task success test of every baseline, QRM included."""
    for algo, cfg in _configs(list(ALGOS), **{"teacher.threshold": "0.97", "teacher.window": "50"}).items():
        test = cfg.teacher if hasattr(cfg, "teacher") else cfg  # full-task baselines keep their own fields
        assert (test.threshold, test.window) == (0.97, 50), algo


def test_table_cli_rejects_bad_override(capsys):
    from lsts_jax.cli import main

    assert main(["table", "--quick", "--set", "ppo.entropy=0.1"]) == 2
    err = capsys.readouterr().err
    assert "--set" in err and "ppo.entropy" in err and "ent_coef" in err
    assert main(["table", "--quick", "--set", "ppo.ent_coef"]) == 2
    assert "key=value" in capsys.readouterr().err
    assert main(["table", "--quick", "--set", "dirl.ppo.num_envs=0"]) == 2
    assert "dirl: ppo.num_envs" in capsys.readouterr().err


def test_plot_curves_log_axis_at_paper_budgets(tmp_path, monkeypatch):
    """At the paper's 5e7 budget the curve figure uses a log interactions axis (a linear one squeezes every
    curriculum's rise into its first percent); small budgets stay linear."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lsts_jax import experiment

    res = {"lsts": _fake([0.9, 0.95], conv_at=200_000)}
    for s in res["lsts"]["seeds"]:
        s["curve"] = {"interactions": [100_000, 200_000], "success": [0.5, 0.93]}
    scales = []
    monkeypatch.setattr(plt.Figure, "savefig", lambda fig, *a, **k: scales.append(fig.axes[0].get_xscale()))
    experiment.plot_curves(str(tmp_path / "a.png"), res, 50_000_000)
    experiment.plot_curves(str(tmp_path / "b.png"), res, 400_000)
    experiment.plot_curves(str(tmp_path / "c.png"), res, 400_000, log_x=True)
    assert scales == ["log", "linear", "log"]


STOPS = (1, 2, 3, 4, 8, 10)  # chunks per seed; seeds 3-5 share an odd number (5) of compacted chunks


def _staggered_run(spec):
    """A fake run whose seed s stops at 100 * STOPS[s] interactions and then stays put, as real runs do."""
    from flax import struct

    from lsts_jax.curricula.scratch import curve_append, curve_init

    @struct.dataclass
    class State:
        interactions: jax.Array
        target: jax.Array
        acc: jax.Array  # seed-specific history: a mixed-up batch would show here
        nan: jax.Array
        converged_at: jax.Array
        curve: object

        @property
        def finished(self):
            return self.nan

    class Run(_FakeAlgo):
        def init(self, key):
            z = jnp.zeros((), jnp.int32)
            seed = jax.random.key_data(key)[-1].astype(jnp.int32) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) \
                else key[-1].astype(jnp.int32)
            return State(z, 100 * jnp.asarray(STOPS)[seed], seed, jnp.array(False), z - 1, curve_init(8))

        def chunk(self, s):
            live = s.converged_at < 0
            i = jnp.where(live, s.interactions + 100, s.interactions)
            return s.replace(interactions=i, acc=jnp.where(live, 3 * s.acc + 1, s.acc),
                             converged_at=jnp.where(live & (i >= s.target), i, s.converged_at),
                             curve=curve_append(s.curve, i, jnp.float32(0.0)))

        def converged(self, s):
            return s.converged_at >= 0

        def make_evaluate(self, episodes):
            return lambda s, key: s.acc.astype(jnp.float32)

    return Run(spec)


def test_run_algorithm_compacts_stopped_seeds_without_changing_results(doorkey):
    """``compact_seeds='on'`` steps only the running seeds once half have stopped (6 -> 3 -> 1 seeds per
    chunk here), and every seed ends exactly where the uncompacted loop leaves it."""
    from lsts_jax import experiment

    _, _, spec = doorkey
    seeds = [0, 1, 2, 3, 4, 5]
    rows = {mode: experiment.run_algorithm(_staggered_run(spec), seeds, progress=False, compact_seeds=mode)
            for mode in ("on", "off")}
    assert rows["on"]["batch_sizes"] == [6, 3, 1] and rows["off"]["batch_sizes"] == [6]
    for mode in ("on", "off"):
        got = [(e["interactions"], e["converged_at"], e["success_rate"]) for e in rows[mode]["seeds"]]
        want = []
        for s in seeds:
            acc = s
            for _ in range(STOPS[s]):
                acc = 3 * acc + 1
            want.append((100 * STOPS[s], 100 * STOPS[s], float(acc)))
        assert got == want, mode
    with pytest.raises(ValueError, match="compact_seeds must be one of auto, on, off"):
        experiment.run_algorithm(_staggered_run(spec), seeds, compact_seeds="yes")


def test_scratch_chunk_of_a_seed_subset_equals_the_full_batch(doorkey):
    """What compaction relies on: a real algorithm's vmapped chunk gives each seed the same result whether it
    runs with all seeds or a subset (bit-identical at these tiny shapes; at 512 envs XLA:CPU's kernels for
    another batch size can change the round-off, hence the tolerance)."""
    from lsts_jax.algorithms import make_algo
    from lsts_jax.driver import _take

    env, params, spec = doorkey
    tiny = {"budget": 4_000, "ppo.num_envs": "4", "ppo.num_steps": "8", "ppo.num_minibatches": "1",
            "ppo.update_epochs": "1", "chunk_iterations": "2"}
    run = make_algo("scratch", load_config("scratch", "doorkey", "quick", tiny), env, params, spec)
    state = jax.jit(jax.vmap(run.init))(jnp.stack([jax.random.PRNGKey(i) for i in range(4)]))
    step = jax.jit(jax.vmap(run.chunk))
    full = step(step(state))
    idx = np.array([1, 3])
    sub = step(step(_take(state, idx)))
    for a, b in zip(jax.tree.leaves(_take(full, idx)), jax.tree.leaves(sub), strict=True):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-5, atol=1e-6)


def test_table_iqm_and_bootstrap_ci_in_results_and_markdown(doorkey, tmp_path, monkeypatch):
    """results.json's aggregate carries the IQM and its 95 % bootstrap interval for interactions and success
    (a stored row without them gets them from its seeds), and the Markdown table shows them as columns."""
    from lsts_jax import experiment, stats

    env, params, spec = doorkey
    _fake_table_runs(monkeypatch, {})
    s = experiment.run_table(env, params, "doorkey", spec, _configs(["lsts", "scratch"]), [0, 1],
                             out=str(tmp_path / "t"), progress=False)
    with open(tmp_path / "t" / "results.json") as f:
        stored = json.load(f)["results"]
    for algo in ("lsts", "scratch"):
        a = stored[algo]["aggregate"]
        assert a["success_iqm"] == pytest.approx(0.925) and a["interactions_iqm"] == 1000.0
        lo, hi = a["success_ci95"]
        assert 0.9 <= lo <= a["success_iqm"] <= hi <= 0.95 and a["interactions_ci95"] == [1000.0, 1000.0]
    md = s["table_markdown"]
    assert "interactions IQM [95% CI] e6 | success IQM [95% CI] |" in md.splitlines()[0]
    row = next(line for line in md.splitlines() if line.startswith("| LSTS |"))
    ci = stored["lsts"]["aggregate"]["success_ci95"]
    assert row.endswith(f"| 0.001 [0.001, 0.001] | {stats.format_iqm(0.925, ci)} |")
    # a row stored without the fields (written before they existed): computed from its seeds
    old = _fake([0.1, 0.5, 0.6, 0.9], conv_at=2_000_000)
    assert "success_iqm" not in old["aggregate"]
    a = experiment.with_iqm(old)["aggregate"]
    assert a["success_iqm"] == pytest.approx(0.55) and a["interactions_iqm"] == 2_000_000
    assert a["success_ci95"][0] < 0.55 < a["success_ci95"][1]
    assert "| 2.000 [2.000, 2.000] | 0.55 [" in markdown_table({"lsts": old}, 10_000_000)


def test_table_row_reports_greedy_success_where_the_algorithm_has_two_modes(doorkey):
    """A row of an algorithm with a sampled and a greedy mode (LSTS) records both success rates per seed and in
    its aggregate, evaluated as summary.json does; a one-mode row has no greedy field, and the Markdown table
    gets a greedy column with '-' for it."""
    from lsts_jax import experiment

    _, _, spec = doorkey

    class TwoModes(type(_staggered_run(spec))):
        eval_modes = (False, True)

        def evaluator(self, episodes=100, greedy=False):
            def evaluate(s, key):
                rate = jnp.where(greedy, 0.5, 0.25) + 0.0 * s.acc
                return EvalResult(success_rate=rate, episodes=jnp.int32(episodes),
                                  path=jnp.full((1,), -1, jnp.int32), interactions=jnp.int32(0))
            return evaluate

    two = experiment.run_algorithm(TwoModes(spec, name="lsts"), [0, 1], progress=False)
    assert [e["success_rate"] for e in two["seeds"]] == [0.25, 0.25]
    assert [e["success_greedy"] for e in two["seeds"]] == [0.5, 0.5]
    assert two["aggregate"]["success_greedy_mean"] == 0.5 and two["aggregate"]["success_mean"] == 0.25
    one = experiment.run_algorithm(_staggered_run(spec), [0, 1], progress=False)
    assert "success_greedy" not in one["seeds"][0] and "success_greedy_mean" not in one["aggregate"]
    md = experiment.markdown_table({"lsts": two, "scratch": one}, 1000, with_paper=False)
    assert "| success of final policy | greedy success | converged |" in md
    assert "| 0.25 +- 0.00 | 0.50 +- 0.00 |" in md and "| - |" in md
    assert "greedy success" not in experiment.markdown_table({"scratch": one}, 1000, with_paper=False)


def test_continuation_ttest_compares_lsts_ct_with_lsts_on_interactions():
    """The paper's order LSTS^ct <= LSTS is tested on interactions to converge where both rows ran."""
    from lsts_jax.experiment import format_ttests, ttest_continuation

    def with_interactions(r, xs):
        for seed, x in zip(r["seeds"], xs, strict=True):
            seed["interactions_to_converge"] = x
        return r

    res = {"lsts": with_interactions(_fake([0.95, 0.96, 0.97], conv_at=1), [2.6e5, 2.8e5, 3.0e5]),
           "lsts_ct": with_interactions(_fake([0.99, 0.99, 0.98], conv_at=1), [1.9e5, 2.0e5, 2.2e5])}
    t = ttest_continuation(res)
    assert t["ours"] == "lsts_ct" and t["baseline"] == "lsts" and t["t"] < 0 and t["significant_95"]
    assert t["lsts_mean"] == pytest.approx(2.0333e5, rel=1e-3)
    lines = format_ttests({"ttest": None, "ttest_interactions": None, "ttest_continuation": t})
    assert "LSTS^ct 2.03e+05 vs LSTS 2.8e+05" in lines
    assert ttest_continuation({"lsts": res["lsts"]}) is None


def test_a_dirl_seed_entry_says_whether_the_run_ended_at_a_dead_end():
    """summary.json's DiRL entries carry ``stuck``; entries of states without it (the flat baselines) do not."""
    from types import SimpleNamespace

    from lsts_jax.driver import seed_entry

    ev = SimpleNamespace(success_rate=np.array([0.0, 0.5]), episodes=np.array([4, 4]), path=np.full((2, 1), -1))
    base = dict(interactions=np.array([10, 20]), converged_at=np.array([0, 0]), nan=np.array([False, False]))
    dirl = SimpleNamespace(stuck=np.array([True, False]), **base)
    conv = np.array([False, False])
    assert [seed_entry(None, dirl, i, i, conv, ev)["stuck"] for i in (0, 1)] == [True, False]
    assert "stuck" not in seed_entry(None, SimpleNamespace(**base), 0, 0, conv, ev)


def test_table_rows_say_which_route_each_seed_learned_and_why_an_edge_failed(doorkey):
    """A table row's seeds carry the route fields of summary.json (learned and discarded edges, the learned
    path) and each edge's test state, so a seed that did not converge, or dropped an alternative route, says
    which edge it was; the full-task baselines (no teacher) carry none of them."""
    from types import SimpleNamespace

    from flax import struct

    from lsts_jax import experiment, results
    from lsts_jax import teacher as teacher_lib
    from lsts_jax.curricula.scratch import curve_append, curve_init

    _, _, spec = doorkey
    E = spec.num_edges
    # Door-Key: Key2 (1) -> Door (3) -> Goal (4) learned, Key1 (0) and its Door (2) discarded
    status = jnp.array([teacher_lib.DISCARDED, teacher_lib.LEARNED, teacher_lib.DISCARDED,
                        teacher_lib.LEARNED, teacher_lib.LEARNED], jnp.int32)
    state = SimpleNamespace(teacher=SimpleNamespace(status=status[None], done=jnp.array([True])))
    ev = SimpleNamespace(path=jnp.array([[1, 3, 4, -1]]))
    assert results.route_fields(spec, state, 0, ev) == {
        "path": ["Key2", "Door", "Goal"], "path_edges": [1, 3, 4], "learned_edges": [1, 3, 4],
        "discarded_edges": [0, 2]}
    assert results.route_fields(spec, SimpleNamespace(), 0, ev) == {}

    @struct.dataclass
    class Teacher:
        status: jax.Array
        done: jax.Array
        hist: jax.Array
        hist_count: jax.Array

    @struct.dataclass
    class State:
        interactions: jax.Array
        nan: jax.Array
        converged_at: jax.Array
        teacher: Teacher
        curve: object

        @property
        def finished(self):
            return self.interactions >= 200

    class Run(_FakeAlgo):  # stops at 200 interactions with edge 4 still active at 3 of 4 outcomes
        def init(self, key):
            z = jnp.zeros((), jnp.int32)
            hist = jnp.zeros((E, 4)).at[4].set(jnp.array([1.0, 1.0, 0.0, 1.0]))
            t = Teacher(status.at[4].set(teacher_lib.ACTIVE), jnp.array(False), hist,
                        jnp.array([0, 9, 0, 9, 4], jnp.int32))
            return State(z, jnp.array(False), z - 1, t, curve_init(8))

        def chunk(self, s):
            i = s.interactions + 100
            return s.replace(interactions=i, curve=curve_append(s.curve, i, jnp.float32(0.0)))

        def converged(self, s):
            return s.converged_at >= 0

        def make_evaluate(self, episodes):
            return lambda s, key: jnp.float32(0.0)

    r = experiment.run_algorithm(Run(spec, "lsts"), [0, 1], progress=False)
    for seed in r["seeds"]:
        assert seed["learned_edges"] == [1, 3] and seed["discarded_edges"] == [0, 2]
        assert [t["status"] for t in seed["edge_tests"]][3:] == ["learned", "active"]
        assert seed["edge_tests"][4]["ring_rate"] == 0.75 and seed["edge_tests"][4]["ring_count"] == 4
