"""LSTS end to end: masked per-edge PPO, GAE, roll-in edge tasks, vmap over seeds, resume, CLI errors."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special

from envs_jax import make
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPO, PPOConfig, Transition, gae
from lsts_jax.algorithms import make_algo
from lsts_jax.config import apply_overrides, preset
from lsts_jax.curricula.lsts import LSTSConfig, make_run
from lsts_jax.driver import TrainingError, train
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import EdgeTaskEnv, TaskConfig, make_context

TINY = LSTSConfig(
    ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
    teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8),
    budget=8 * 8 * 12,
    chunk_iterations=3,
)


@pytest.fixture(scope="module")
def doorkey():
    env, params = make("doorkey")
    return env, params, parse_spec(env.default_spec)


@pytest.fixture(scope="module")
def tiny_run(doorkey):
    env, params, spec = doorkey
    return make_run(TINY, env, params, spec)


# ---------------------------------------------------------------------------------------------- PPO
def test_gae_matches_hand_computation():
    gamma, lam = 0.9, 0.8
    r = jnp.array([[1.0], [0.0], [2.0]])
    v = jnp.array([[0.5], [0.4], [0.3]])
    d = jnp.array([[False], [True], [False]])
    last = jnp.array([1.0])
    adv, ret = gae(r, v, d, last, gamma, lam)
    # t=2: delta = 2 + 0.9*1.0 - 0.3 = 2.6 ; t=1 (done): delta = 0 - 0.4 = -0.4, adv=-0.4
    # t=0: delta = 1 + 0.9*0.4 - 0.5 = 0.86, adv = 0.86 + 0.9*0.8*(-0.4) = 0.572
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [0.572, -0.4, 2.6], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ret), np.asarray(adv + v), rtol=1e-6)


def test_masked_update_leaves_other_edges_bit_identical():
    cfg = PPOConfig(num_envs=4, num_steps=4, update_epochs=2, num_minibatches=2, network=NetworkConfig(hidden=8))
    learner = PPO(cfg, num_actions=3, num_edges=3)
    obs = jnp.zeros((5,), jnp.float32)
    state = learner.init(jax.random.PRNGKey(0), obs)
    # Take one update with data on every edge so Adam moments are non-zero everywhere.
    key = jax.random.PRNGKey(1)
    T, B = 4, 4

    def batch(edges, k):
        ko, kr = jax.random.split(k)
        return Transition(
            obs=jax.random.normal(ko, (T, B, 5)),
            edge=jnp.broadcast_to(jnp.asarray(edges), (T, B)),
            learn=jnp.ones((T, B), bool),
            action=jnp.zeros((T, B), jnp.int32),
            logp=jnp.full((T, B), -1.1),
            value=jnp.zeros((T, B)),
            reward=jax.random.uniform(kr, (T, B)),
            done=jnp.zeros((T, B), bool),
        )

    update = jax.jit(learner.update)
    state, _ = update(state, batch([0, 1, 2, 0], key), jnp.zeros(B), key)
    # Now data only for edge 1 (edge 2 appears but is masked out by learn=False).
    tr = batch([1, 1, 2, 2], jax.random.PRNGKey(2))
    tr = tr.replace(learn=tr.edge == 1)
    new, metrics = update(state, tr, jnp.zeros(B), jax.random.PRNGKey(3))
    for e, should_change in ((0, False), (1, True), (2, False)):
        def take(tree, e=e):
            return jax.tree.leaves(jax.tree.map(lambda x: x[e], tree))

        old_p, new_p = take(state.params), take(new.params)
        old_o, new_o = take(state.opt_state), take(new.opt_state)
        same_p = all(np.array_equal(a, b) for a, b in zip(old_p, new_p, strict=True))
        same_o = all(np.array_equal(a, b) for a, b in zip(old_o, new_o, strict=True))
        assert same_p != should_change, f"edge {e} params changed={not same_p}"
        assert same_o != should_change, f"edge {e} optimizer state changed={not same_o}"
    assert float(metrics["samples"][1]) > 0 and float(metrics["samples"][2]) == 0


    # The focus update (LSTS's train_edges="current") trains the same edge to the same result, with only
    # the focus edge's parameters gathered, and leaves every other edge bit-identical.
    focused, fmetrics = jax.jit(learner.update)(state, tr, jnp.zeros(B), jax.random.PRNGKey(3), jnp.array([1]))
    for e in range(3):
        got = jax.tree.leaves(jax.tree.map(lambda x, e=e: x[e], focused.params))
        want = jax.tree.leaves(jax.tree.map(lambda x, e=e: x[e], new.params))
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert float(fmetrics["samples"][1]) == float(metrics["samples"][1])
    # Focusing on an edge without learning samples changes nothing at all.
    idle, _ = jax.jit(learner.update)(state, tr, jnp.zeros(B), jax.random.PRNGKey(3), jnp.array([2]))
    for a, b in zip(jax.tree.leaves(idle.params), jax.tree.leaves(state.params), strict=True):
        assert np.array_equal(a, b)


def _adam_count(state) -> np.ndarray:
    """int[E]: Adam steps each edge has taken (optax.chain(clip, adam) -> ScaleByAdamState.count)."""
    return np.asarray(state.opt_state[1][0].count)


def test_kl_stop_and_rollback_act_only_on_the_edge_that_moved():
    """ppo.target_kl stops an edge's update once its KL to the rollout policy exceeds 1.5 x target_kl.

    Edge 0 gets large advantages (its policy moves: one step, then its KL is over the tiny target and it
    stops); edge 1 gets zero rewards and values (zero advantages, no entropy bonus: its policy gets no
    gradient, its KL stays 0, so it takes all its epochs x minibatches steps).
    """
    base = PPOConfig(num_envs=4, num_steps=4, update_epochs=3, num_minibatches=2, ent_coef=0.0,
                     network=NetworkConfig(hidden=8))
    T, B = 4, 4
    k = jax.random.PRNGKey(4)
    edge = jnp.broadcast_to(jnp.array([0, 1, 0, 1]), (T, B))
    tr = Transition(
        obs=jax.random.normal(k, (T, B, 5)),
        edge=edge,
        learn=jnp.ones((T, B), bool),
        action=jax.random.randint(jax.random.PRNGKey(5), (T, B), 0, 3),
        logp=jnp.zeros((T, B)),
        value=jnp.zeros((T, B)),
        reward=jnp.where(edge == 0, jax.random.normal(jax.random.PRNGKey(6), (T, B)) * 5.0, 0.0),
        done=jnp.ones((T, B), bool),
    )
    counts, params = {}, {}
    for name, target in (("off", None), ("tiny", 1e-12), ("huge", 1e9)):
        learner = PPO(dataclasses.replace(base, target_kl=target), num_actions=3, num_edges=2)
        state = learner.init(jax.random.PRNGKey(0), jnp.zeros((5,)))
        logits, _ = learner.apply(state.params, tr.obs.reshape(T * B, 5), tr.edge.reshape(-1))
        logp = jnp.take_along_axis(jax.nn.log_softmax(logits), tr.action.reshape(-1, 1), -1).reshape(T, B)
        tr = tr.replace(logp=logp)  # on-policy: both edges' KL is exactly 0 before the first step
        new, metrics = jax.jit(learner.update)(state, tr, jnp.zeros(B), jax.random.PRNGKey(7))
        counts[name], params[name] = _adam_count(new), new.params
        if name == "tiny":
            assert np.asarray(metrics["kl_stopped"]).tolist() == [True, False]
    steps = base.update_epochs * base.num_minibatches
    assert counts["off"].tolist() == [steps, steps]
    assert counts["tiny"].tolist() == [1, steps]
    # a target the update never reaches changes nothing
    for a, b in zip(jax.tree.leaves(params["off"]), jax.tree.leaves(params["huge"]), strict=True):
        assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="ppo.target_kl must be > 0"):
        PPOConfig(target_kl=0.0)

    # ppo.rollback_kl: edge 0's update moved its policy (KL > 0 > the tiny bound), so edge 0 keeps its
    # parameters and Adam state from before the update; edge 1's policy did not move, so its update (the
    # critic's) is kept.
    learner = PPO(dataclasses.replace(base, rollback_kl=1e-12), num_actions=3, num_edges=2)
    state = learner.init(jax.random.PRNGKey(0), jnp.zeros((5,)))
    new, metrics = jax.jit(learner.update)(state, tr, jnp.zeros(B), jax.random.PRNGKey(7))
    assert np.asarray(metrics["rolled_back"]).tolist() == [True, False]
    assert float(metrics["update_kl"][0]) > 0 and float(metrics["update_kl"][1]) == 0
    # update_kl is the exact KL(old || new) over the 3 actions, averaged over each edge's samples (by hand
    # here), with "new" the update that was rolled back: the same update without the rollback
    moved, _ = jax.jit(PPO(base, num_actions=3, num_edges=2).update)(state, tr, jnp.zeros(B), jax.random.PRNGKey(7))
    obs, e = tr.obs.reshape(T * B, 5), tr.edge.reshape(-1)
    lp_old, lp_new = (scipy.special.log_softmax(np.asarray(learner.apply(p, obs, e)[0], np.float64), -1)
                      for p in (state.params, moved.params))
    by_hand = (np.exp(lp_old) * (lp_old - lp_new)).sum(-1)  # ~1e-4 here: float32 round-off is ~1e-7
    np.testing.assert_allclose(np.asarray(learner.action_kl(state.params, moved.params, obs, e)), by_hand,
                               rtol=1e-2, atol=5e-7)
    np.testing.assert_allclose(float(metrics["update_kl"][0]), by_hand[np.asarray(e) == 0].mean(), rtol=1e-2)
    assert by_hand[np.asarray(e) == 0].min() > 1e-6 and np.all(by_hand[np.asarray(e) == 1] == 0)
    for e, kept in ((0, True), (1, False)):
        old_leaves = jax.tree.leaves(jax.tree.map(lambda x, e=e: x[e], (state.params, state.opt_state)))
        new_leaves = jax.tree.leaves(jax.tree.map(lambda x, e=e: x[e], (new.params, new.opt_state)))
        same = all(np.array_equal(a, b) for a, b in zip(old_leaves, new_leaves, strict=True))
        assert same == kept, f"edge {e}: rolled back = {same}"
    assert _adam_count(new).tolist() == [0, steps]
    # a rollout's stored log-probabilities of the old policy stand in for its forward pass: same check
    stored = jax.nn.log_softmax(learner.apply(state.params, obs, tr.edge.reshape(-1))[0]).reshape(T, B, 3)
    new2, metrics2 = jax.jit(learner.update)(state, tr.replace(log_probs=stored), jnp.zeros(B), jax.random.PRNGKey(7))
    np.testing.assert_allclose(np.asarray(metrics2["update_kl"]), np.asarray(metrics["update_kl"]),
                               rtol=1e-5, atol=1e-7)
    assert np.asarray(metrics2["rolled_back"]).tolist() == [True, False]
    for a, b in zip(jax.tree.leaves(new.params), jax.tree.leaves(new2.params), strict=True):
        assert np.array_equal(a, b)


# ------------------------------------------------------------------------------------- edge tasks
def test_rollin_follows_learned_path_then_trains_target(doorkey):
    """With Key2 learned, an episode for Key2->Door first runs Key2's policy (roll-in), then trains e3."""
    env, params, spec = doorkey
    arrays = spec.arrays_for(env.propositions)
    tcfg = teacher_lib.TeacherConfig()
    t = teacher_lib.init(arrays, tcfg)
    t = teacher_lib.on_learned(t, jnp.int32(1), arrays, tcfg)  # Key2 learned -> e3 (q2 -Door-> q3) active
    assert int(t.status[3]) == teacher_lib.ACTIVE
    task_env = EdgeTaskEnv(env, params, arrays, TaskConfig(edge_budget=100))
    ctx = make_context(t, arrays, jnp.int32(3))
    obs, s = jax.jit(task_env.reset)(jax.random.PRNGKey(0), ctx)
    assert int(s.exec_edge) == 1 and not bool(s.learning) and int(s.node) == 0
    # Scripted Key2: face north, forward x4 (to (1,3)... (1,2)), pick up at (1,1).
    step = jax.jit(task_env.step)
    turn = {0: [0], 1: [0, 0], 2: [1], 3: []}[int(s.env.agent_dir)]  # to face north (3)
    infos = []
    for a in turn + [2, 2, 2, 2, 2, 3]:
        obs, s, info = step(jax.random.PRNGKey(1), s, jnp.int32(a), ctx)
        infos.append(info)
    last = infos[-1]
    assert bool(last.success) and int(last.edge) == 1 and bool(last.rollin) and not bool(last.record)
    assert int(s.node) == 2 and int(s.exec_edge) == 3 and bool(s.learning)
    assert not any(bool(i.episode_done) for i in infos)


