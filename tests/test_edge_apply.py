"""The ways of applying a stack of edge networks to a batch give each sample its own edge's outputs; the
default ("present") computes only the networks of edges the batch uses, and the LSTS program it drives is
the one "select" drives (bit for bit on the CPUs where XLA's dots agree across batch shapes)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_jax import make
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import (
    AUTO_SELECT_MAX_EDGES,
    FusedMLPStack,
    NetworkConfig,
    any_over_vmap,
    apply_stack,
    fuse_stack,
    init_stack,
    make_network,
    resolve_edge_apply,
)
from lsts_jax.config import apply_overrides
from lsts_jax.curricula import common
from lsts_jax.curricula.lsts import make_run
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import make_context
from tests.test_guarded_loop import _loop_text
from tests.test_lsts import TINY

E = 4


def _stack(arch, seeds=3, batch=24):
    extra = dict(conv_channels=(8, 8)) if arch == "paper" else {}
    net = make_network(NetworkConfig(arch=arch, hidden=16, **extra), 6)
    obs = (jax.random.uniform(jax.random.PRNGKey(0), (seeds, batch, 6, 6, 3)) > 0.7).astype(jnp.uint8)
    params = jax.vmap(lambda k: init_stack(net, k, E, obs[0, 0]))(jax.random.split(jax.random.PRNGKey(1), seeds))
    edge = jax.random.randint(jax.random.PRNGKey(2), (seeds, batch), -1, E)
    edge = edge.at[0].set(2).at[1].set(edge[1] % 2)  # seeds using one, two and all edges
    return net, params, obs, edge


def _apply(net, mode):
    return jax.jit(jax.vmap(lambda p, o, e: apply_stack(net, p, o, e, mode)))


@pytest.mark.parametrize("arch", ["mlp", "paper"])
def test_every_mode_gives_each_sample_its_own_edges_network(arch):
    net, params, obs, edge = _stack(arch)
    e = jnp.clip(edge, 0, E - 1)
    def one_seed(p, o, i):  # each sample alone through its edge's network
        return jax.vmap(lambda oo, ii: net.apply(jax.tree.map(lambda x: x[ii], p), oo[None]))(o, i)

    ref = jax.vmap(one_seed)(params, obs, e)
    ref = (ref[0][:, :, 0], ref[1][:, :, 0])
    modes = ("auto", "present", "group", "select", "fused", "gather")
    out = {mode: _apply(net, mode)(params, obs, edge) for mode in modes}
    for mode, got in out.items():
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=mode)
    if arch == "mlp":  # the same dots as select's per-edge ones: the same bits on some XLA:CPU hosts, and
        # on others (a dot's kernel depends on the CPU and the batch shape) a few ulps apart
        for a, b in zip(out["present"], out["select"], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-8)


@pytest.mark.parametrize("mode", ["present", "group", "fused"])
def test_gradients_match_select_and_skip_absent_edges(mode):
    net, params, obs, edge = _stack("mlp")
    edge = edge.at[2].set(edge[2] % 3)  # edge 3 in no batch

    def loss(p, m):
        logits, value = _apply(net, m)(p, obs, edge)
        return jnp.sum(logits**2) + jnp.sum(value**2)

    g, ref = jax.grad(loss)(params, mode), jax.grad(loss)(params, "select")
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-7), g, ref)
    assert all(float(jnp.abs(x[:, 3]).max()) == 0.0 for x in jax.tree.leaves(g))


def test_any_over_vmap_makes_the_predicate_common_to_the_mapped_batch():
    x = jnp.array([[False, False], [False, True]])
    assert bool(any_over_vmap(jnp.bool_(False))) is False
    np.testing.assert_array_equal(jax.vmap(any_over_vmap)(x[0]), [False, False])
    np.testing.assert_array_equal(jax.vmap(jax.vmap(any_over_vmap))(x), [[True, True], [True, True]])


def test_present_mode_skips_networks_no_batch_uses():
    """Under the seed vmap each edge's network sits in a real cond (not a select of both branches)."""
    net, params, obs, edge = _stack("mlp")
    jaxpr = jax.make_jaxpr(jax.vmap(lambda p, o, e: apply_stack(net, p, o, e, "present")))(params, obs, edge)
    assert str(jaxpr).count("cond[") == E


