"""The algorithms as the appendix states them: LSTS^ct trains its continuations, a failed roll-in is a failure
of the edge being learned, greedy convergence, and baselines without implementation handicaps."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax import make
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPO, PPOConfig
from lsts_jax.curricula.common import learn_iteration, per_edge_outcomes, reset_batch
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import EdgeTaskEnv, TaskConfig, make_context

# Door-Key edge ids of the default spec: 0 q0-Key1->q1, 1 q0-Key2->q2, 2 q1-Door->q3, 3 q2-Door->q3, 4 q3-Goal
KEY2, KEY2_DOOR = 1, 3
NORTH = 3


@pytest.fixture(scope="module")
def doorkey():
    env, params = make("doorkey")
    spec = parse_spec(env.default_spec)
    arrays = spec.arrays_for(env.propositions)
    assert arrays.edge_src.tolist()[KEY2] == 0 and arrays.edge_src.tolist()[KEY2_DOOR] == arrays.edge_dst.tolist()[KEY2]
    return env, params, arrays


class ScriptedPPO(PPO):
    """The edge-stacked PPO with a scripted behaviour policy: its update, values and masks are the real ones.

    ``script="key2"``: face north, walk up column x = 1 and pick up Key2 at (1, 1) from (1, 2) (the start is
    (1, 7) with a random heading); ``"spin"``: turn left for ever (every segment times out).
    """

    def __init__(self, config: PPOConfig, num_actions: int, num_edges: int, script: str):
        super().__init__(config, num_actions, num_edges)
        self.script = script

    def act_log_probs(self, params, obs, edge, key, greedy=False):
        logits, value = self.apply(params, obs, edge)
        if self.script == "spin":
            action = jnp.zeros(obs.shape[0], jnp.int32)
        else:
            heading = jnp.argmax(obs[..., 10:14].reshape(obs.shape[0], -1, 4).max(1), -1)
            ys = jnp.argmax(obs[..., 9].max(2), -1)  # the agent's row (obs is [B, y, x, C])
            action = jnp.where(heading != NORTH, 1, jnp.where(ys == 2, 3, 2)).astype(jnp.int32)
        log_probs = jax.nn.log_softmax(logits)
        logp = jnp.take_along_axis(log_probs, action[:, None], -1)[:, 0]
        return action, logp, value, log_probs


def _setup(doorkey, task: TaskConfig, script: str, teacher=None, target=KEY2, num_envs=4):
    env, params, arrays = doorkey
    tcfg = teacher_lib.TeacherConfig()
    teacher = teacher_lib.init(arrays, tcfg) if teacher is None else teacher
    task_env = EdgeTaskEnv(env, params, arrays, task, tcfg)
    cfg = PPOConfig(num_envs=num_envs, num_steps=24, update_epochs=1, num_minibatches=1,
                    network=NetworkConfig(hidden=8), rollback_kl=None)
    learner = ScriptedPPO(cfg, task_env.num_actions, arrays.edge_src.shape[0], script)
    ctx = make_context(teacher, arrays, jnp.int32(target))
    envs = reset_batch(task_env, jax.random.PRNGKey(0), ctx, num_envs)
    state = learner.init(jax.random.PRNGKey(1), envs.obs[0])
    return task_env, learner, state, envs, teacher, ctx


def _iterate(setup, **kw):
    """One ``learn_iteration``: (envs, teacher, learner_state, infos, nan), without the chunk metrics."""
    task_env, learner, state, envs, teacher, ctx = setup
    return learn_iteration(learner, task_env, state, envs, teacher, ctx, jax.random.PRNGKey(2),
                           jax.random.PRNGKey(3), learner.config.num_steps, jnp.zeros((), bool), **kw)[:5]


# ------------------------------------------------------------------------- 1. LSTS^ct continuations
def test_continuation_samples_reach_the_continuation_edges_update_and_outcome_ring(doorkey):
    """Key2 is learned for (active); after its success the episode goes on with Key2 -> Door (INACTIVE), whose
    steps are training data of that edge's PPO update and whose time-out is an outcome in its ring."""
    setup = _setup(doorkey, TaskConfig(edge_budget=10, continue_tasks=True), "key2")
    teacher = setup[4]
    assert int(teacher.status[KEY2_DOOR]) == teacher_lib.INACTIVE
    envs, teacher, new_state, infos, _ = _iterate(setup)
    cont = np.asarray(infos.edge) == KEY2_DOOR
    assert cont.any(), "the scripted Key2 pickup should start a continuation on Key2 -> Door"
    assert np.asarray(infos.learn)[cont].all(), "continuation steps must be training samples of their edge"
    assert int(teacher.hist_count[KEY2_DOOR]) > 0, "the continuation's outcome must reach the teacher's ring"
    old, new = setup[2].params, new_state.params
    moved = any(not np.array_equal(np.asarray(a)[KEY2_DOOR], np.asarray(b)[KEY2_DOOR])
                for a, b in zip(jax.tree.leaves(old), jax.tree.leaves(new), strict=True))
    assert moved, "the PPO update must train Key2 -> Door on its continuation samples"


