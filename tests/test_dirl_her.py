"""DiRL / DiRL^c with DDPG + HER edges (curricula.dirl_her): registry, exact accounting, planning, table rows.

The program runs on ``TwoPoints`` (tests.test_lsts_her: PandaPush2's interface, compiles in seconds), whose
outcomes are deterministic: q0 -p1-> q1 succeeds at the first step of every episode (point 1 starts on its
target), q0 -p2-> q3 breaks reach-avoid at once (p1, q0's other out-edge, holds), q1 -p2-> q2 times out
(point 2 is out of reach), so every count of a run is known in advance. MJX PandaPush2 runs in one slow test.
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lsts_jax import algorithms
from lsts_jax import teacher as teacher_lib
from lsts_jax.config import describe, load_config
from lsts_jax.curricula import dirl_her, lsts_her
from lsts_jax.spec import parse_spec
from tests.test_lsts_her import SPEC, TINY, TwoPoints

K = 40  # learning steps per edge: 4 cycles of 2 envs x 5 steps
CFG = dirl_her.DiRLHERConfig.from_lsts(replace(TINY, chunk_iterations=4), edge_interactions=K, stop_on_converge=True)
T, M = TINY.task.edge_budget, TINY.ddpg.num_envs


@pytest.fixture(scope="module")
def run_c():
    return dirl_her.make_run(CFG, TwoPoints(), None, parse_spec(SPEC))


@pytest.fixture(scope="module")
def whole_run(run_c):
    """The jitted ``run`` (one compile for the tests that run the program to its end)."""
    return jax.jit(run_c.run)


def test_registry_gives_the_her_variant_on_her_envs():
    for name, stop in (("dirl_c", True), ("dirl", False)):
        e = algorithms.entry(name, "panda_push2")
        assert e.cls is dirl_her.DiRLHERRun and e.learner == "ddpg_her" and e.config_class is dirl_her.DiRLHERConfig
        cfg = load_config(name, "panda_push2")
        assert type(cfg) is dirl_her.DiRLHERConfig and cfg.stop_on_converge is stop
        # LSTS-HER's preset fields, unchanged: same learner, same test, same accounting
        base = load_config("lsts", "panda_push2")
        assert all(getattr(cfg, f) == getattr(base, f) for f in ("teacher", "task", "ddpg", "budget",
                                                                  "rollin_failures_count", "greedy_fraction"))
        assert cfg.edge_interactions == algorithms.HER_EDGE_INTERACTIONS["quick"]
        assert load_config(name, "panda_push2", "paper").edge_interactions == algorithms.HER_EDGE_INTERACTIONS["paper"]
        algo = algorithms.make_algo(name, CFG, TwoPoints(), None, parse_spec(SPEC))
        assert isinstance(algo, dirl_her.DiRLHERRun) and algo.name == name and algo.learner == "ddpg_her"
        assert algorithms.learner_kind(name, "doorkey") == "ppo"
    with pytest.raises(ValueError, match="needs a LSTSConfig or LSTSHERConfig, got DiRLHERConfig"):
        algorithms.make_algo("lsts", CFG, TwoPoints(), None, parse_spec(SPEC))
    with pytest.raises(ValueError, match="not supported on panda_push2.*lsts, dirl, dirl_c"):
        algorithms.entry("qrm", "panda_push2")
    # `lsts config show`: every field has a meaning
    assert all(doc.strip() for _, _, doc in describe(load_config("dirl_c", "panda_push2")))
    with pytest.raises(ValueError, match="edge_interactions must be an integer >= 1"):
        load_config("dirl_c", "panda_push2", overrides={"edge_interactions": "0"})
    with pytest.raises(ValueError, match="min_success must be in"):
        replace(CFG, min_success=1.0)


def test_dirl_c_runs_to_its_end_and_counts_every_step(run_c, whole_run):
    """The whole DiRL^c program on TwoPoints, step for step (module docstring for the outcomes).

    q0's out-edges take turns (fewest learning steps first): e0 passes the test (window 4: more than 4
    outcomes, all successes) after 3 cycles and stops; e1 never succeeds and stops at K = 4 cycles. Dijkstra
    pops q1 (cost 0) and trains e2 (1 roll-in step per env along e0, then T steps) for K. Next in Dijkstra's
    order is q2 behind e1, which never succeeded: a dead end, so the run ends there (stuck, not converged).
    7 x 10 + 4 x (10 + 2) steps. (Nodes of the minimised DAG: q0 -p1-> q1 -p2-> q3, q0 -p2-> q2 -p1-> q3.)
    """
    s = whole_run(jax.random.PRNGKey(0))
    assert int(s.iteration) == 11
    assert s.edge_interactions.tolist() == [30, 40, 40, 0]
    assert int(s.rollin_interactions) == 4 * M
    assert int(s.interactions) == 118 == int(s.edge_interactions.sum()) + int(s.rollin_interactions)
    assert s.edge_episodes.tolist() == [6, 8, 8, 0]
    assert s.edge_outcomes.tolist() == [[6, 0, 0, 0], [0, 8, 0, 0], [0, 0, 8, 0], [0, 0, 0, 0]]
    assert s.teacher.status.tolist()[:3] == [teacher_lib.LEARNED] * 3
    assert s.expanded.tolist() == [True, True, False, False] and bool(s.stuck) and bool(s.finished)
    assert not bool(s.teacher.done)
    assert not bool(run_c.converged(s)) and int(s.converged_at) == -1
    assert s.learner.updates.tolist() == [3 * TINY.ddpg.n_batches, 4 * TINY.ddpg.n_batches,
                                          4 * TINY.ddpg.n_batches, 0]
    assert int(s.curve.length) == 3  # one row per chunk of 4 cycles


def test_fixed_k_dirl_trains_every_out_edge_for_k():
    """DiRL (no test) trains e0 for its K too: 8 cycles at q0, then e2's 4."""
    plain = dirl_her.make_run(replace(CFG, stop_on_converge=False), TwoPoints(), None, parse_spec(SPEC))
    p = jax.jit(plain.run)(jax.random.PRNGKey(0))
    assert p.edge_interactions.tolist() == [40, 40, 40, 0] and int(p.interactions) == 80 + 4 * (10 + 2)


