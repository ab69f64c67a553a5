"""The paper network's matmul convolution is the same function as flax's nn.Conv, with the same params."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lsts_jax.agents.networks import NetworkConfig, PatchConv, apply_stack, init_stack, make_network


@pytest.mark.parametrize("kernel", [(3, 3), (2, 2), (1, 3)])
def test_patch_conv_equals_flax_conv(kernel):
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 5, 6, 4))
    ref = nn.Conv(7, kernel, padding="SAME")
    params = ref.init(jax.random.PRNGKey(1), x)
    params = jax.tree.map(lambda p: p + 0.1, params)  # a nonzero bias too
    ours = PatchConv(7, kernel)
    assert jax.tree.map(jnp.shape, ours.init(jax.random.PRNGKey(1), x)) == jax.tree.map(jnp.shape, params)
    np.testing.assert_allclose(ours.apply(params, x), ref.apply(params, x), rtol=1e-5, atol=1e-5)


def test_paper_network_impls_agree_on_an_edge_stack():
    obs = (jax.random.uniform(jax.random.PRNGKey(2), (6, 8, 8, 5)) > 0.7).astype(jnp.uint8)
    edge = jnp.array([0, 1, 2, 0, 1, 2])
    nets = {
        impl: make_network(NetworkConfig(arch="paper", hidden=16, conv_channels=(8, 8), conv_impl=impl), 6)
        for impl in ("matmul", "xla")
    }
    params = init_stack(nets["matmul"], jax.random.PRNGKey(3), 3, obs[0])
    ref = init_stack(nets["xla"], jax.random.PRNGKey(3), 3, obs[0])
    assert jax.tree.structure(params) == jax.tree.structure(ref)
    # jitted: op by op, the edge stack's conditionals and convolutions take half a minute on a CPU
    out = {impl: jax.jit(lambda p, net=net: apply_stack(net, p, obs, edge))(params) for impl, net in nets.items()}
    for a, b in zip(out["matmul"], out["xla"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    # gradients agree too (what the update differentiates)
    def grad_of(net):
        return jax.jit(jax.grad(lambda p: jnp.sum(apply_stack(net, p, obs, edge)[0] ** 2)))(params)

    g_m, g_x = grad_of(nets["matmul"]), grad_of(nets["xla"])
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5), g_m, g_x)


def test_conv_impl_is_validated():
    with pytest.raises(ValueError, match="conv_impl"):
        NetworkConfig(conv_impl="cudnn")


def test_bfloat16_compute_keeps_float32_params_and_outputs():
    obs = (jax.random.uniform(jax.random.PRNGKey(4), (4, 6, 6, 3)) > 0.5).astype(jnp.uint8)
    cfg = dict(arch="paper", hidden=16, conv_channels=(8,))
    f32 = make_network(NetworkConfig(**cfg), 6)
    bf16 = make_network(NetworkConfig(**cfg, dtype="bfloat16"), 6)
    params = f32.init(jax.random.PRNGKey(5), obs)
    assert all(p.dtype == jnp.float32 for p in jax.tree.leaves(bf16.init(jax.random.PRNGKey(5), obs)))
    (l32, v32), (l16, v16) = f32.apply(params, obs), bf16.apply(params, obs)
    assert l16.dtype == jnp.float32 and v16.dtype == jnp.float32
    np.testing.assert_allclose(l16, l32, atol=0.05)
    np.testing.assert_allclose(v16, v32, atol=0.05)
    with pytest.raises(ValueError, match="network.dtype"):
        NetworkConfig(dtype="float16")


@pytest.mark.parametrize("arch", ["mlp", "paper"])
def test_value_init_gain_scales_only_the_initial_values(arch):
    """network.value_init_gain sets the value head's initial scale (0: exact zeros); the policy is unchanged."""
    obs = (jax.random.uniform(jax.random.PRNGKey(6), (16, 6, 6, 3)) > 0.6).astype(jnp.uint8)
    extra = dict(conv_channels=(8,)) if arch == "paper" else {}
    out = {}
    for gain in (0.0, 0.01, 1.0):
        net = make_network(NetworkConfig(arch=arch, hidden=16, value_init_gain=gain, **extra), 6)
        out[gain] = net.apply(net.init(jax.random.PRNGKey(7), obs), obs)
    assert np.all(np.asarray(out[0.0][1]) == 0.0)
    small, large = np.abs(np.asarray(out[0.01][1])).max(), np.abs(np.asarray(out[1.0][1])).max()
    assert small < 0.05 < large and small > 0
    np.testing.assert_allclose(small / large, 0.01, rtol=0.05)  # the same kernel draw, scaled by the gain
    for gain in (0.0, 0.01):  # the policy head and the torso take the same draws
        np.testing.assert_array_equal(np.asarray(out[gain][0]), np.asarray(out[1.0][0]))
    with pytest.raises(ValueError, match="network.value_init_gain must be a number >= 0"):
        NetworkConfig(value_init_gain=-0.1)


def test_a_zero_value_head_leaves_an_untrained_policy_alone_without_reward():
    """Why the value head starts small: before any reward, a critic at V = +c makes every terminating step
    look like a loss of c, and PPO's normalised advantages then push down whatever action terminates
    (on Door-Key: ``forward`` into lava, bench/RESULTS.md, Findings). Here action 2 ends the segment, every
    reward is 0, no entropy bonus. With the head at 0 the update has zero advantages and leaves the policy
    exactly as it was; with gain 1 the same batch moves it and changes action 2's probability."""
    from lsts_jax.agents.ppo import PPO, PPOConfig, Transition

    T, B, A = 8, 8, 3
    obs = jax.random.normal(jax.random.PRNGKey(8), (T, B, 5))
    action = jax.random.randint(jax.random.PRNGKey(9), (T, B), 0, A)
    moved = {}
    for gain in (0.0, 1.0):
        cfg = PPOConfig(num_envs=B, num_steps=T, update_epochs=2, num_minibatches=2, ent_coef=0.0,
                        network=NetworkConfig(hidden=8, value_init_gain=gain))
        learner = PPO(cfg, num_actions=A, num_edges=1)
        state = learner.init(jax.random.PRNGKey(0), jnp.zeros((5,)))
        flat, edge = obs.reshape(T * B, 5), jnp.zeros(T * B, jnp.int32)
        logits, value = learner.apply(state.params, flat, edge)
        logp = jnp.take_along_axis(jax.nn.log_softmax(logits), action.reshape(-1, 1), -1).reshape(T, B)
        tr = Transition(obs=obs, edge=edge.reshape(T, B), learn=jnp.ones((T, B), bool), action=action, logp=logp,
                        value=value.reshape(T, B), reward=jnp.zeros((T, B)), done=action == 2)
        _, last_value = learner.apply(state.params, obs[-1], edge[:B])
        new, _ = jax.jit(learner.update)(state, tr, last_value, jax.random.PRNGKey(10))
        p_old = jax.nn.softmax(logits)[:, 2]
        p_new = jax.nn.softmax(learner.apply(new.params, flat, edge)[0])[:, 2]
        moved[gain] = float(jnp.abs(p_new - p_old).mean())
    assert moved[0.0] == 0.0
    assert moved[1.0] > 1e-3