def test_greedy_test_envs_take_no_continuation_tasks(doorkey):
    """Under LSTS^ct the sampled envs continue after the learned edge's success; the greedy envs, whose
    outcomes are the edge's test and whose steps train nothing, start the edge's next episode instead (a
    continuation would spread the test window over many more updates)."""
    setup = _setup(doorkey, TaskConfig(edge_budget=10, continue_tasks=True), "key2")
    greedy = jnp.array([True, True, False, False])
    _, teacher, _, infos, _ = _iterate(setup, greedy=greedy)
    on_door = np.asarray(infos.edge) == KEY2_DOOR  # [T, B]
    assert not on_door[:, :2].any(), "a greedy env ran a continuation task"
    assert on_door[:, 2:].any(), "the sampled envs should still continue into Key2 -> Door"
    # the ring holds the greedy envs' outcomes only: Key2's tests, none of the continuation edge
    assert int(teacher.hist_count[KEY2]) > 0 and int(teacher.hist_count[KEY2_DOOR]) == 0
    key2_ends = np.asarray(infos.done & (infos.edge == KEY2))[:, :2]
    restarted = np.asarray(infos.episode_done)[:, :2]
    assert (restarted[key2_ends]).all(), "a greedy env's Key2 segment must end its episode"


def test_a_held_edges_sampled_episodes_take_no_continuation_tasks(doorkey):
    """``confirm_sampled``: while Key2 is held, the envs that keep sampling it (``held_envs`` False) act with
    sampled actions but, like the greedy ones, end their episode with Key2: a hold tests the frozen chain.
    Without the hold the same envs continue into Key2 -> Door."""
    setup = _setup(doorkey, TaskConfig(edge_budget=10, continue_tasks=True), "key2")
    greedy = jnp.array([True, False, False, False])
    held_envs = jnp.array([True, True, False, False])  # envs 2, 3 keep sampling a held edge
    frozen = jnp.zeros(setup[4].status.shape, bool).at[KEY2].set(True)
    _, _, _, infos, _ = _iterate(setup, greedy=greedy, frozen=frozen, greedy_targets=frozen, held_envs=held_envs)
    assert not (np.asarray(infos.edge) == KEY2_DOOR).any(), "a held edge's episode ran a continuation task"
    key2_ends = np.asarray(infos.done & (infos.edge == KEY2))[:, 2:]
    assert key2_ends.any() and np.asarray(infos.episode_done)[:, 2:][key2_ends].all()
    _, _, _, free, _ = _iterate(setup, greedy=greedy)
    assert (np.asarray(free.edge)[:, 2:] == KEY2_DOOR).any(), "the sampling envs continue when nothing is held"


def test_without_continue_tasks_the_success_ends_the_episode(doorkey):
    setup = _setup(doorkey, TaskConfig(edge_budget=10), "key2")
    _, teacher, _, infos, _ = _iterate(setup)
    assert not (np.asarray(infos.edge) == KEY2_DOOR).any()
    assert int(teacher.hist_count[KEY2_DOOR]) == 0 and int(teacher.hist_count[KEY2]) > 0


# --------------------------------------------------------------------------- 2. failed roll-ins
def _key2_learned(doorkey):
    _, _, arrays = doorkey
    tcfg = teacher_lib.TeacherConfig()
    return teacher_lib.on_learned(teacher_lib.init(arrays, tcfg), jnp.int32(KEY2), arrays, tcfg)


@pytest.mark.parametrize("count", [True, False])
def test_a_failed_rollin_is_a_failure_of_the_target_edge(doorkey, count):
    """Learning Key2 -> Door, the frozen Key2 policy spins and its roll-in times out: with
    ``rollin_failures_count`` that is a recorded failure of Key2 -> Door (its success is from S0)."""
    setup = _setup(doorkey, TaskConfig(edge_budget=10), "spin", teacher=_key2_learned(doorkey), target=KEY2_DOOR)
    _, teacher, _, infos, _ = _iterate(setup, rollin_failures_count=count)
    failed = int(np.asarray(infos.rollin_failed).sum())
    assert failed >= 4  # 4 envs, 24 steps, 10-step roll-in segments
    assert int(teacher.hist_count[KEY2]) == 0  # the frozen roll-in edge records nothing
    if count:
        assert int(teacher.hist_count[KEY2_DOOR]) == failed
        assert float(np.asarray(teacher.hist[KEY2_DOOR]).sum()) == 0.0
        episodes, successes = per_edge_outcomes(infos, 5, rollin_failures_count=True)
        assert int(episodes[KEY2_DOOR]) == failed and int(successes[KEY2_DOOR]) == 0
    else:
        assert int(teacher.hist_count[KEY2_DOOR]) == 0