def test_failed_rollins_count_as_failures_of_the_target_edge(run_c):
    """Expanding q2 (behind e1): the roll-in along e1 breaks reach-avoid at its first step, so each episode
    is a failure of e3 with only its roll-in step counted; e3 gets no learning steps and its test fails."""
    s0 = jax.jit(run_c.init)(jax.random.PRNGKey(1))
    t = s0.teacher.replace(status=jnp.array([teacher_lib.LEARNED, teacher_lib.LEARNED, teacher_lib.INACTIVE,
                                             teacher_lib.ACTIVE], jnp.int32),
                           incoming=jnp.array([-1, 0, 1, -1], jnp.int32),
                           reached=jnp.array([True, True, True, False]))
    s = s0.replace(teacher=t, expanded=jnp.array([True, True, True, False]))
    s1 = jax.jit(run_c.chunk)(s)
    assert int(s1.iteration) == 4 and int(s1.interactions) == 4 * M == int(s1.rollin_interactions)
    assert int(s1.edge_interactions.sum()) == 0 and s1.edge_outcomes[3].tolist() == [0, 0, 0, 4 * M]
    assert int(s1.teacher.hist_count[3]) == 4 * M and float(s1.teacher.hist[3].sum()) == 0.0


def test_pop_over_passing_edges_converges_at_the_interactions_spent(run_c):
    """The planner is DiRL's: every edge trained and passing, q0..q3 expanded: the pop takes an accepting
    node and the run converged there (converged_at = interactions), its path along Dijkstra's tree."""
    s0 = jax.jit(run_c.init)(jax.random.PRNGKey(2))
    cfg = CFG.teacher
    hist = jnp.ones((4, cfg.history), jnp.float32)
    t = s0.teacher.replace(status=jnp.full(4, teacher_lib.LEARNED, jnp.int32), hist=hist,
                           hist_count=jnp.full(4, 10 * cfg.history, jnp.int32))
    acc = np.asarray(run_c.arrays.accepting)
    s = jax.jit(run_c._pop)(s0.replace(teacher=t, expanded=jnp.asarray(~acc), interactions=jnp.int32(777)))
    assert bool(s.teacher.done) and bool(run_c.converged(s)) and int(s.converged_at) == 777
    path = teacher_lib.learned_path(s.teacher, run_c.arrays).tolist()
    assert path[:2] in ([0, 2], [1, 3])


@pytest.mark.slow  # ~40 s of CPU: the vmapped program's own compile
def test_vmapped_seeds_equal_single_runs(run_c, whole_run):
    keys = jnp.stack([jax.random.PRNGKey(3), jax.random.PRNGKey(4)])
    both = jax.jit(jax.vmap(run_c.run))(keys)
    for i in range(2):
        single = whole_run(keys[i])
        jax.tree.map(lambda a, b, i=i: np.testing.assert_allclose(np.asarray(a[i]), np.asarray(b), rtol=1e-5,
                                                                  atol=1e-6), both, single)


def test_table_builds_the_her_rows():
    """`lsts table --env panda_push2 --algos lsts,dirl_c`: LSTS-HER and DiRL^c-HER rows with the table's
    budget and K; the PPO-sized keys of the table (``dirl_c.ppo.num_envs``) do not reach the HER row."""
    from lsts_jax.cli import build_parser, table_plan
    from lsts_jax.experiment import table_configs

    for sizes, budget, k in (("quick", 400_000, 40_000), ("paper", 50_000_000, 2_000_000)):
        rows = table_configs(["lsts", "dirl_c"], "panda_push2", sizes, sizes)
        assert type(rows["lsts"]) is lsts_her.LSTSHERConfig and type(rows["dirl_c"]) is dirl_her.DiRLHERConfig
        assert rows["lsts"].budget == rows["dirl_c"].budget == budget and rows["dirl_c"].edge_interactions == k
        assert rows["dirl_c"].stop_on_converge and rows["dirl_c"].ddpg == rows["lsts"].ddpg
    args = build_parser().parse_args(["table", "--env", "panda_push2", "--algos", "lsts,dirl_c", "--seeds", "4",
                                      "--set", "budget=3e6", "--set", "dirl_c.edge_interactions=5e5"])
    algos, seeds, configs, plan = table_plan(args)
    assert algos == ["lsts", "dirl_c"] and seeds == [0, 1, 2, 3] and plan["preset"] == "paper"
    assert configs["lsts"].budget == configs["dirl_c"].budget == 3_000_000
    assert configs["dirl_c"].edge_interactions == 500_000


