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
    out = {impl: apply_stack(net, params, obs, edge) for impl, net in nets.items()}
    for a, b in zip(out["matmul"], out["xla"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    # gradients agree too (what the update differentiates)
    loss = lambda p, net: jnp.sum(apply_stack(net, p, obs, edge)[0] ** 2)
    g_m = jax.grad(loss)(params, nets["matmul"])
    g_x = jax.grad(loss)(params, nets["xla"])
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