def test_rollin_failures_count_is_the_lsts_default():
    from lsts_jax.config import preset
    from lsts_jax.curricula.lsts import LSTSConfig

    assert LSTSConfig().rollin_failures_count and preset("quick").rollin_failures_count
    with pytest.raises(ValueError, match="rollin_failures_count"):
        LSTSConfig(rollin_failures_count=1)


# ---------------------------------------------------------------------------------- 3. greedy share
def test_greedy_envs_are_counted_kept_out_of_the_loss_and_fill_the_ring(doorkey):
    """With a greedy share, only the greedy envs' outcomes reach the teacher's ring; the sampling envs' are
    the step score; the greedy envs' steps are no training data."""
    setup = _setup(doorkey, TaskConfig(edge_budget=10), "key2")
    greedy = jnp.arange(4) < 1
    _, teacher, _, infos, _ = _iterate(setup, greedy=greedy)
    edge, rec = np.asarray(infos.edge), np.asarray(infos.record)
    n_greedy = int((rec[:, :1] & (edge[:, :1] == KEY2)).sum())
    assert n_greedy >= 1 and int(teacher.hist_count[KEY2]) == n_greedy
    episodes, _ = per_edge_outcomes(infos, 5, envs=~greedy)
    assert int(episodes[KEY2]) == int((rec[:, 1:] & (edge[:, 1:] == KEY2)).sum())


def test_a_held_edge_trains_nothing_and_every_episode_of_it_tests_greedily(doorkey):
    """``confirm_learned``'s held edge: its samples are no training data, and every env whose episode
    targets it acts greedily and feeds the ring (not only the greedy share); the step score gets none."""
    setup = _setup(doorkey, TaskConfig(edge_budget=10), "key2")
    greedy = jnp.arange(4) < 1
    held = jnp.zeros(5, bool).at[KEY2].set(True)
    _, teacher, _, infos, _ = _iterate(setup, greedy=greedy, frozen=held, greedy_targets=held)
    edge, rec = np.asarray(infos.edge), np.asarray(infos.record)
    assert not np.asarray(infos.learn).any()
    n_all = int((rec & (edge == KEY2)).sum())
    assert n_all > int((rec[:, :1] & (edge[:, :1] == KEY2)).sum()) and int(teacher.hist_count[KEY2]) == n_all
    from lsts_jax.curricula.common import tested_envs

    tested = tested_envs(greedy[None, :], held, infos.target)
    assert bool(tested.all())
    episodes, _ = per_edge_outcomes(infos, 5, envs=~tested)
    assert int(episodes[KEY2]) == 0


def test_confirm_holds_an_edge_then_learns_or_releases_it_on_a_fresh_window():
    """``edge_window.confirm``: a first pass holds the edge and restarts its window; a full fresh window that
    passes marks it learned, one that fails releases it."""
    from lsts_jax import cohorts, edge_window

    cfg = teacher_lib.TeacherConfig(window=4, threshold=0.7, min_episodes=1)
    teacher = teacher_lib.init(parse_spec("A").arrays, cfg)
    teacher = teacher.replace(hist_count=jnp.full_like(teacher.hist_count, 100))
    c = cohorts.init(1, 8)

    def fill(c, bucket, successes):
        n = len(successes)
        return cohorts.record(c, jnp.zeros(n, jnp.int32), jnp.asarray(successes), jnp.ones(n, bool),
                              jnp.full(n, bucket, jnp.int32))

    held, since, e = jnp.zeros(1, bool), jnp.full(1, -1, jnp.int32), jnp.int32(0)
    c = fill(c, 0, [True] * 4).replace(oldest=jnp.full(1, cohorts.NO_RUNNING, jnp.int32))
    passed, held, since = edge_window.confirm(c, teacher, cfg, held, since, e, jnp.int32(1))
    assert not bool(passed[0]) and bool(held[0]) and int(since[0]) == 1  # held, window restarts at bucket 1
    passed, held2, _ = edge_window.confirm(c, teacher, cfg, held, since, e, jnp.int32(1))
    assert not bool(passed[0]) and bool(held2[0])  # the old window does not count, nothing fresh yet
    good = fill(c, 1, [True, True, True, True])
    passed, held_g, _ = edge_window.confirm(good, teacher, cfg, held, since, e, jnp.int32(2))
    assert bool(passed[0]) and not bool(held_g[0])  # confirmed: learned
    bad = fill(c, 1, [True, False, False, True])
    passed, held_b, since_b = edge_window.confirm(bad, teacher, cfg, held, since, e, jnp.int32(2))
    assert not bool(passed[0]) and not bool(held_b[0]) and int(since_b[0]) == 1  # released, trains again