def test_other_out_edge_fails_reach_avoid(doorkey):
    """Learning Key2 from q0, picking up Key1 triggers the other out-edge of q0: failure."""
    env, params, spec = doorkey
    arrays = spec.arrays_for(env.propositions)
    t = teacher_lib.init(arrays, teacher_lib.TeacherConfig())
    task_env = EdgeTaskEnv(env, params, arrays, TaskConfig())
    ctx = make_context(t, arrays, jnp.int32(1))
    _, s = task_env.reset(jax.random.PRNGKey(0), ctx)
    turn = {0: [], 1: [0], 2: [0, 0], 3: [1]}[int(s.env.agent_dir)]  # face east
    step = jax.jit(task_env.step)
    for a in turn + [2, 2, 2, 2, 2, 3]:  # walk to (6,7), pick up Key1 at (7,7)
        _, s, info = step(jax.random.PRNGKey(1), s, jnp.int32(a), ctx)
    assert bool(info.done) and not bool(info.success) and bool(info.episode_done) and bool(info.record)


# ------------------------------------------------------------------------------------------ the run
def test_run_counts_interactions_exactly(tiny_run):
    s = jax.jit(tiny_run.chunk)(jax.jit(tiny_run.init)(jax.random.PRNGKey(0)))
    assert int(s.iteration) == 3
    assert int(s.interactions) == 3 * 8 * 8
    assert int(s.edge_interactions.sum()) + int(s.rollin_interactions) <= int(s.interactions)
    assert int(s.edge_interactions.sum()) > 0