@pytest.fixture(scope="module")
def doorkey():
    env, params = make("doorkey")
    return env, params, parse_spec(env.default_spec)


@pytest.mark.slow  # over 30 s on a 2-core CPU with a cold compilation cache
def test_present_mode_runs_the_lsts_program_of_select_bit_for_bit(doorkey):
    """A chunk with roll-ins (Key2 learned, so episodes for Key2 -> Door mix two edges' policies), two
    seeds vmapped: every leaf of the state (learner, envs, teacher, metrics) equal between the modes."""
    env, env_params, spec = doorkey
    arrays = spec.arrays_for(env.propositions)
    out = {}
    for mode in ("select", "present"):
        run = make_run(apply_overrides(TINY, {"ppo.network.edge_apply": mode}), env, env_params, spec)

        def start(key, run=run):
            s = run.init(key)
            t = teacher_lib.on_learned(s.teacher, jnp.int32(1), arrays, run.config.teacher)
            envs = type(s.envs)(*jax.vmap(run.task_env.reset, in_axes=(0, None))(
                jax.random.split(key, run.config.ppo.num_envs), make_context(t, arrays, jnp.int32(3))))
            return s.replace(teacher=t, cur_edge=jnp.int32(3), envs=envs)

        s = jax.jit(jax.vmap(start))(jax.random.split(jax.random.PRNGKey(3), 2))
        out[mode] = jax.jit(jax.vmap(run.chunk))(s)
    assert int(jnp.sum(out["present"].rollin_interactions)) > 0
    for a, b in zip(jax.tree.leaves(out["select"]), jax.tree.leaves(out["present"]), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("mode", ["present", "group", "select", "fused", "gather"])
def test_a_one_edge_stack_is_the_plain_network(mode):
    """The focus update's K = 1 stack runs the network itself, without an edge axis (no batched matmuls, no
    selection), as the single-task PPO it is compared with does: the same program as ``net.apply``."""
    net, params, obs, _ = _stack("mlp")
    one = jax.tree.map(lambda x: x[:, :1], params)
    edge = jnp.zeros(obs.shape[:2], jnp.int32)
    got = _apply(net, mode)(one, obs, edge)
    plain = jax.jit(jax.vmap(lambda p, o: net.apply(jax.tree.map(lambda x: x[0], p), o)))(one, obs)
    for a, b in zip(got, plain, strict=True):
        np.testing.assert_array_equal(a, b)
    hlo = jax.jit(lambda p, o: apply_stack(net, p, o, edge[0], mode)).lower(
        jax.tree.map(lambda x: x[0], one), obs[0]).as_text()
    assert "one_hot" not in hlo and "batch_dims" not in hlo.replace("lhs_batch_dims = []", "")


def test_auto_runs_fused_for_the_mlp_on_an_accelerator_and_present_elsewhere():
    """"auto" (the default) avoids present's per-edge conditionals where each costs a device-host round trip
    (GPU, MLP), and keeps present where a conditional is free (CPU) or select would multiply convolutions."""
    assert NetworkConfig().edge_apply == "auto"
    assert resolve_edge_apply("auto", "mlp", 5, backend="gpu") == "fused"
    assert resolve_edge_apply("auto", "mlp", 5, backend="cpu") == "present"
    assert resolve_edge_apply("auto", "paper", 5, backend="gpu") == "present"
    assert resolve_edge_apply("auto", "mlp", AUTO_SELECT_MAX_EDGES + 1, backend="gpu") == "present"
    for mode in ("present", "group", "select", "fused", "gather"):  # an explicit mode is the user's
        assert resolve_edge_apply(mode, "mlp", 5, backend="gpu") == mode
    with pytest.raises(ValueError, match="auto"):
        NetworkConfig(edge_apply="fastest")


def test_the_default_learner_on_this_cpu_runs_present():
    """On the CPU (CI, the README's main job) the default is the mode the published CPU numbers ran."""
    from lsts_jax.agents.ppo import PPO, PPOConfig

    if jax.default_backend() != "cpu":
        pytest.skip("checks the CPU's choice")
    assert PPO(PPOConfig(), num_actions=6, num_edges=5).edge_apply == "present"


def _laid_out_first_layers(hlo: str, shape: tuple[int, ...]) -> tuple[int, int]:
    """Ops that write an f32 array of ``shape`` (the fused first-layer matrix), in the entry and elsewhere
    (the loops' computations and the fusions they call)."""
    dims = ",".join(str(d) for d in shape)
    pattern = r"= f32\[" + dims + r"\]\{[\d,]+\} (?:fusion|copy|transpose|concatenate)\("
    outside_entry = len(re.findall(pattern, _loop_text(hlo)))
    return len(re.findall(pattern, hlo)) - outside_entry, outside_entry


def test_a_fused_rollout_lays_the_first_layers_out_once_outside_its_loop(doorkey):
    """``fused``'s [features, E x 2H] matrix is a transpose of the stack; made inside the step (as
    ``apply_stack`` does when given the bare stack), XLA:CPU keeps it in the rollout's loop. ``rollout``
    lays it out before its scan (``PPO.rollout_params``); the steps' outputs are select's, with all five
    edges acting in the batch."""
    env, env_params, spec = doorkey
    arrays = spec.arrays_for(env.propositions)
    outs, counts = {}, {}
    for mode in ("select", "fused"):
        run = make_run(apply_overrides(TINY, {"ppo.network.edge_apply": mode}), env, env_params, spec)
        s = run.init(jax.random.PRNGKey(0))
        t = teacher_lib.on_learned(s.teacher, jnp.int32(1), arrays, run.config.teacher)
        ctx = make_context(t, arrays, jnp.int32(3))  # Key2 learned: episodes for Key2 -> Door roll in
        envs = type(s.envs)(*jax.vmap(run.task_env.reset, in_axes=(0, None))(
            jax.random.split(jax.random.PRNGKey(1), run.config.ppo.num_envs), ctx))
        # every env acting on another edge's policy (as episodes carried over from earlier targets do)
        envs = envs.replace(state=envs.state.replace(exec_edge=jnp.arange(envs.obs.shape[0], dtype=jnp.int32) % 5))

        def roll(params, envs, run=run, ctx=ctx):
            return common.rollout(run.agent, run.task_env, params, envs, ctx, jax.random.PRNGKey(2), 8)

        compiled = jax.jit(roll).lower(s.learner.params, envs).compile()
        outs[mode] = compiled(s.learner.params, envs)
        w = s.learner.params["params"]["Dense_0"]["kernel"]  # [E, F, H]
        counts[mode] = _laid_out_first_layers(compiled.as_text(), (w.shape[1], w.shape[0] * 2 * w.shape[2]))
    assert len(set(np.asarray(outs["fused"][1].edge).ravel())) == 5
    assert counts["fused"][0] >= 1 and counts["fused"][1] == 0, counts
    for a, b in zip(jax.tree.leaves(outs["select"]), jax.tree.leaves(outs["fused"]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_apply_stack_takes_a_fused_stack_where_it_takes_the_stack():
    net, params, obs, edge = _stack("mlp")
    fused = jax.vmap(lambda p: fuse_stack(net, p, "fused"))(params)
    assert isinstance(fused, FusedMLPStack)
    got = _apply(net, "fused")(fused, obs, edge)
    for a, b in zip(got, _apply(net, "select")(params, obs, edge), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert fuse_stack(net, jax.tree.map(lambda x: x[0], params), "select") is not None
    assert not isinstance(fuse_stack(net, jax.tree.map(lambda x: x[0], params), "select"), FusedMLPStack)
    paper = make_network(NetworkConfig(arch="paper", hidden=16, conv_channels=(8, 8)), 6)
    assert not isinstance(fuse_stack(paper, {"params": {}}, "fused"), FusedMLPStack)