def test_confirm_holds_an_edge_only_when_its_second_test_passes_too():
    """``edge_window.confirm(also=...)`` (``sampled_test``): a passing greedy window does not hold the edge
    while the sampled window fails; it does once that passes."""
    from lsts_jax import cohorts, edge_window

    cfg = teacher_lib.TeacherConfig(window=4, threshold=0.7, min_episodes=1)
    teacher = teacher_lib.init(parse_spec("A").arrays, cfg)
    teacher = teacher.replace(hist_count=jnp.full_like(teacher.hist_count, 100))
    c = cohorts.record(cohorts.init(1, 8), jnp.zeros(4, jnp.int32), jnp.ones(4, bool), jnp.ones(4, bool),
                       jnp.zeros(4, jnp.int32)).replace(oldest=jnp.full(1, cohorts.NO_RUNNING, jnp.int32))
    held, since, e = jnp.zeros(1, bool), jnp.full(1, -1, jnp.int32), jnp.int32(0)
    _, held_no, since_no = edge_window.confirm(c, teacher, cfg, held, since, e, jnp.int32(1), also=jnp.zeros(1, bool))
    assert not bool(held_no[0]) and int(since_no[0]) == -1
    _, held_yes, _ = edge_window.confirm(c, teacher, cfg, held, since, e, jnp.int32(1), also=jnp.ones(1, bool))
    assert bool(held_yes[0])


def test_confirm_with_a_fresh_second_window_learns_only_when_both_pass():
    """``edge_window.confirm(also_fresh=...)`` (``confirm_sampled``): a held edge whose greedy fresh window
    passes waits for the second cohorts' fresh window; it is learned when that passes and released when
    that fails."""
    from lsts_jax import cohorts, edge_window

    cfg = teacher_lib.TeacherConfig(window=4, threshold=0.7, min_episodes=1)
    teacher = teacher_lib.init(parse_spec("A").arrays, cfg)
    teacher = teacher.replace(hist_count=jnp.full_like(teacher.hist_count, 100))

    def fill(successes, bucket=1):
        n = len(successes)
        c = cohorts.init(1, 8).replace(oldest=jnp.full(1, cohorts.NO_RUNNING, jnp.int32))
        return cohorts.record(c, jnp.zeros(n, jnp.int32), jnp.asarray(successes), jnp.ones(n, bool),
                              jnp.full(n, bucket, jnp.int32))

    held, since, e, nxt = jnp.ones(1, bool), jnp.ones(1, jnp.int32), jnp.int32(0), jnp.int32(2)
    greedy_ok = fill([True] * 4)
    waits = edge_window.confirm(greedy_ok, teacher, cfg, held, since, e, nxt, also_fresh=fill([True, True]))
    learned = edge_window.confirm(greedy_ok, teacher, cfg, held, since, e, nxt, also_fresh=fill([True] * 4))
    fails = edge_window.confirm(greedy_ok, teacher, cfg, held, since, e, nxt,
                                also_fresh=fill([True, False, False, True]))
    old_only = edge_window.confirm(greedy_ok, teacher, cfg, held, since, e, nxt, also_fresh=fill([True] * 4, 0))
    assert [bool(r[0][0]) for r in (waits, learned, fails, old_only)] == [False, True, False, False]
    assert [bool(r[1][0]) for r in (waits, learned, fails, old_only)] == [True, False, False, True]