def test_one_compiled_evaluation_serves_both_policy_modes(tiny_run):
    """``train`` traces ``greedy``: each mode's result equals the evaluator built for that mode alone."""
    state = jax.jit(tiny_run.chunk)(jax.jit(tiny_run.init)(jax.random.PRNGKey(0)))
    # A finished teacher, so that the success rate is measured, not masked to 0.
    state = state.replace(teacher=state.teacher.replace(done=jnp.bool_(True)))
    key = jax.random.PRNGKey(7)
    traced = jax.jit(lambda s, k, g: tiny_run.evaluator(episodes=16, greedy=g)(s, k))
    results = {}
    for greedy in (False, True):
        static = jax.device_get(jax.jit(tiny_run.evaluator(episodes=16, greedy=greedy))(state, key))
        shared = jax.device_get(traced(state, key, jnp.asarray(greedy)))
        for a, b in zip(jax.tree.leaves(static), jax.tree.leaves(shared), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        results[greedy] = shared
    # The mode is not ignored: the argmax policy and the sampled one take different numbers of steps.
    assert int(results[False].interactions) != int(results[True].interactions)


@pytest.mark.slow  # over 30 s on a 2-core CPU with a cold compilation cache
def test_vmap_over_seeds_equals_single_runs(tiny_run):
    keys = jnp.stack([jax.random.PRNGKey(i) for i in range(4)])
    batched = jax.jit(jax.vmap(tiny_run.run))(keys)
    for i in range(4):
        single = jax.jit(tiny_run.run)(keys[i])
        assert int(single.interactions) == int(batched.interactions[i])
        np.testing.assert_array_equal(np.asarray(single.teacher.status), np.asarray(batched.teacher.status[i]))
        np.testing.assert_array_equal(np.asarray(single.edge_episodes), np.asarray(batched.edge_episodes[i]))
        np.testing.assert_allclose(
            np.asarray(single.teacher.q), np.asarray(batched.teacher.q[i]), rtol=1e-5, atol=1e-6
        )
        for a, b in zip(jax.tree.leaves(single.learner.params), jax.tree.leaves(batched.learner.params), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b[i]), rtol=1e-4, atol=1e-5)


