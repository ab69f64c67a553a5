"""The guarded iteration loop (``curricula.common.run_iterations(guarded=True)``): under ``vmap`` a seed that
stopped keeps its state, the results are those of the plain loop, and neither the whole edge stack (LSTS,
DiRL) nor QRM's replay ring is copied in every iteration any more."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax import make
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.curricula import dirl, lsts, qrm, scratch
from lsts_jax.curricula.common import run_iterations
from lsts_jax.spec import parse_spec

PPO_TINY = PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16))
TEACHER_TINY = teacher_lib.TeacherConfig(episodes_per_step=8, window=8)
LSTS_TINY = lsts.LSTSConfig(ppo=PPO_TINY, teacher=TEACHER_TINY, budget=8 * 8 * 40, chunk_iterations=4,
                            train_edges="current")


@pytest.fixture(scope="module")
def doorkey():
    env, params = make("doorkey")
    return env, params, parse_spec(env.default_spec)


def _plain_chunk(run, module):
    """``run.chunk`` as it was before the guard: the loop's condition per seed, the iteration unguarded."""

    def chunk(s):
        with pytest.MonkeyPatch.context() as mp:  # while tracing: the chunk's loop without its guard
            mp.setattr(module, "run_iterations", lambda running, it, st, k, guarded=False: run_iterations(
                running, it, st, k))
            return run.chunk(s)

    return chunk


def _two_seeds_one_stopping(run):
    """Two seeds, the second one iteration short of its budget, so it stops inside the first chunk."""
    s = jax.vmap(run.init)(jax.random.split(jax.random.PRNGKey(3), 2))
    step = run.config.steps_per_iteration
    return s.replace(interactions=s.interactions.at[1].set(run.config.budget - step))


def _assert_same(a, b):
    """Equal states: integers and flags exactly, floats to rounding (the two programs fuse differently)."""
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)
        else:
            np.testing.assert_array_equal(x, y)


def _compiled(run, module):
    """(state, guarded chunk, plain chunk), both compiled for two vmapped seeds."""
    s = _two_seeds_one_stopping(run)
    return (s, jax.jit(jax.vmap(run.chunk)).lower(s).compile(),
            jax.jit(jax.vmap(_plain_chunk(run, module))).lower(s).compile())


@pytest.fixture(scope="module")
def lsts_programs(doorkey):
    env, params, spec = doorkey
    run = lsts.make_run(LSTS_TINY, env, params, spec)
    return (run, *_compiled(run, lsts))


def _check_same_results(run, s, guarded, plain):
    out = guarded(s)
    _assert_same(out, plain(s))
    it = np.asarray(out.iteration - s.iteration)
    assert it[0] == run.config.chunk_iterations and it[1] == 1  # the second seed stopped after one iteration


def test_guarded_loop_gives_the_plain_loops_results(lsts_programs):
    _check_same_results(*lsts_programs)


@pytest.mark.slow
def test_guarded_dirl_loop_gives_the_plain_loops_results(doorkey):
    env, params, spec = doorkey
    run = dirl.make_run(dirl.DiRLConfig(ppo=PPO_TINY, teacher=TEACHER_TINY, budget=8 * 8 * 40, chunk_iterations=4),
                        env, params, spec)
    _check_same_results(run, *_compiled(run, dirl))


def _loop_text(hlo: str) -> str:
    """The program's computations but its entry (whose copies of its inputs happen once per call)."""
    return "\n".join(b for b in re.split(r"\n(?=%|ENTRY )", hlo) if not b.startswith("ENTRY "))


def _stack_copies(hlo: str, shape: tuple[int, ...]) -> int:
    """Copies of an f32 array of ``shape`` inside the program's loops."""
    dims = ",".join(str(d) for d in shape)
    return len(re.findall(r"= f32\[" + dims + r"\]\{[\d,]+\} copy\(", _loop_text(hlo)))


def test_guarded_loop_does_not_copy_the_edge_stack(lsts_programs):
    """Why the guard exists: with a per-seed loop condition every parameter and Adam moment of the whole stack
    is copied in each iteration (the choice between old and new values keeps the old stack alive past the
    update's scatter into it); guarded, only the updated edge's sub-stack is."""
    _, s, guarded, plain = lsts_programs
    shape = max((x.shape for x in jax.tree.leaves(s.learner.params)), key=np.prod)  # [seeds, E, obs, hidden]
    assert _stack_copies(plain.as_text(), shape) > 0
    assert _stack_copies(guarded.as_text(), shape) == 0


def test_a_nan_loss_still_discards_the_update(lsts_programs):
    """The NaN guard moved into ``PPO.update`` (``discard``): a seed whose loss went NaN keeps its learner, the
    other seed trains on."""
    _, s, guarded, _ = lsts_programs
    poisoned = jax.tree.map(lambda x: x.at[0].set(jnp.nan) if x.dtype == jnp.float32 else x, s.learner.params)
    s = s.replace(learner=s.learner.replace(params=poisoned))
    out = guarded(s)
    assert bool(out.nan[0]) and not bool(out.nan[1])
    _assert_same(jax.tree.map(lambda x: x[0], out.learner), jax.tree.map(lambda x: x[0], s.learner))
    changed = [not np.array_equal(np.asarray(a[1]), np.asarray(b[1]))
               for a, b in zip(jax.tree.leaves(out.learner.params), jax.tree.leaves(s.learner.params), strict=True)]
    assert any(changed)


QRM_TINY = qrm.QRMConfig(num_envs=8, num_steps=4, batch_size=16, buffer_capacity=256, learning_starts=16,
                         hidden=16, window=8, budget=8 * 4 * 40, chunk_iterations=4)


@pytest.fixture(scope="module")
def qrm_programs(doorkey):
    env, params, spec = doorkey
    run = qrm.make_run(QRM_TINY, env, params, spec)
    return (run, *_compiled(run, scratch))


def test_guarded_qrm_loop_gives_the_plain_loops_results(qrm_programs):
    _check_same_results(*qrm_programs)


def test_guarded_qrm_loop_does_not_copy_the_replay(qrm_programs):
    """QRM's replay ring is written in place; with a per-seed loop condition it was copied whole in every
    iteration (twice: observations and next observations)."""
    _, s, guarded, plain = qrm_programs
    shape = ",".join(str(d) for d in s.buffer.obs.shape)  # [seeds, capacity, ...]
    copies = lambda hlo: len(re.findall(r"= u8\[" + shape + r"\]\{[\d,]+\} copy\(", _loop_text(hlo)))  # noqa: E731
    assert copies(plain.as_text()) > 0
    assert copies(guarded.as_text()) == 0


def test_replay_add_keep_false_writes_nothing():
    buf = qrm.replay_init(6, jnp.zeros((2,), jnp.float32), 1)
    rows = (jnp.ones((4, 2)), jnp.arange(4), jnp.ones((4, 2)), jnp.ones((4, 1), bool), jnp.ones(4, bool))
    kept = qrm.replay_add(buf, *rows, keep=jnp.bool_(False))
    _assert_same(kept, buf)
    _assert_same(qrm.replay_add(buf, *rows, keep=jnp.bool_(True)), qrm.replay_add(buf, *rows))