def test_confirm_sampled_keeps_sampling_envs_on_a_held_edge_and_learns_it_on_both_fresh_windows(doorkey):
    """``confirm_sampled=true``: while an edge is held, half of the sampling envs keep sampling with the
    frozen parameters and fill the sampled cohorts from the hold's bucket on; the edge is learned only with
    both fresh windows passing (the default). Off, every episode of a held edge is greedy."""
    import dataclasses

    from lsts_jax import edge_window
    from lsts_jax.curricula.lsts import LSTSConfig, make_run

    env, params, _ = doorkey
    base = LSTSConfig(
        ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
        teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8), budget=8 * 8 * 40, chunk_iterations=3,
        greedy_fraction=0.25, confirm_sampled=True)
    assert base.confirms_sampled and LSTSConfig().confirms_sampled
    assert not LSTSConfig(confirm_sampled=False).confirms_sampled
    assert not dataclasses.replace(base, sampled_test=False).confirms_sampled
    run = make_run(base, env, params, parse_spec("!Lava ; Key1"))
    assert np.asarray(run.held_greedy_envs).tolist() == [True] * 5 + [False] * 3  # 3 of the 6 sampling envs
    assert make_run(dataclasses.replace(base, confirm_sampled=False), env, params,
                    parse_spec("!Lava ; Key1")).held_greedy_envs is None
    step = jax.jit(run._iteration)
    s, fresh_sampled = run.init(jax.random.PRNGKey(3)), []
    for _ in range(12):
        before, s = s, step(s)
        if bool(before.held[0]):  # a held iteration: its sampled outcomes from the hold's bucket on
            fresh = np.asarray(s.sampled_cohorts.bucket[0]) >= int(before.since[0])
            fresh_sampled.append(float(np.asarray(s.sampled_cohorts.n[0])[fresh].sum()))
        if int(s.teacher.status[0]) == teacher_lib.LEARNED:
            ok = edge_window.passed("start", s.sampled_cohorts, s.teacher, base.teacher, since=before.since)
            assert bool(ok[0])  # learned with a passing fresh sampled window
            break
    assert int(s.teacher.status[0]) == teacher_lib.LEARNED and fresh_sampled and fresh_sampled[-1] >= 8
    with pytest.raises(ValueError, match="confirm_sampled must be a bool"):
        LSTSConfig(confirm_sampled=1)


def test_confirm_sampled_under_reset_starts_every_env_at_s0_while_an_edge_is_held(doorkey):
    """Under ``task.start="reset"`` a held edge's episodes all start at S0, and its fresh sampled window fills
    from the half of the sampling envs that keep sampling, not from the S0 share alone: only episodes that
    started at S0 (``EdgeEnvState.from_s0``) are filed, wherever they ran."""
    from lsts_jax.curricula.lsts import LSTSConfig, make_run

    env, params, _ = doorkey
    base = LSTSConfig(
        ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
        teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8), budget=8 * 8 * 40, chunk_iterations=3,
        greedy_fraction=0.25, task=TaskConfig(start="reset"))
    run = make_run(base, env, params, parse_spec("!Lava ; Key1"))
    assert np.asarray(run.held_greedy_envs).tolist() == [True] * 5 + [False] * 3
    assert np.asarray(run.s0_sampled_envs).tolist() == [False, False, True, True] + [False] * 4
    step = jax.jit(run._iteration)
    s, held_iterations = run.init(jax.random.PRNGKey(3)), 0
    s0_share = [True] * 4 + [False] * 4  # the greedy and the S0 share (every step ends a !Lava episode)
    for _ in range(4):
        before, s = s, step(s)
        filed = float(np.asarray(s.sampled_cohorts.n).sum() - np.asarray(before.sampled_cohorts.n).sum())
        from_s0 = np.asarray(s.envs.state.from_s0).tolist()
        if bool(before.held[0]):
            # 3 sampling envs x 8 steps, less the first step's episodes, begun before the hold at node starts
            # (the S0 share alone would file 2 x 8); every env's next episode starts at S0
            assert filed == 21.0 and from_s0 == [True] * 8
            held_iterations += 1
        elif int(before.cur_edge) == 0:
            assert filed == 16.0 and from_s0 == s0_share
    assert held_iterations == 1 and int(s.teacher.status[0]) == teacher_lib.LEARNED
    assert np.asarray(s.envs.state.from_s0).tolist() == s0_share  # the next edge trains from node starts


def test_sampled_test_files_the_sampling_envs_outcomes_and_gates_the_hold(doorkey):
    """``sampled_test=true``: the sampled cohorts get the sampling envs' outcomes (the greedy cohorts the
    greedy share's), and an edge whose sampled window has not passed is never held; false keeps one empty
    bucket and the greedy test alone."""
    import dataclasses

    from lsts_jax import edge_window
    from lsts_jax.curricula.lsts import LSTSConfig, make_run

    env, params, _ = doorkey
    base = LSTSConfig(
        ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
        teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8), budget=8 * 8 * 40, chunk_iterations=3,
        greedy_fraction=0.25, sampled_test=True)
    run = make_run(base, env, params, parse_spec("!Lava ; Key1"))
    step = jax.jit(run._iteration)
    s, holds = run.init(jax.random.PRNGKey(3)), 0
    assert run.config.tests_sampled and s.sampled_cohorts.n.shape[-1] > 1
    for _ in range(8):
        before = s
        s = step(s)
        newly_held = np.asarray(s.held & ~before.held)
        if newly_held.any():  # held only with a passing sampled window (the one this iteration's test read)
            ok = np.asarray(edge_window.passed("start", s.sampled_cohorts, s.teacher, base.teacher))
            assert ok[newly_held].all()
            holds += 1
        if int(s.teacher.status[0]) == teacher_lib.LEARNED:
            break
    assert holds >= 1  # the !Lava edge passes at once and is held
    assert float(np.asarray(s.sampled_cohorts.n).sum()) > 0 and float(np.asarray(s.cohorts.n).sum()) > 0
    off = make_run(dataclasses.replace(base, sampled_test=False), env, params, parse_spec("!Lava ; Key1"))
    assert not off.config.tests_sampled and off.init(jax.random.PRNGKey(0)).sampled_cohorts.n.shape[-1] == 1
    assert not dataclasses.replace(base, greedy_fraction=0.0).tests_sampled  # no greedy share: one test
    assert not LSTSConfig(window_order="completion", confirm_learned=False).tests_sampled  # the ring: one test
    with pytest.raises(ValueError, match="sampled_test must be a bool"):
        LSTSConfig(sampled_test="yes")