def _strip_timing(summary):
    drop = {"compile_seconds", "wall_seconds", "run_seconds", "chunks", "finished", "calls", "resumed_chunks",
            "run_seconds_total", "compile_seconds_total", "wall_seconds_total"}
    return {k: v for k, v in summary.items() if k not in drop}


def _train(env, params, spec, config=TINY, algo="lsts", **kw):
    """``train`` of a freshly built algorithm on Door-Key."""
    return train(make_algo(algo, config, env, params, spec), env_name="doorkey", **kw)


RESUME_KW = dict(seeds=[0, 1], eval_episodes=8, progress=False)


@pytest.fixture(scope="module")
def full_tiny_run(doorkey, tmp_path_factory):
    """The uninterrupted TINY run that the interrupted-and-resumed runs must reproduce."""
    env, params, spec = doorkey
    return _train(env, params, spec, out=str(tmp_path_factory.mktemp("full")), **RESUME_KW)


def test_the_host_records_a_chunk_while_the_next_one_runs(doorkey, tmp_path, monkeypatch):
    """The driver dispatches chunk k + 1 before its host work on chunk k (metrics, checkpoint, progress), so
    the device does not wait for the host between chunks; every chunk is still recorded and checkpointed
    (a per-chunk checkpoint holds that chunk's state), the last one after the loop."""
    import lsts_jax.driver as driver
    from lsts_jax.metrics import ChunkLogger

    env, params, spec = doorkey
    events, launch, finish, log = [], driver.launch_chunk, driver.finish_chunk, ChunkLogger.log_chunk
    monkeypatch.setattr(driver, "launch_chunk", lambda *a: events.append("launch") or launch(*a))
    monkeypatch.setattr(driver, "finish_chunk", lambda *a: events.append("finish") or finish(*a))
    monkeypatch.setattr(ChunkLogger, "log_chunk",
                        lambda self, step, *a: events.append(f"record {step}") or log(self, step, *a))
    out = _train(env, params, spec, out=str(tmp_path / "run"), max_chunks=3, **RESUME_KW)
    assert out["chunks"] == 3
    assert events == ["launch", "finish", "launch", "record 1", "finish", "launch", "record 2", "finish",
                      "record 3"]
    steps = sorted(int(d) for d in os.listdir(tmp_path / "run" / "checkpoints") if d.isdigit())
    assert steps and steps[-1] == 3


def test_resume_reproduces_uninterrupted_run(doorkey, full_tiny_run, tmp_path, capsys):
    env, params, spec = doorkey
    kw = RESUME_KW
    full = full_tiny_run
    part = _train(env, params, spec, out=str(tmp_path / "cut"), max_chunks=2, **kw)
    assert part["chunks"] == 2 and not part["finished"]
    capsys.readouterr()
    resumed = _train(env, params, spec, out=str(tmp_path / "cut"), resume=True, **(kw | {"progress": True}))
    # the resume line says what the call spent before its first chunk (a long run's checkpoint is large)
    assert re.search(r"resumed from checkpoint step 2 in .* \(compile [0-9.]+ s, restore [0-9.]+ s\)",
                     capsys.readouterr().err)
    assert resumed["chunks"] == full["chunks"]
    assert _strip_timing(resumed) == _strip_timing(full)
    # timing over both calls: the *_total fields add the first call's share
    assert full["calls"] == 1 and full["resumed_chunks"] == 0 and full["run_seconds_total"] == full["run_seconds"]
    assert resumed["calls"] == 2 and resumed["resumed_chunks"] == 2
    # the first call's share is its run time up to its last checkpoint (<= its run_seconds, which also
    # counts that save)
    assert resumed["run_seconds"] < resumed["run_seconds_total"] <= part["run_seconds"] + resumed["run_seconds"]
    assert resumed["compile_seconds_total"] == pytest.approx(
        part["compile_seconds"] + resumed["compile_seconds"], rel=1e-6)
    assert resumed["wall_seconds_total"] > resumed["wall_seconds"] + part["compile_seconds"]
    on_disk = json.loads((tmp_path / "cut" / "summary.json").read_text())
    for key in ("env", "algo", "spec", "config", "device", "jax_version", "compile_seconds", "wall_seconds",
                "seeds", "aggregate", "env_config"):
        assert key in on_disk
    assert on_disk["env_config"]["max_steps_in_episode"] == 500  # every constructor option, defaults included
    for s in on_disk["seeds"]:
        for key in ("seed", "converged", "interactions", "success_rate", "eval_episodes", "path",
                    "learned_edges", "discarded_edges", "edge_interactions"):
            assert key in s
        assert s["interactions"] == TINY.budget
    assert (tmp_path / "cut" / "curves.csv").stat().st_size > 0
    assert (tmp_path / "cut" / "curves.png").stat().st_size > 0
    assert on_disk["env_options"] == {}
    # a resume with other environment options is refused before anything compiles
    with pytest.raises(TrainingError, match="different env_options"):
        _train(env, params, spec, out=str(tmp_path / "cut"), resume=True,
              env_options={"max_steps_in_episode": 100}, **kw)


