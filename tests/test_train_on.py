"""Training on after convergence to a fixed evaluation budget (``train_until`` / ``lsts table --set train_until=N``).

The paper's t-test compares success "after 1e7 interactions"; Algorithm 1 stops at convergence. With
``train_until`` a converged LSTS run keeps training its learned path's edges (weakest first), a converged
flat baseline keeps training its one policy, and the table reads interactions to converge from
``converged_at``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax import make
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.curricula.lsts import LSTSConfig, learned_path_mask, make_run, train_on_edge
from lsts_jax.spec import parse_spec
from tests.test_baselines import _FakeAlgo

TINY = LSTSConfig(
    ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
    teacher=teacher_lib.TeacherConfig(episodes_per_step=4, window=8),
    budget=8 * 8 * 12,
    chunk_iterations=3,
)
PATH = (1, 3, 4)  # Door-Key: q0 -Key2-> q2 -Door-> q3 -Goal-> q4


@pytest.fixture(scope="module")
def doorkey():
    env, params = make("doorkey")
    return env, params, parse_spec(env.default_spec)


@pytest.fixture(scope="module")
def runs(doorkey):
    env, params, spec = doorkey
    return make_run(TINY, env, params, spec), make_run(dataclasses.replace(TINY, train_until=8 * 8 * 9), env, params,
                                                       spec)


def _learned(run, s, edges=PATH, cur=PATH[0]):
    """``s`` with the spec learned along ``edges`` (as if each had converged), ``cur`` the teacher's edge."""
    t = s.teacher
    for e in edges:
        t = teacher_lib.on_learned(t, jnp.int32(e), run.arrays, run.config.teacher)
    return s.replace(teacher=t, cur_edge=jnp.int32(cur), converged_at=s.interactions)


@pytest.mark.slow  # over 30 s on a 2-core CPU with a cold compilation cache
def test_train_on_trains_only_the_learned_path_until_train_until(runs):
    algo1, train_on = runs
    s = _learned(train_on, train_on.chunk(train_on.init(jax.random.PRNGKey(0))))
    assert bool(s.teacher.done) and [int(e) for e in teacher_lib.learned_path(s.teacher, train_on.arrays)
                                     if e >= 0] == list(PATH)
    assert not bool(algo1.running(s))  # Algorithm 1 stops at the accepting node
    assert bool(train_on.running(s))
    end = jax.jit(lambda st: jax.lax.while_loop(train_on.running, train_on._iteration, st))(s)
    assert int(end.interactions) == train_on.config.train_until
    # convergence bookkeeping is frozen: when, what was learned, what was discarded
    assert int(end.converged_at) == int(s.converged_at)
    np.testing.assert_array_equal(np.asarray(end.teacher.status), np.asarray(s.teacher.status))
    # the path's edges trained (their policies moved, their episodes counted); the others did not
    moved = np.array([any(not np.array_equal(np.asarray(a)[e], np.asarray(b)[e])
                          for a, b in zip(jax.tree.leaves(s.learner.params), jax.tree.leaves(end.learner.params),
                                          strict=True)) for e in range(train_on.num_edges)])
    assert moved[PATH[0]] and not moved[[e for e in range(train_on.num_edges) if e not in PATH]].any()
    episodes = np.asarray(end.edge_episodes - s.edge_episodes)
    assert episodes[PATH[0]] > 0 and episodes[[0, 2]].sum() == 0
    assert int(end.teacher_steps) > int(s.teacher_steps)  # train-on steps are logged as teacher steps
    assert int(end.log.length) == int(s.log.length) + int(end.teacher_steps - s.teacher_steps)


def test_train_on_draws_path_edges_by_their_failure_rate(runs):
    _, run = runs
    s = _learned(run, jax.jit(run.init)(jax.random.PRNGKey(0)))
    tcfg = run.config.teacher
    # windows full of outcomes: Key2 always succeeds (1 % floor), Door fails 30 %, Goal 10 %
    rates = {1: 1.0, 3: 0.7, 4: 0.9}
    hist = np.zeros(np.asarray(s.teacher.hist).shape, np.float32)
    for e, r in rates.items():
        hist[e, : int(round(r * tcfg.history))] = 1.0
    t = s.teacher.replace(hist=jnp.asarray(hist), hist_count=jnp.full_like(s.teacher.hist_count, tcfg.history))
    measured = np.asarray(teacher_lib.success_rate(t, tcfg))
    assert measured[1] == 1.0 and measured[3] < measured[4] < 1.0  # the windows read what was written
    draws = np.asarray(jax.vmap(lambda k: train_on_edge(t, run.arrays, tcfg, k))(
        jax.random.split(jax.random.PRNGKey(1), 4000)))
    freq = {e: float(np.mean(draws == e)) for e in range(run.num_edges)}
    fail = np.asarray([max(1 - measured[e], 0.01) for e in PATH])
    for e, w in zip(PATH, fail / fail.sum(), strict=True):
        assert freq[e] == pytest.approx(w, abs=0.03), (e, freq)
    assert freq[0] == freq[2] == 0.0  # never off the learned path
    mask = np.asarray(learned_path_mask(t, run.arrays, run.num_edges))
    assert mask.tolist() == [e in PATH for e in range(run.num_edges)]