def test_reset_sampled_s0_starts_a_sampling_share_at_s0_and_only_it_feeds_the_sampled_test(doorkey):
    """``reset_sampled_s0`` (``task.start="reset"``): as many sampling envs as the greedy share start their
    episodes at S0 (first and after an episode ends), the others at the hand-built node start; only that share
    fills the sampled cohorts, and the cohorts of S0 episodes are sized for their roll-ins. Roll-in starts,
    ``test_start="start"`` and ``reset_sampled_s0=false`` keep every sampling env as it was."""
    import dataclasses

    from lsts_jax import cohorts, edge_window
    from lsts_jax.curricula.lsts import LSTSConfig, make_run

    env, params, arrays = doorkey
    base = LSTSConfig(
        ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
        teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8), budget=8 * 8 * 40, chunk_iterations=3,
        greedy_fraction=0.25, task=TaskConfig(start="reset"))
    assert base.num_greedy_envs == 2 and base.num_s0_sampled_envs == 2
    for off in (dataclasses.replace(base, reset_sampled_s0=False), dataclasses.replace(base, task=TaskConfig()),
                dataclasses.replace(base, task=TaskConfig(start="reset", test_start="start")),
                dataclasses.replace(base, sampled_test=False)):
        assert off.num_s0_sampled_envs == 0
    run = make_run(base, env, params, parse_spec("!Lava ; Key1"))
    assert np.asarray(run.s0_sampled_envs).tolist() == [False, False, True, True] + [False] * 4
    # the starts: a target out of q2 (Key2 learned) begins at S0 for the greedy and the S0 share
    t = teacher_lib.on_learned(teacher_lib.init(arrays, base.teacher), jnp.int32(KEY2), arrays, base.teacher)
    ctx = make_context(t, arrays, jnp.int32(KEY2_DOOR))
    task_env = EdgeTaskEnv(env, params, arrays, TaskConfig(start="reset"))
    batch = reset_batch(task_env, jax.random.PRNGKey(0), ctx, 8, run._starts_s0(run.greedy_envs))
    assert np.asarray(batch.state.node).tolist() == [0, 0, 0, 0, 2, 2, 2, 2]
    _, s = task_env.reset(jax.random.PRNGKey(1), ctx, False)
    s = s.replace(seg_t=jnp.int32(task_env.config.edge_budget - 1))  # its last step: a time-out ends it
    _, s0_next, _ = task_env.step(jax.random.PRNGKey(2), s, jnp.int32(0), ctx, True, True)
    _, plain_next, _ = task_env.step(jax.random.PRNGKey(2), s, jnp.int32(0), ctx, True)
    assert int(s0_next.node) == 0 and int(plain_next.node) == 2
    # every step of the first iteration ends a !Lava episode, 8 per env: the sampled cohorts get the S0 share's
    # 2 x 8 (all 6 sampling envs' would be 48), the greedy cohorts the greedy share's
    st = jax.jit(run._iteration)(run.init(jax.random.PRNGKey(3)))
    assert float(np.asarray(st.sampled_cohorts.n).sum()) == 16.0 and float(np.asarray(st.cohorts.n).sum()) == 16.0
    # ring sizes: the S0 episodes' cohorts (greedy and sampled) hold roll-ins through every learned edge
    n_nodes = run.arrays.accepting.shape[0]
    rollin = edge_window.horizon(base.task.edge_budget, n_nodes - 1, "rollin")
    want = cohorts.buckets_needed(base.teacher.window, rollin, 2, base.ppo.num_steps)
    assert run._init_cohorts().n.shape[-1] == want and run._init_sampled_cohorts().n.shape[-1] == want
    with pytest.raises(ValueError, match="reset_sampled_s0 must be a bool"):
        LSTSConfig(reset_sampled_s0="yes")