def test_sigterm_stops_training_after_the_chunk_and_resume_finishes_it(doorkey, full_tiny_run, tmp_path,
                                                                       monkeypatch):
    """SIGTERM (``timeout``, a scheduler) during a chunk: the run finishes that chunk, saves it even when
    ``checkpoint_every`` has not elapsed, writes a summary with ``finished: false`` and restores the old
    handler; ``resume=True`` then ends where the uninterrupted run ends."""
    import signal

    from lsts_jax.checkpoint import RunCheckpointer

    env, params, spec = doorkey
    kw, full = RESUME_KW, full_tiny_run
    real, calls = jax.block_until_ready, {"n": 0}

    def block_and_signal(x):
        calls["n"] += 1
        if calls["n"] == 1:  # the first chunk's: the signal arrives while it runs
            os.kill(os.getpid(), signal.SIGTERM)
        return real(x)

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(jax, "block_until_ready", block_and_signal)
    cut = str(tmp_path / "cut")
    part = _train(env, params, spec, out=cut, checkpoint_every=1e9, **kw)
    monkeypatch.setattr(jax, "block_until_ready", real)
    assert signal.getsignal(signal.SIGTERM) == before
    assert part["chunks"] == 1 and not part["finished"]
    assert RunCheckpointer(os.path.join(cut, "checkpoints")).latest_step() == 1
    assert json.loads((tmp_path / "cut" / "summary.json").read_text())["finished"] is False
    resumed = _train(env, params, spec, out=cut, resume=True, checkpoint_every=1e9, **kw)
    assert _strip_timing(resumed) == _strip_timing(full)
    # with checkpoint_every the chunks in between are not saved, the last one is
    assert RunCheckpointer(os.path.join(cut, "checkpoints")).latest_step() == full["chunks"]


def test_train_deadline_stops_after_one_chunk(doorkey):
    """``deadline`` in the past: one chunk runs (a call always has one to save), then the run stops and the
    summary says it is not finished."""
    env, params, spec = doorkey
    s = _train(env, params, spec, seeds=[0], eval_episodes=4, progress=False, deadline=0.0)
    assert s["chunks"] == 1 and not s["finished"]
    with pytest.raises(ValueError, match="checkpoint_every must be >= 0 seconds"):
        _train(env, params, spec, seeds=[0], progress=False, checkpoint_every=-1.0)