@pytest.mark.slow  # MJX PandaPush2 on CPU: the roll-in + edge step compiles take minutes
def test_push2_dirl_c_smoke():
    from envs_jax.panda.push2 import PandaPush2

    cfg = replace(CFG, task=replace(CFG.task, edge_budget=3), ddpg=replace(CFG.ddpg, env_batch="map"),
                  chunk_iterations=2, edge_interactions=6)
    r = dirl_her.make_run(cfg, PandaPush2(), None, parse_spec(SPEC))
    s = jax.jit(r.init)(jax.random.PRNGKey(0))
    chunk = jax.jit(r.chunk)
    for _ in range(3):
        s = chunk(s)
    assert int(s.interactions) == int(s.edge_interactions.sum()) + int(s.rollin_interactions) > 0
    assert int(s.iteration) >= 2 and bool(s.teacher.status[0] == teacher_lib.LEARNED)


def test_run_state_survives_a_checkpoint_and_the_policy_file(run_c, tmp_path):
    """``--resume`` and ``lsts eval`` / ``render``: the DiRL + HER state round-trips through the row checkpoint
    (replay rings included) and its policies through policies.msgpack."""
    from lsts_jax import policies
    from lsts_jax.checkpoint import RunCheckpointer

    state = jax.jit(jax.vmap(run_c.init))(jnp.stack([jax.random.PRNGKey(i) for i in range(2)]))
    ckpt = RunCheckpointer(tmp_path / "dirl_c")
    ckpt.save(0, state, {"algo": "dirl_c"})
    back, _ = ckpt.restore(state)
    ckpt.close()
    assert jax.tree.structure(back) == jax.tree.structure(state)
    jax.tree.map(np.testing.assert_array_equal, back, state)
    restored = policies.restore(state, policies.to_bytes(state))
    jax.tree.map(np.testing.assert_array_equal, restored.learner.actor, state.learner.actor)
    jax.tree.map(np.testing.assert_array_equal, restored.teacher, state.teacher)


@pytest.mark.slow  # ~60 s of CPU: the driver's vmapped init / chunk / evaluator compiles
def test_train_driver_writes_the_dirl_c_summary(tmp_path):
    """``lsts train --algo dirl_c`` on a HER env, through the driver: summary.json's accounting (every step,
    roll-ins included; the test's episodes by outcome), the learner kind, and the run loads back for playback."""
    from lsts_jax.driver import train
    from lsts_jax.playback import load_run

    algo = algorithms.make_algo("dirl_c", CFG, TwoPoints(), None, parse_spec(SPEC))
    summary = train(algo, env_name="two_points", seeds=[0], out=str(tmp_path), eval_episodes=2, progress=False,
                    checkpoint=False)
    assert summary["learner"] == "ddpg_her" and summary["algo"] == "dirl_c" and summary["finished"]
    (s,) = summary["seeds"]
    assert s["interactions"] == 118 == sum(s["edge_interactions"]) + s["rollin_interactions"]
    assert sum(sum(o.values()) for o in s["edge_outcomes"]) == sum(s["edge_episodes"]) == 22
    assert not s["converged"] and s["success_rate"] == 0.0 == s["success_rate_greedy"]
    saved = load_run(tmp_path, env=TwoPoints())
    assert saved.her and [float(r) for r in saved.evaluate()[0].success_rate] == [0.0]


@pytest.mark.slow  # ~2 min of CPU: both rows' driver programs compile
def test_table_runs_lsts_and_dirl_c_rows_with_her_edges(tmp_path):
    """`lsts table` with LSTS-HER and DiRL^c-HER rows end to end (the toy): each row's every-step
    interactions, its curve, and the table's files."""
    from lsts_jax.experiment import run_table

    configs = {"lsts": replace(TINY, chunk_iterations=4), "dirl_c": CFG}
    out = tmp_path / "table"
    res = run_table(TwoPoints(), None, "two_points", parse_spec(SPEC), configs, [0, 1], out=str(out),
                    eval_episodes=2, progress=False, checkpoint_every=0)
    assert list(res["results"]) == ["lsts", "dirl_c"]
    dc = res["results"]["dirl_c"]
    assert [s["interactions"] for s in dc["seeds"]] == [118, 118]
    assert all(sum(s["edge_interactions"]) < s["interactions"] for s in dc["seeds"])  # roll-ins on top
    assert all(len(s["curve"]["interactions"]) == 3 for s in dc["seeds"])
    assert (out / "results.json").exists() and (out / "table.md").exists()