def test_the_sampled_window_leaves_out_lsts_ct_continuation_segments():
    """``sampled_window_continuations=false`` (the default): an LSTS^ct continuation segment of an edge is not
    filed in its window (nor holds a bucket open while it runs), an episode started for it is; with true both
    are. So the window is the chain's success from S0, not that of segments begun after the previous edge."""
    from lsts_jax import cohorts, edge_window
    from lsts_jax.tasks import EdgeEnvState, StepInfo

    b = 3  # env 0: a continuation segment of edge 1 ends in success; env 1: an episode for edge 1 fails;
    # env 2: a continuation of edge 1 still running after the rollout
    f = lambda *v: jnp.asarray([v])  # noqa: E731  [T=1, B]
    infos = StepInfo(
        edge=f(1, 1, 0), learn=f(True, True, True), reward=f(1.0, 0.0, 1.0), done=f(True, True, True),
        success=f(True, False, True), record=f(True, True, True), episode_done=f(False, True, False),
        accepted=f(False, False, False), rollin=f(False, False, False), seg_len=f(5, 100, 3), target=f(0, 1, 0),
        rollin_failed=f(False, False, False), continuation=f(True, False, False), ep_len=f(20, 100, 3),
        from_s0=f(True, True, True))
    # after the rollout envs 0 and 1 run fresh episodes of edge 0
    state = EdgeEnvState(env=None, node=jnp.ones(b, jnp.int32), target=jnp.asarray([0, 0, 0]),
                         exec_edge=jnp.asarray([0, 0, 1]), learning=jnp.asarray([True, True, True]),
                         seg_t=jnp.asarray([0, 0, 4]), ep_t=jnp.asarray([0, 0, 9]), from_s0=jnp.ones(b, bool))
    got = {}
    for cont in (True, False):
        c = edge_window.observe(cohorts.init(2, 256), jnp.int32(200), 1, infos, state, True, continuations=cont)
        got[cont] = (np.asarray(c.n).sum(axis=1).tolist(), np.asarray(c.s).sum(axis=1).tolist(),
                     int(np.asarray(c.oldest)[1]) != cohorts.NO_RUNNING)
    # edge 0 (env 2's target episode, filed when its segment succeeded) is the same either way
    assert got[True] == ([1.0, 2.0], [1.0, 1.0], True)
    assert got[False] == ([1.0, 1.0], [1.0, 0.0], False)


def test_confirmed_edges_are_learned_with_exactly_the_parameters_their_fresh_window_tested(doorkey):
    """In a tiny LSTS run an edge is held (frozen) at its first pass and learned later with unchanged
    parameters; with ``confirm_learned=false`` the first pass marks it learned."""
    import dataclasses

    from lsts_jax.curricula.lsts import LSTSConfig, make_run

    env, params, _ = doorkey
    spec = parse_spec("!Lava ; Key1")  # a !Lava edge holds at the first step: it passes at once
    base = LSTSConfig(
        ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
        teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8), budget=8 * 8 * 60, chunk_iterations=3,
        greedy_fraction=0.25)
    first = lambda tree: jax.tree.map(lambda x: np.asarray(x[0]), tree)  # noqa: E731
    for confirm in (True, False):
        run = make_run(dataclasses.replace(base, confirm_learned=confirm), env, params, spec)
        step = jax.jit(run._iteration)
        s, held_at, held_params = run.init(jax.random.PRNGKey(3)), None, None
        for i in range(60):
            s = step(s)
            if held_at is None and bool(s.held[0]):
                held_at, held_params = i, first(s.learner.params)
            if int(s.teacher.status[0]) == teacher_lib.LEARNED:
                break
        assert int(s.teacher.status[0]) == teacher_lib.LEARNED
        if confirm:
            assert held_at is not None and held_at < i and not bool(s.held[0])
            same = jax.tree.map(np.array_equal, first(s.learner.params), held_params)
            assert all(jax.tree.leaves(same))
        else:
            assert held_at is None
    with pytest.raises(ValueError, match="confirm_learned=True needs window_order='start'"):
        LSTSConfig(window_order="completion")
    LSTSConfig(window_order="completion", confirm_learned=False)


def test_greedy_fraction_config():
    from lsts_jax.curricula.lsts import LSTSConfig

    cfg = LSTSConfig(ppo=PPOConfig(num_envs=32), greedy_fraction=0.125)
    assert cfg.num_greedy_envs == 4
    assert LSTSConfig(ppo=PPOConfig(num_envs=32), greedy_fraction=0.01).num_greedy_envs == 1
    assert LSTSConfig(greedy_fraction=0.0).num_greedy_envs == 0
    with pytest.raises(ValueError, match="greedy_fraction"):
        LSTSConfig(greedy_fraction=1.0)


