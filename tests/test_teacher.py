"""Teacher: config validation, sampling, Q updates, outcome ring buffer, convergence, bookkeeping."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lsts_jax import teacher as T
from lsts_jax.spec import parse_spec

APPENDIX = "(Key1 | Key2) ; Door ; Goal ensuring !Lava"
# appendix edge ids: 0 q0-Key1->q1, 1 q0-Key2->q2, 2 q1-Door->q3, 3 q2-Door->q3, 4 q3-Goal->q4
K1, K2, K1_DOOR, K2_DOOR, GOAL = range(5)


@pytest.fixture(scope="module")
def arrays():
    return parse_spec(APPENDIX).arrays


def bare_state(num_edges: int, config: T.TeacherConfig, num_nodes: int = 2) -> T.TeacherState:
    """A state with given statuses/Q filled in by the tests (no graph needed)."""
    return T.TeacherState(
        status=jnp.zeros(num_edges, jnp.int32),
        q=jnp.zeros(num_edges, jnp.float32),
        hist=jnp.zeros((num_edges, config.history), jnp.float32),
        hist_count=jnp.zeros(num_edges, jnp.int32),
        prev_score=jnp.zeros(num_edges, jnp.float32),
        has_prev=jnp.zeros(num_edges, bool),
        incoming=jnp.full(num_nodes, -1, jnp.int32),
        reached=jnp.zeros(num_nodes, bool).at[0].set(True),
        done=jnp.array(False),
        final_node=jnp.array(-1, jnp.int32),
        num_updates=jnp.array(0, jnp.int32),
    )


# ------------------------------------------------------------------------------------------ config
def test_config_defaults_are_the_reference_run():
    c = T.TeacherConfig()
    assert (c.eps, c.alpha, c.signal, c.episodes_per_step, c.window, c.threshold) == (
        0.5, 0.1, "progress", 200, 100, 0.93)
    assert c.min_count == 100 and c.history == 100
    assert T.TeacherConfig(plateau=True, window=10).history == 20
    assert T.TeacherConfig(min_episodes=5).min_count == 5
    hash(c)  # usable as a static jit argument


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"eps": 1.5}, "eps"),
        ({"eps": -0.1}, "eps"),
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": 2.0}, "alpha"),
        ({"signal": "slope"}, "signal"),
        ({"episodes_per_step": 0}, "episodes_per_step"),
        ({"window": 0}, "window"),
        ({"window": 2.5}, "window"),
        ({"threshold": 1.2}, "threshold"),
        ({"min_episodes": -1}, "min_episodes"),
        ({"plateau": "yes"}, "plateau"),
        ({"plateau_tol": -0.5}, "plateau_tol"),
    ],
)
def test_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"TeacherConfig\.{field} must"):
        T.TeacherConfig(**kwargs)


# -------------------------------------------------------------------------------------------- init
def test_init(arrays):
    s = T.init(arrays, T.TeacherConfig(window=8))
    assert s.status.tolist() == [T.ACTIVE, T.ACTIVE, T.INACTIVE, T.INACTIVE, T.INACTIVE]
    assert s.q.tolist() == [0.0, 0.0, -np.inf, -np.inf, -np.inf]
    assert s.hist.shape == (5, 8) and s.incoming.tolist() == [-1] * 5
    assert s.reached.tolist() == [True, False, False, False, False]
    assert not bool(s.done) and int(s.final_node) == -1


# ------------------------------------------------------------------------------------------ sample
E_SAMPLE = 6
CFGS = {eps: T.TeacherConfig(eps=eps) for eps in (0.0, 0.5, 1.0)}


@functools.cache
def jitted_sample(eps: float, with_candidates: bool):
    cfg = CFGS[eps]
    if with_candidates:
        return jax.jit(lambda s, k, c: T.sample(s, k, cfg, c))
    return jax.jit(lambda s, k: T.sample(s, k, cfg))


q_values = st.one_of(st.floats(-3, 3, width=32), st.just(-np.inf))


@settings(max_examples=200, deadline=None)
@given(
    status=st.lists(st.integers(0, 3), min_size=E_SAMPLE, max_size=E_SAMPLE),
    q=st.lists(q_values, min_size=E_SAMPLE, max_size=E_SAMPLE),
    seed=st.integers(0, 2**31 - 1),
    eps=st.sampled_from(sorted(CFGS)),
)
def test_sample_never_returns_a_non_active_edge(status, q, seed, eps):
    s = bare_state(E_SAMPLE, CFGS[eps])
    s = s.replace(status=jnp.array(status, jnp.int32), q=jnp.array(q, jnp.float32))
    e = int(jitted_sample(eps, False)(s, jax.random.key(seed)))
    if T.ACTIVE in status:
        assert 0 <= e < E_SAMPLE and status[e] == T.ACTIVE
    else:
        assert e == -1


@settings(max_examples=100, deadline=None)
@given(
    cand=st.lists(st.booleans(), min_size=E_SAMPLE, max_size=E_SAMPLE),
    q=st.lists(q_values, min_size=E_SAMPLE, max_size=E_SAMPLE),
    seed=st.integers(0, 2**31 - 1),
    eps=st.sampled_from(sorted(CFGS)),
)
def test_sample_never_returns_a_non_candidate(cand, q, seed, eps):
    s = bare_state(E_SAMPLE, CFGS[eps]).replace(q=jnp.array(q, jnp.float32))
    e = int(jitted_sample(eps, True)(s, jax.random.key(seed), jnp.array(cand)))
    assert (e == -1) if not any(cand) else (0 <= e < E_SAMPLE and cand[e])


def draw_many(state, eps, n=4000, candidates=None):
    keys = jax.random.split(jax.random.key(7), n)
    if candidates is None:
        f = jax.vmap(jitted_sample(eps, False), (None, 0))
        return np.asarray(f(state, keys))
    f = jax.vmap(jitted_sample(eps, True), (None, 0, None))
    return np.asarray(f(state, keys, candidates))


def test_sample_distribution():
    cfg = CFGS[0.0]
    status = jnp.array([1, 1, 1, 0, 1, 2], jnp.int32)
    q = jnp.array([0.5, 0.2, 0.5, 9.0, -1.0, 9.0], jnp.float32)
    s = bare_state(E_SAMPLE, cfg).replace(status=status, q=q)
    # greedy: ties between edges 0 and 2 broken uniformly; inactive/learned edges with larger Q never chosen
    freq = np.bincount(draw_many(s, 0.0), minlength=E_SAMPLE) / 4000
    assert set(np.flatnonzero(freq)) == {0, 2} and abs(freq[0] - 0.5) < 0.05
    # eps = 1: uniform over the 4 active edges
    freq = np.bincount(draw_many(s, 1.0), minlength=E_SAMPLE) / 4000
    np.testing.assert_allclose(freq[[0, 1, 2, 4]], 0.25, atol=0.04)
    assert freq[[3, 5]].sum() == 0
    # eps = 0.5: greedy half the time plus a uniform share
    freq = np.bincount(draw_many(s, 0.5), minlength=E_SAMPLE) / 4000
    np.testing.assert_allclose(freq[[0, 1, 2, 4]], [0.375, 0.125, 0.375, 0.125], atol=0.04)
    # all candidates at -inf (LSTS^ct continuation into inactive edges): uniform among them
    cand = jnp.array([False, False, False, True, False, True])
    s2 = s.replace(q=jnp.full(E_SAMPLE, -jnp.inf))
    freq = np.bincount(draw_many(s2, 0.0, candidates=cand), minlength=E_SAMPLE) / 4000
    np.testing.assert_allclose(freq[[3, 5]], 0.5, atol=0.05)


# ------------------------------------------------------------------------------------------ update
def test_update_progress_and_return(arrays):
    cfg = T.TeacherConfig()
    s = T.init(arrays, cfg)
    s = T.update(s, K2, 0.4, cfg)  # first step: r = 0.4 - 0
    assert float(s.q[K2]) == pytest.approx(0.04)
    s = T.update(s, K2, 0.9, cfg)  # r = 0.5
    assert float(s.q[K2]) == pytest.approx(0.1 * 0.5 + 0.9 * 0.04)
    s = T.update(s, K2, 0.6, cfg)  # negative progress
    assert float(s.q[K2]) == pytest.approx(0.1 * -0.3 + 0.9 * (0.05 + 0.036))
    assert float(s.prev_score[K2]) == pytest.approx(0.6) and int(s.num_updates) == 3
    assert float(s.q[K1]) == 0.0  # other edges untouched

    ret = T.TeacherConfig(signal="return", alpha=0.5)
    s = T.init(arrays, ret)
    s = T.update(s, K1, 0.8, ret)
    s = T.update(s, K1, 0.8, ret)
    assert float(s.q[K1]) == pytest.approx(0.5 * 0.8 + 0.5 * 0.4)


def test_update_apply_false_and_non_active(arrays):
    cfg = T.TeacherConfig()
    s = T.init(arrays, cfg)
    s = jax.jit(lambda s, a: T.update(s, K1, 0.7, cfg, apply=a))(s, jnp.array(False))
    assert float(s.q[K1]) == 0.0 and float(s.prev_score[K1]) == pytest.approx(0.7) and bool(s.has_prev[K1])
    s = T.update(s, K1, 0.9, cfg)  # progress relative to the stored 0.7
    assert float(s.q[K1]) == pytest.approx(0.02)
    s = T.update(s, GOAL, 1.0, cfg)  # inactive: Q stays -inf
    assert float(s.q[GOAL]) == -np.inf
    learned = T.on_learned(s, K1, arrays, cfg)
    assert float(T.update(learned, K1, 1.0, cfg).q[K1]) == -np.inf
    same = T.update(s, -1, 1.0, cfg)  # no edge: no-op
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), same, s))


# ------------------------------------------------------------------------------------------ record
def test_record_ring_buffer_order():
    cfg = T.TeacherConfig(window=4)
    s = bare_state(3, cfg)
    rec = jax.jit(T.record)
    s = rec(s, jnp.array([0, 1, 0, 0, 2]), jnp.array([1.0, 1.0, 0.0, 1.0, 0.0]),
            jnp.array([True, True, True, True, False]))
    assert s.hist_count.tolist() == [3, 1, 0]
    assert s.hist[0].tolist() == [1.0, 0.0, 1.0, 0.0]
    assert s.hist[1].tolist() == [1.0, 0.0, 0.0, 0.0]
    # wraps around: slot 3, then slots 0 and 1 (overwriting the oldest)
    s = rec(s, jnp.array([0, 0, 0]), jnp.array([0.0, 0.0, 0.0]), jnp.ones(3, bool))
    assert s.hist_count[0] == 6 and s.hist[0].tolist() == [0.0, 0.0, 1.0, 0.0]
    np.testing.assert_allclose(T.success_rate(s, cfg), [0.25, 1.0, 0.0])
    # more than H outcomes for one edge in one call: the last H are kept, in order
    s = rec(s, jnp.full(7, 2), jnp.array([1, 1, 1, 0, 1, 0, 0], bool), jnp.ones(7, bool))
    assert s.hist_count[2] == 7
    order = [(7 - 1 - j) % 4 for j in range(4)]  # newest first
    assert [float(s.hist[2, i]) for i in order] == [0.0, 0.0, 1.0, 0.0]
    # out-of-range edge ids are ignored
    s2 = rec(s, jnp.array([-1, 3]), jnp.ones(2), jnp.ones(2, bool))
    assert s2.hist_count.tolist() == s.hist_count.tolist()


def test_success_rate_uses_only_the_last_window():
    cfg = T.TeacherConfig(window=3)
    s = bare_state(1, cfg)
    s = T.record(s, jnp.zeros(5, jnp.int32), jnp.array([1.0, 1.0, 0.0, 0.0, 1.0]), jnp.ones(5, bool))
    assert float(T.success_rate(s, cfg)[0]) == pytest.approx(1 / 3)
    s = T.record(bare_state(1, cfg), jnp.zeros(2, jnp.int32), jnp.ones(2), jnp.ones(2, bool))
    assert float(T.success_rate(s, cfg)[0]) == 1.0  # partial window: mean of what is there


# ---------------------------------------------------------------------------------------- converged
def test_converged_needs_more_than_min_episodes_and_threshold():
    cfg = T.TeacherConfig(window=10, threshold=0.85)
    conv = jax.jit(lambda s: T.converged(s, 0, cfg))
    s = T.record(bare_state(1, cfg), jnp.zeros(10, jnp.int32), jnp.ones(10), jnp.ones(10, bool))
    assert not bool(conv(s))  # exactly 10 recorded: needs more than 10
    s = T.record(s, jnp.zeros(1, jnp.int32), jnp.zeros(1), jnp.ones(1, bool))
    assert bool(conv(s))  # 11 recorded, last 10 = 9/10 > 0.85
    cfg2 = T.TeacherConfig(window=10, threshold=0.9)
    assert not bool(T.converged(s, 0, cfg2))  # strict: 0.9 is not > 0.9
    assert bool(T.converged(s, 0, T.TeacherConfig(window=10, threshold=0.89)))
    assert bool(T.converged(s, 0, T.TeacherConfig(window=10, threshold=0.5, min_episodes=3)))
    assert not bool(T.converged(s, -1, cfg))


def test_converged_plateau():
    cfg = T.TeacherConfig(window=5, threshold=0.7, plateau=True, plateau_tol=0.1)
    rising = jnp.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 1], jnp.float32)
    s = T.record(bare_state(1, cfg), jnp.zeros(10, jnp.int32), rising, jnp.ones(10, bool))
    recent, before = T.window_means(s, cfg)
    assert (float(recent[0]), float(before[0])) == (1.0, 0.0)
    assert not bool(T.converged(s, 0, cfg))  # still improving
    flat = T.record(s, jnp.zeros(5, jnp.int32), jnp.ones(5), jnp.ones(5, bool))
    assert bool(T.converged(flat, 0, cfg))
    assert bool(T.converged(s, 0, T.TeacherConfig(window=5, threshold=0.7)))  # without the plateau test
    with pytest.raises(ValueError, match="plateau"):
        T.window_means(s, T.TeacherConfig(window=5))


# --------------------------------------------------------------------------------- graph bookkeeping
def test_on_learned_appendix_bookkeeping_and_routes(arrays):
    cfg = T.TeacherConfig()
    learn = jax.jit(lambda s, e: T.on_learned(s, e, arrays, cfg))
    s = T.init(arrays, cfg)
    s = T.update(s, K1, 0.5, cfg)
    s = learn(s, K2)
    assert s.status.tolist() == [T.ACTIVE, T.LEARNED, T.INACTIVE, T.ACTIVE, T.INACTIVE]
    assert s.q[K1] == pytest.approx(0.05) and s.q[K2] == -np.inf and s.q[K2_DOOR] == 0.0
    assert s.incoming.tolist() == [-1, -1, K2, -1, -1] and s.reached.tolist() == [1, 0, 1, 0, 0]
    assert T.learned_path(s, arrays).tolist() == [-1, -1, -1, -1]
    assert T.path_to(s, arrays, 2).tolist() == [K2, -1, -1, -1]
    s = learn(s, K2_DOOR)  # converging into q3 discards the Key1 route
    assert s.status.tolist() == [T.DISCARDED, T.LEARNED, T.DISCARDED, T.LEARNED, T.ACTIVE]
    assert s.q.tolist() == [-np.inf, -np.inf, -np.inf, -np.inf, 0.0] and not bool(s.done)
    s = learn(s, GOAL)
    assert bool(s.done) and int(s.final_node) == 4
    assert s.status.tolist() == [T.DISCARDED, T.LEARNED, T.DISCARDED, T.LEARNED, T.LEARNED]
    assert jax.jit(T.learned_path)(s, arrays).tolist() == [K2, K2_DOOR, GOAL, -1]
    route = np.asarray(jax.jit(T.rollin_route)(s, arrays))
    expected = np.full((5, 5), -1)
    expected[0, [2, 3, 4]] = K2
    expected[2, [3, 4]] = K2_DOOR
    expected[3, 4] = GOAL
    np.testing.assert_array_equal(route, expected)
    assert int(T.sample(s, jax.random.key(0), cfg)) == -1  # nothing left to sample


def test_on_learned_keeps_learned_edges(arrays):
    """With Key1 learned first, converging Key2 -> Door discards Key1 -> Door but keeps Key1 learned."""
    cfg = T.TeacherConfig()
    s = T.init(arrays, cfg)
    for e in (K1, K2, K2_DOOR):
        s = T.on_learned(s, e, arrays, cfg)
    assert s.status.tolist() == [T.LEARNED, T.LEARNED, T.DISCARDED, T.LEARNED, T.ACTIVE]
    route = T.rollin_route(s, arrays)
    assert route[0, 1] == K1 and route[0, 3] == K2 and route[1, 3] == -1
    assert T.on_learned(s, -1, arrays, cfg).status.tolist() == s.status.tolist()


# ----------------------------------------------------------------------------- scripted LSTS run
# Fake learner: success probability of an edge = clip(episodes it got so far / RAMP, 0, 0.99).
# Key1 and Key2 learn fast, Key2 -> Door and Door -> Goal too, Key1 -> Door (the long way) very slowly.
RAMP = jnp.array([300.0, 400.0, 1e6, 400.0, 300.0])
MAX_STEPS = 200


def scripted_run(key, arrays, cfg: T.TeacherConfig):
    """One jitted while_loop of Algorithm 1 (without continuation): sample, play x episodes, record, update,
    converged -> on_learned; stops when an accepting node is learned."""
    x = cfg.episodes_per_step

    def cond(c):
        s, _, _, steps, _ = c
        return ~s.done & (steps < MAX_STEPS)

    def body(c):
        s, key, n, steps, bad = c
        key, k_sample, k_play = jax.random.split(key, 3)
        e = T.sample(s, k_sample, cfg)
        bad = bad | (e < 0) | (s.status[e] != T.ACTIVE)
        p = jnp.clip((n[e] + jnp.arange(x)) / RAMP[e], 0.0, 0.99)
        outcomes = jax.random.bernoulli(k_play, p)
        s = T.record(s, jnp.full(x, e), outcomes, jnp.ones(x, bool))
        n = n.at[e].add(x)
        conv = T.converged(s, e, cfg)
        s = T.update(s, e, outcomes.mean(), cfg, apply=~conv)
        s = jax.lax.cond(conv, lambda t: T.on_learned(t, e, arrays, cfg), lambda t: t, s)
        return s, key, n, steps + 1, bad

    init = (T.init(arrays, cfg), key, jnp.zeros(5, jnp.int32), jnp.int32(0), jnp.array(False))
    s, _, n, steps, bad = jax.lax.while_loop(cond, body, init)
    return s, n, steps, bad, T.learned_path(s, arrays)


@pytest.fixture(scope="module")
def runs(arrays):
    cfg = T.TeacherConfig()
    run = jax.jit(functools.partial(scripted_run, arrays=arrays, cfg=cfg))
    single = run(jax.random.key(0))
    many = jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(1), 64))
    return single, many, run


def test_scripted_run_reproduces_the_appendix(runs):
    (s, n, steps, bad, path), _, _ = runs
    assert not bool(bad)
    assert bool(s.done) and int(s.final_node) == 4 and int(steps) < MAX_STEPS
    assert s.status[K1_DOOR] == T.DISCARDED
    assert path.tolist() == [K2, K2_DOOR, GOAL, -1]
    assert all(s.status[e] == T.LEARNED for e in (K2, K2_DOOR, GOAL))
    assert s.status[K1] in (T.LEARNED, T.DISCARDED)
    assert int(n[K1_DOOR]) < int(n.sum()) // 2  # the unpromising edge got the smaller share


def test_scripted_run_vmapped_over_64_seeds(runs):
    _, (s, n, steps, bad, path), run = runs
    assert s.status.shape == (64, 5)
    assert not bool(bad.any())
    assert bool(s.done.all()) and bool((s.final_node == 4).all()) and int(steps.max()) < MAX_STEPS
    assert bool((s.status[:, K1_DOOR] == T.DISCARDED).all())
    np.testing.assert_array_equal(path, np.tile([K2, K2_DOOR, GOAL, -1], (64, 1)))
    assert len({tuple(r) for r in np.asarray(n).tolist()}) > 1  # seeds differ
    # reproducible: the same key gives the same run, vmapped or not
    one = run(jax.random.split(jax.random.key(1), 64)[5])
    np.testing.assert_array_equal(one[1], n[5])
    np.testing.assert_array_equal(one[0].q, s.q[5])


def test_progress_line_shows_each_edges_window_success_and_status(arrays, capsys):
    """``lsts train``'s line-mode progress: per edge the teacher's windowed success (mean over seeds) and the
    number of seeds on which it is learned (L) / discarded (D)."""
    from types import SimpleNamespace

    from lsts_jax.driver import Progress
    from lsts_jax.results import edge_label

    spec = parse_spec(APPENDIX)
    cfg = T.TeacherConfig()
    one = T.init(arrays, cfg)
    # seed 0: Key1 won 3 of 4 episodes and is learned; seed 1: Key1 won 1 of 4, Key2 is discarded
    s0 = T.record(one, jnp.full(4, K1), jnp.array([1.0, 1.0, 0.0, 1.0]), jnp.ones(4, bool))
    s0 = s0.replace(status=s0.status.at[K1].set(T.LEARNED))
    s1 = T.record(one, jnp.full(4, K1), jnp.array([0.0, 0.0, 1.0, 0.0]), jnp.ones(4, bool))
    s1 = s1.replace(status=s1.status.at[K2].set(T.DISCARDED))
    teacher = jax.tree.map(lambda a, b: jnp.stack([a, b]), s0, s1)
    state = SimpleNamespace(teacher=teacher, interactions=np.array([100, 200]), teacher_steps=np.array([3, 4]))
    labels = [edge_label(spec, e) for e in range(spec.num_edges)]
    bar = Progress(enabled=True, edge_labels=labels, teacher=cfg)
    bar.update([0, 1], state, budget=1000)
    err = capsys.readouterr().err
    assert "0/2 seeds converged" in err
    assert f"{labels[K1]} 0.50 L1 D0" in err  # (0.75 + 0.25) / 2
    assert f"{labels[K2]} 0.00 L0 D1" in err
    assert Progress(enabled=True).edge_text(state) == ""  # no labels / teacher: the old line
    assert "outcomes" not in bar.edge_states(state)[K1]  # PPO edges: no outcome counts

    # DDPG + HER edges count their teacher episodes by outcome: the line and the stopped row's record show
    # the sums over seeds, so an edge stuck at 0 says whether its episodes break a constraint or time out
    counts = np.zeros((2, spec.num_edges, 4), np.int32)
    counts[0, K1] = [3, 1, 0, 0]
    counts[1, K1] = [1, 2, 4, 5]
    her = SimpleNamespace(**vars(state), edge_outcomes=counts)
    row = bar.edge_states(her)[K1]
    assert row["outcomes"] == {"success": 4, "broken": 3, "timeout": 4, "rollin_failed": 5}
    line = bar.edge_text(her)
    assert line.startswith("; edges [success/broken/timeout/failed roll-in]: ")
    assert f"{labels[K1]} 0.50 L1 D0 [4/3/4/5]" in line and f"{labels[K2]} 0.00 L0 D1 [0/0/0/0]" in line


def test_the_incomplete_lines_name_each_edges_outcomes(capsys):
    """``lsts table``'s INCOMPLETE lines: the stopped row's checkpoint and each edge's state, with the outcome
    counts where the row's edges have them (DDPG + HER)."""
    from lsts_jax.cli import print_incomplete

    edges = [{"edge": "q0->q1 p1", "success_mean": 0.96, "learned_seeds": 4, "discarded_seeds": 0,
              "outcomes": {"success": 700, "broken": 3, "timeout": 20, "rollin_failed": 0}},
             {"edge": "q1->q3 p2", "success_mean": 0.0, "learned_seeds": 0, "discarded_seeds": 0,
              "outcomes": {"success": 0, "broken": 410, "timeout": 90, "rollin_failed": 12}}]
    print_incomplete({"algo": "lsts", "interactions_mean": 2.5e6, "checkpoint": "/ck/lsts", "edges": edges})
    out = capsys.readouterr().out
    assert "INCOMPLETE: lsts stopped at 2,500,000 interactions per seed; its state is in /ck/lsts" in out
    assert ("q1->q3 p2: success 0.00, learned on 0 seed(s), discarded on 0; its teacher episodes so far: "
            "0 success, 410 broken, 90 time-out, 12 failed roll-in") in out
    print_incomplete({"algo": "gsrs", "interactions_mean": 10, "checkpoint": None,
                      "edges": [{k: v for k, v in edges[0].items() if k != "outcomes"}]})
    out = capsys.readouterr().out
    assert "runs this one again" in out and out.rstrip().endswith("discarded on 0")