# ------------------------------------------------------------------------------------------ config
def test_overrides_and_validation():
    cfg = apply_overrides(preset("quick"), {"ppo.lr": "3e-4", "teacher.eps": "0.3", "task.start": "reset"})
    assert cfg.ppo.lr == 3e-4 and cfg.teacher.eps == 0.3 and cfg.task.start == "reset"
    with pytest.raises(ValueError, match="unknown config field 'ppo.lrr'"):
        apply_overrides(cfg, {"ppo.lrr": "1"})
    with pytest.raises(ValueError, match="task.start must be one of"):
        apply_overrides(cfg, {"task.start": "teleport"})
    with pytest.raises(ValueError, match="num_minibatches"):
        PPOConfig(num_envs=3, num_steps=3, num_minibatches=2)
    # optional numbers that are off by default take a float, an int or "none"
    assert apply_overrides(cfg, {"ppo.target_kl": "0.02"}).ppo.target_kl == 0.02
    assert apply_overrides(cfg, {"ppo.target_kl": "none"}).ppo.target_kl is None
    # an optional number that is on can be switched off, and a number that is not optional cannot
    on = apply_overrides(cfg, {"ppo.rollback_kl": "0.3"})
    assert on.ppo.rollback_kl == 0.3 and apply_overrides(on, {"ppo.rollback_kl": "None"}).ppo.rollback_kl is None
    with pytest.raises(ValueError, match="ppo.lr must be a number, got 'none'"):
        apply_overrides(cfg, {"ppo.lr": "none"})
    with pytest.raises(ValueError, match="ppo.rollback_kl must be a number or none, got 'low'"):
        apply_overrides(cfg, {"ppo.rollback_kl": "low"})
    with pytest.raises(ValueError, match="ppo.target_kl must be a number or none"):
        apply_overrides(cfg, {"ppo.target_kl": "low"})


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_bad_eval_episodes_fails_before_training(doorkey, monkeypatch, bad):
    """The Python API checks ``eval_episodes`` up front, not after a whole training run (as the CLI does)."""
    import lsts_jax.driver as train_mod
    import lsts_jax.experiment as experiment

    def no_build(*a, **k):
        raise AssertionError("started a run before checking eval_episodes")

    env, params, spec = doorkey
    algo = make_algo("lsts", TINY, env, params, spec)
    monkeypatch.setattr(algo, "init", no_build)
    monkeypatch.setattr(train_mod, "seed_sharding", no_build)
    monkeypatch.setattr(experiment, "run_algorithm", no_build)
    with pytest.raises(ValueError, match="eval_episodes must be an integer >= 1"):
        train(algo, env_name="doorkey", seeds=[0], eval_episodes=bad, progress=False)
    with pytest.raises(ValueError, match="eval_episodes must be an integer >= 1"):
        experiment.run_table(env, params, "doorkey", spec, {"lsts": TINY}, [0], eval_episodes=bad, progress=False)


def test_positive_int_checks_keep_configs_to_python_ints():
    """Arguments such as ``eval_episodes`` take numpy integers; config fields stay Python ints (they go to JSON)."""
    from types import SimpleNamespace

    from lsts_jax.validation import require_positive_int, require_positive_ints

    require_positive_int("eval_episodes", np.int64(3))
    with pytest.raises(ValueError, match="ppo.num_envs must be an integer >= 1, got "):
        require_positive_ints(SimpleNamespace(num_envs=np.int64(3)), ("num_envs",), "ppo.")


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "lsts_jax.cli", *args], capture_output=True, text=True, timeout=120,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )


@pytest.mark.parametrize(
    "args, needle",
    [
        (["train", "--spec", "(Key1 | Key2 ; Door"], "position"),
        (["train", "--spec", "Key3 ; Door"], "cannot label 'Key3'"),
        (["train", "--seeds", "zero"], "--seeds expects"),
        (["train", "--set", "ppo.nope=1"], "unknown config field"),
        (["train", "--time-limit", "0"], "--time-limit must be a finite number > 0"),
        (["train", "--checkpoint-every", "-1"], "--checkpoint-every must be a finite number >= 0"),
    ],
)
def test_cli_bad_input_is_one_line(args, needle):
    r = _cli(*args)
    assert r.returncode == 2
    assert needle in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_cli_train_stopped_early_exits_3_and_says_how_to_continue(monkeypatch, tmp_path, capsys):
    """A run stopped by --time-limit or SIGTERM (``finished: false``) exits 3 with the --resume hint; the
    deadline reaches ``train``."""
    import lsts_jax.cli as cli

    seen = {}

    def fake_train(*a, **k):
        seen.update(k)
        seed = {"seed": 0, "converged": False, "interactions": 65_536, "rollin_interactions": 0,
                "success_rate": 0.0, "success_rate_greedy": 0.0, "path": [], "learned_edges": [],
                "discarded_edges": []}
        return {"algo": "lsts", "env": "doorkey", "spec": "Key1", "seeds": [seed], "device": "cpu", "chunks": 2,
                "finished": False, "compile_seconds": 1.0, "wall_seconds": 2.0, "calls": 2,
                "run_seconds_total": 10.0, "compile_seconds_total": 3.0, "wall_seconds_total": 14.0,
                "aggregate": {"converged_fraction": 0.0, "interactions_mean": 65_536.0, "interactions_std": 0.0,
                              "success_mean": 0.0, "success_std": 0.0, "success_greedy_mean": 0.0}}

    monkeypatch.setattr("lsts_jax.driver.train", fake_train)
    rc = cli.main(["train", "--seeds", "1", "--time-limit", "30", "--checkpoint-every", "60",
                   "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert rc == 3
    assert "INCOMPLETE: stopped after 2 chunks at 65,536 interactions per seed" in out and "--resume" in out
    assert "over 2 calls: run 10.0s  compile 3.0s  wall 14.0s" in out
    assert seen["checkpoint_every"] == 60.0 and seen["time_limit"] == 30.0


def test_final_table_keeps_its_headers_when_piped(capsys):
    """Off a terminal (CI logs, `| tee`) rich would squeeze the table into 80 columns and cut the headers."""
    from lsts_jax.cli import _print_final_table

    seed = {"seed": 0, "converged": True, "interactions": 174_080, "rollin_interactions": 28_197,
            "success_rate": 0.92, "success_rate_greedy": 0.0, "path": ["Key2", "Door", "Goal"],
            "learned_edges": [1, 3, 4], "discarded_edges": [0, 2]}
    summary = {"algo": "lsts", "env": "doorkey", "spec": "(Key1 | Key2) ; Door ; Goal ensuring !Lava",
               "seeds": [seed], "device": "cpu:cpu x1", "compile_seconds": 19.3, "wall_seconds": 65.4,
               "aggregate": {"converged_fraction": 1.0, "interactions_mean": 174_080.0, "interactions_std": 0.0,
                             "success_mean": 0.92, "success_std": 0.0, "success_greedy_mean": 0.0}}
    _print_final_table(summary)
    out = capsys.readouterr().out
    for cell in ("converged", "interactions", "discarded", "174,080", "Key2 -> Door -> Goal", "[0, 2]"):
        assert cell in out, cell
    assert "\u2026" not in out  # no header or cell cut with an ellipsis


def test_reset_start_mode_begins_at_the_source_node(doorkey):
    """start='reset' (reference run): an episode for Key2->Door starts at q2 carrying Key2, no roll-in."""
    env, params, spec = doorkey
    arrays = spec.arrays_for(env.propositions)
    tcfg = teacher_lib.TeacherConfig()
    t = teacher_lib.on_learned(teacher_lib.init(arrays, tcfg), jnp.int32(1), arrays, tcfg)
    task_env = EdgeTaskEnv(env, params, arrays, TaskConfig(start="reset"))
    ctx = make_context(t, arrays, jnp.int32(3))
    _, s = jax.jit(task_env.reset)(jax.random.PRNGKey(0), ctx)
    assert int(s.node) == 2 and int(s.exec_edge) == 3 and bool(s.learning)
    labels = np.asarray(env.labels(s.env, params))
    assert labels[env.propositions.index("Key2")] and not labels[env.propositions.index("Door")]


def test_reset_mode_tests_an_edge_from_s0_through_its_learned_route(doorkey):
    """``task.start="reset"`` trains from hand-built node starts, but a greedy test episode (``test``) starts
    at S0 and rolls in along the learned route (appendix B's eq. 1), so the test reads the edge where the
    chain runs it; ``test_start="start"`` tests from the hand-built start as well; LSTS's greedy share starts
    its first episodes as tests, and after a greedy env's episode ends its next one is a test again."""
    env, params, spec = doorkey
    arrays = spec.arrays_for(env.propositions)
    tcfg = teacher_lib.TeacherConfig()
    t = teacher_lib.on_learned(teacher_lib.init(arrays, tcfg), jnp.int32(1), arrays, tcfg)
    ctx = make_context(t, arrays, jnp.int32(3))  # q2 -Door-> q3, with Key2 (edge 1) learned
    task_env = EdgeTaskEnv(env, params, arrays, TaskConfig(start="reset"))
    _, s = task_env.reset(jax.random.PRNGKey(0), ctx, True)
    assert int(s.node) == 0 and int(s.exec_edge) == 1 and not bool(s.learning)  # rolls in through Key2
    _, s = task_env.reset(jax.random.PRNGKey(0), ctx, False)
    assert int(s.node) == 2 and int(s.exec_edge) == 3 and bool(s.learning)
    plain = EdgeTaskEnv(env, params, arrays, TaskConfig(start="reset", test_start="start"))
    _, s = plain.reset(jax.random.PRNGKey(0), ctx, True)
    assert int(s.node) == 2 and bool(s.learning)
    with pytest.raises(ValueError, match="task.test_start must be one of"):
        TaskConfig(test_start="anywhere")
    # a greedy env (may_continue=False) that finishes its episode starts the next from S0
    _, s = task_env.reset(jax.random.PRNGKey(1), ctx, False)
    s = s.replace(seg_t=jnp.int32(task_env.config.edge_budget - 1))  # its last step: a time-out ends it
    _, greedy_next, _ = task_env.step(jax.random.PRNGKey(2), s, jnp.int32(0), ctx, False)
    _, sampled_next, _ = task_env.step(jax.random.PRNGKey(2), s, jnp.int32(0), ctx, True)
    assert int(greedy_next.node) == 0 and int(sampled_next.node) == 2
    # LSTS: the greedy share's first episodes are tests (at S0), the other envs start at their node
    cfg = dataclasses.replace(TINY, task=TaskConfig(start="reset"))
    run = make_run(cfg, env, params, parse_spec("Key2 ; Door"))
    st = run.init(jax.random.PRNGKey(0))
    g = cfg.num_greedy_envs
    assert g > 0 and (np.asarray(st.envs.state.node) == 0).all()  # the first edge starts at S0 anyway
    assert run.greedy_envs is not None and int(np.asarray(run.greedy_envs).sum()) == g


def test_keep_tested_params_gives_a_newly_learned_edge_the_parameters_its_test_read(doorkey):
    """``keep_tested_params``: the iteration that marks an edge learned drops that edge's update; other edges
    and the default (False) keep it. A ``!Lava`` edge holds at the first step, so it converges at once."""
    env, params, _ = doorkey
    spec = parse_spec("!Lava ; Key1")
    results = {}
    for keep in (False, True):
        cfg = dataclasses.replace(TINY, keep_tested_params=keep, greedy_fraction=0.0, budget=8 * 8 * 40,
                                  confirm_learned=False)
        run = make_run(cfg, env, params, spec)
        step = jax.jit(run._iteration)
        s = run.init(jax.random.PRNGKey(3))
        for _ in range(40):
            prev, s = s, step(s)
            if int(s.teacher.status[0]) == teacher_lib.LEARNED:
                break
        assert int(s.teacher.status[0]) == teacher_lib.LEARNED and int(prev.teacher.status[0]) != teacher_lib.LEARNED
        first = lambda tree, e: jax.tree.map(lambda x: np.asarray(x[e]), tree)  # noqa: E731
        same = jax.tree.map(np.array_equal, first(s.learner.params, 0), first(prev.learner.params, 0))
        results[keep] = all(jax.tree.leaves(same))
        untouched = jax.tree.map(np.array_equal, first(s.learner.params, 1), first(prev.learner.params, 1))
        assert all(jax.tree.leaves(untouched))  # edge 1 was not trained in that iteration either way
    assert results == {False: False, True: True}
    with pytest.raises(ValueError, match="keep_tested_params must be a bool"):
        dataclasses.replace(TINY, keep_tested_params=1)


def test_the_evaluation_compiled_ahead_of_time_gives_the_summarys_numbers(tiny_run):
    """``compile_evaluation`` (what ``train`` compiles beside the run) evaluates exactly as the plain jit
    path of ``evaluate_seeds`` does; ``Background`` hands back its value, or None when it raised."""
    from lsts_jax.driver import Background, compile_evaluation, evaluate_seeds

    keys = jnp.stack([jax.random.PRNGKey(s) for s in (0, 1)])
    state = jax.jit(jax.vmap(tiny_run.init))(keys)
    program = Background(compile_evaluation, tiny_run, state, 2, 8).result()
    assert program is not None
    a = evaluate_seeds(tiny_run, state, [0, 1], 8)
    b = evaluate_seeds(tiny_run, state, [0, 1], 8, compiled=program)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert Background(lambda: 1 / 0).result() is None


def test_overlapped_compiles_give_the_plain_programs_and_raise_what_failed(tiny_run):
    """``compile_programs`` compiles the init in a thread while it traces the chunk, and the evaluation
    while the chunk compiles: the programs compute what plain ``jit`` computes, and a compile that fails in
    its thread raises in the caller (only the evaluation's failure is swallowed, as ``Background``'s)."""
    from lsts_jax import compile_cache
    from lsts_jax.driver import Background, compile_programs, evaluate_seeds

    keys = jnp.stack([jax.random.PRNGKey(s) for s in (0, 1)])
    init, chunk, shapes, evaluation = compile_programs(tiny_run, keys, eval_episodes=8)
    plain = jax.jit(jax.vmap(tiny_run.init))(keys)
    state = init(keys)
    for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(plain), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert jax.tree.structure(shapes) == jax.tree.structure(plain)
    after = chunk(state)
    options = compile_cache.compiler_options()  # the CPU's LLVM level changes float rounding: compare like with like
    plain_chunk = jax.jit(jax.vmap(tiny_run.chunk)).lower(plain).compile(options)
    for x, y in zip(jax.tree.leaves(after), jax.tree.leaves(plain_chunk(plain)), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    a = evaluate_seeds(tiny_run, after, [0, 1], 8)
    b = evaluate_seeds(tiny_run, after, [0, 1], 8, compiled=evaluation.result())
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert compile_programs(tiny_run, keys)[3] is None  # no evaluation asked for

    def broken(options):
        raise RuntimeError("XLA said no")

    with pytest.raises(RuntimeError, match="XLA said no"):
        Background(broken, {}).result(reraise=True)  # how compile_programs waits for the init's compile
    assert Background(broken, {}).result() is None


def test_a_stopped_table_row_says_where_each_edge_stands(doorkey, tmp_path, capsys):
    """A table row's progress line and its RowInterrupted carry each edge's teacher success and the seeds on
    which it is learned / discarded, so a long row stopped at its time limit (PandaPush2) shows which
    sub-task it was stuck on; results.json's ``interrupted`` keeps the list."""
    from lsts_jax import experiment
    from lsts_jax.results import edge_label

    env, params, spec = doorkey

    class StopAfterOne(experiment.StopRequest):
        def __init__(self):
            super().__init__()
            self.asked = 0

        def __call__(self) -> bool:
            self.asked += 1
            return self.asked > 2

    with pytest.raises(experiment.RowInterrupted) as stopped:
        experiment.run_algorithm(make_algo("lsts", TINY, env, params, spec), [0, 1], progress=True,
                                 compact_seeds="off", checkpoint_dir=str(tmp_path / "ck"), checkpoint_every=1e9,
                                 stop=StopAfterOne())
    edges = stopped.value.edges
    assert [e["edge"] for e in edges] == [edge_label(spec, e) for e in range(spec.num_edges)]
    for e in edges:
        assert 0.0 <= e["success_mean"] <= 1.0 and 0 <= e["learned_seeds"] + e["discarded_seeds"] <= 2
    err = capsys.readouterr().err
    assert "; edges: " + edges[0]["edge"] in err