# ------------------------------------------------------------------------------------- 4. baselines
def test_tscl_observation_carries_the_task(doorkey):
    """TSCL's shared student sees which task it is given: the same S0 observation under Key1 and Key2 gives
    different network inputs and (for a random network) different action distributions."""
    from lsts_jax.curricula import tscl

    env, params, _ = doorkey
    spec = parse_spec(env.default_spec)
    cfg = tscl.TSCLConfig(ppo=PPOConfig(num_envs=4, num_steps=4, update_epochs=1, num_minibatches=1,
                                        network=NetworkConfig(hidden=16)), episode_budget=20)
    assert cfg.task_id
    run = tscl.make_run(cfg, env, params, spec)
    obs, _ = env.reset_env(jax.random.PRNGKey(0), params)
    two = jnp.stack([obs, obs])
    tasks = jnp.array([0, 1], jnp.int32)
    seen = run.agent.observe(two, tasks)
    assert seen.shape[-1] == obs.shape[-1] + len(cfg.tasks)
    np.testing.assert_array_equal(np.asarray(seen[..., obs.shape[-1]:]).reshape(2, -1, 4).max(1), np.eye(4)[:2])
    state = run.agent.init(jax.random.PRNGKey(1), obs)
    logits, _ = run.agent.apply(state.params, two, tasks)
    assert not np.allclose(np.asarray(logits[0]), np.asarray(logits[1]))
    blind = tscl.make_run(tscl.TSCLConfig(ppo=cfg.ppo, episode_budget=20, task_id=False), env, params, spec)
    bstate = blind.agent.init(jax.random.PRNGKey(1), obs)
    blogits, _ = blind.agent.apply(bstate.params, two, tasks)
    np.testing.assert_allclose(np.asarray(blogits[0]), np.asarray(blogits[1]))


def test_gsrs_default_potential_is_zero_at_episode_end(doorkey):
    """The default GSRS shaping is the policy-invariant one: Phi = 0 after the episode, so an episode that
    ends (dies or times out) in q0 is paid -Phi(q0) once and no bonus accrues for staying alive."""
    from lsts_jax.curricula import gsrs
    from lsts_jax.curricula.scratch import FullTaskConfig

    env, params, arrays = doorkey
    spec = parse_spec(env.default_spec)
    cfg = FullTaskConfig(ppo=PPOConfig(num_envs=4, num_steps=4, update_epochs=1, num_minibatches=1,
                                       network=NetworkConfig(hidden=16)))
    run = gsrs.make_run(cfg, env, params, spec)
    phi = np.asarray(run.phi)
    q0 = jnp.zeros(2, jnp.int32)
    r = np.asarray(run.shaping(q0, q0, jnp.array([True, False])))
    gamma = cfg.ppo.gamma
    np.testing.assert_allclose(r, [0.0 * gamma - phi[0], gamma * phi[0] - phi[0]], rtol=1e-6)
    literal = gsrs.make_run(FullTaskConfig(ppo=cfg.ppo, shaping_terminal="keep"), env, params, spec)
    np.testing.assert_allclose(np.asarray(literal.shaping(q0, q0, jnp.array([True, True]))),
                               [gamma * phi[0] - phi[0]] * 2, rtol=1e-6)


def test_full_task_windows_read_start_order_by_default():
    """The full-task baselines and TSCL read complete start cohorts by default, because a completion-ordered
    window is biased to quick successes with a wide batch: five quick successes finish while three episodes
    of the same start are still running, and the completion-ordered window (4 episodes) passes while the
    start-ordered one waits for the running three."""
    from lsts_jax.curricula import qrm, tscl
    from lsts_jax.curricula.scratch import FullTaskConfig, Outcomes, full_task_cohorts, full_task_observe

    assert FullTaskConfig().window_order == qrm.QRMConfig().window_order == "start"
    assert tscl.TSCLConfig().window_order == "start"
    T, B = 4, 8
    done = np.zeros((T, B), bool)
    done[0, :5] = True
    success = jnp.asarray(done)
    length = jnp.where(success, 1, 0)
    elapsed = jnp.where(jnp.arange(B) < 5, 3, 4)  # envs 0-4 restarted after step 0; 5-7 still in their first

    def observe(order):
        cfg = FullTaskConfig(ppo=PPOConfig(num_envs=B, num_steps=T, num_minibatches=1), window=4, window_order=order)
        s = Outcomes(hist=jnp.zeros((1, cfg.window)), hist_count=jnp.zeros(1, jnp.int32))
        state = type("S", (), {"outcomes": s, "cohorts": full_task_cohorts(cfg), "iteration": jnp.int32(0)})
        return bool(full_task_observe(cfg, state, jnp.asarray(done), success, length, elapsed)[2])

    assert not observe(FullTaskConfig().window_order) and observe("completion") and not observe("start")
