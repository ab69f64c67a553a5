"""A scan's per-step outputs packed by dtype (``lsts_jax.step_outputs``): the same values, fewer buffers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from lsts_jax.step_outputs import StepLayout, scan_packed


def _step_tree(k: jax.Array, B: int = 7) -> dict:
    ks = jax.random.split(k, 5)
    flags = {f"f{i}": jax.random.bernoulli(jax.random.fold_in(ks[0], i), 0.5, (B,)) for i in range(40)}  # 2 words
    return {
        "flags": flags,
        "ints": (jax.random.randint(ks[1], (B,), -(2**31), 2**31 - 1), jnp.arange(B, dtype=jnp.int32)),
        "floats": [jax.random.normal(ks[2], (B,)), jnp.full((B,), jnp.nan)],
        "obs": jax.random.randint(ks[3], (B, 3, 2), 0, 255).astype(jnp.uint8),  # not of the batch shape
        "logits": jax.random.normal(ks[4], (B, 6)),
        "scalar": jnp.float32(3.5),
    }


def test_pack_unpack_round_trip_is_exact():
    tree = _step_tree(jax.random.PRNGKey(0))
    layout = StepLayout.of(tree, (7,))
    packed = layout.pack(tree)
    assert len(packed) == 5  # int32 (2 ints + 2 flag words), float32 rows, obs, logits, scalar
    back = layout.unpack(tuple(p[None] for p in packed))  # as after a scan of one step
    for a, b in zip(jax.tree.leaves(tree), jax.tree.leaves(back), strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(b)[0], np.asarray(a))


def test_scan_packed_is_lax_scan_with_fewer_stacked_outputs():
    def body(c, k):
        out = _step_tree(jax.random.fold_in(k, c))
        return c + 1, out

    keys = jax.random.split(jax.random.PRNGKey(1), 5)
    ref = jax.jit(lambda: jax.lax.scan(body, jnp.int32(0), keys))()
    got = jax.jit(lambda: scan_packed(body, jnp.int32(0), keys, (7,)))()
    assert int(ref[0]) == int(got[0]) == 5
    assert jax.tree.structure(ref[1]) == jax.tree.structure(got[1])
    for a, b in zip(jax.tree.leaves(ref[1]), jax.tree.leaves(got[1]), strict=True):
        np.testing.assert_array_equal(np.asarray(b), np.asarray(a))

    def scan_outputs(f):
        eqn = [e for e in jax.make_jaxpr(f)().eqns if e.primitive.name == "scan"][0]
        return len(eqn.outvars) - 1  # less the carry

    assert scan_outputs(lambda: jax.lax.scan(body, jnp.int32(0), keys)) == 47
    assert scan_outputs(lambda: scan_packed(body, jnp.int32(0), keys, (7,))) == 5