def test_train_on_is_validated_and_off_by_default(doorkey):
    assert LSTSConfig().train_until == 0
    with pytest.raises(ValueError, match="train_until .* must not exceed budget"):
        dataclasses.replace(TINY, train_until=TINY.budget + 1)
    with pytest.raises(ValueError, match="train_until must be an integer >= 0"):
        dataclasses.replace(TINY, train_until=-1)
    with pytest.raises(ValueError, match="train_until must be an integer >= 0"):
        dataclasses.replace(TINY, train_until=1.5e3)


def test_eval_budget_reaches_every_algorithm_that_can_train_on():
    from lsts_jax import experiment

    sizes = {"budget": 2_000_000}
    with_eval = experiment.table_configs(experiment.ALGOS, overrides={**sizes, "train_until": 1_000_000})
    plain = experiment.table_configs(experiment.ALGOS, overrides=sizes)
    for algo in experiment.ALGOS:
        want = 0 if algo in ("dirl", "dirl_c") else 1_000_000  # DiRL ends when Dijkstra pops F
        assert getattr(with_eval[algo], "train_until", 0) == want, algo
        assert getattr(plain[algo], "train_until", 0) == 0, algo
    with pytest.raises(ValueError, match=r"train_until \(3000000\) must not exceed budget"):
        experiment.table_configs(experiment.ALGOS, overrides={**sizes, "train_until": 3_000_000})


def test_eval_budget_cli_errors_are_one_line(capsys):
    from lsts_jax.cli import main

    assert main(["table", "--quick", "--set", "budget=1e5", "--set", "train_until=2e5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--set" in err and "train_until (200000) must not exceed budget" in err and len(err.splitlines()) == 1


def test_flat_baseline_trains_on_after_convergence(doorkey):
    """Scratch / GSRS: a converged run keeps its loop going until ``train_until``; without it, it stops."""
    from lsts_jax.curricula import scratch

    env, params, spec = doorkey
    ppo = PPOConfig(num_envs=4, num_steps=8, update_epochs=1, num_minibatches=1, network=NetworkConfig(hidden=8))
    cfg = scratch.FullTaskConfig(ppo=ppo, episode_budget=20, budget=320, chunk_iterations=2)
    on = scratch.make_run(dataclasses.replace(cfg, train_until=256), env, params, spec)
    off = scratch.make_run(cfg, env, params, spec)
    s = on.init(jax.random.PRNGKey(0))
    s = s.replace(done=jnp.bool_(True), converged_at=s.interactions)
    assert not bool(off.running(s)) and bool(on.running(s))
    end = jax.jit(lambda st: jax.lax.while_loop(on.running, on._iteration, st))(s)
    assert int(end.interactions) == 256 and int(end.converged_at) == 0


def test_table_reads_interactions_to_converge_from_converged_at(doorkey, monkeypatch):
    """A row that trained on spent the evaluation budget; its table entry says when it converged."""
    from flax import struct

    from lsts_jax import experiment
    from lsts_jax.curricula.scratch import curve_append, curve_init

    @struct.dataclass
    class State:
        interactions: jax.Array
        done: jax.Array
        converged_at: jax.Array
        nan: jax.Array
        curve: object

        @property
        def finished(self):
            return self.nan

    class Run(_FakeAlgo):  # converges at 200 interactions, trains on to 500 (its own loop condition says so)
        def init(self, key):
            z = jnp.zeros((), jnp.int32)
            return State(z, jnp.array(False), z - 1, jnp.array(False), curve_init(8))

        def running(self, s):
            return s.interactions < 500

        def chunk(self, s):
            i = s.interactions + 100
            done = i >= 200
            return s.replace(interactions=i, done=done,
                             converged_at=jnp.where(done & (s.converged_at < 0), i, s.converged_at),
                             curve=curve_append(s.curve, i, jnp.float32(1.0)))

        def converged(self, s):
            return s.done

        def make_evaluate(self, episodes):
            return lambda s, key: jnp.float32(1.0)

    _, _, spec = doorkey
    r = experiment.run_algorithm(Run(spec, "lsts"), [0, 1], progress=False)
    for seed in r["seeds"]:
        assert seed["interactions"] == 500 and seed["converged_at"] == 200
        assert seed["interactions_to_converge"] == 200
    assert r["aggregate"]["interactions_mean"] == 200 and r["aggregate"]["spent_interactions_mean"] == 500
    md = experiment.markdown_table({"lsts": r}, 10_000)
    assert "(0.000 +- 0.000) e6" in md  # 200 interactions
    t = experiment.ttest({"lsts": r, "scratch": r}, eval_budget=500)
    assert "at 500 interactions (earlier converged runs trained on)" in experiment.format_ttest(t)
