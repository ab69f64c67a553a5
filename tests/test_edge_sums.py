"""Per-edge sums as masked reductions agree with ``jax.ops.segment_sum`` and drop out-of-range ids."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from lsts_jax.edge_sums import edge_sum


def test_edge_sum_matches_segment_sum_and_drops_ids_out_of_range():
    key = jax.random.PRNGKey(0)
    x = jax.random.normal(key, (4, 50))
    edge = jax.random.randint(jax.random.PRNGKey(1), (4, 50), -1, 7)  # -1 and 5, 6 are outside [0, 5)
    got = edge_sum(x, edge, 5)
    inside = (edge >= 0) & (edge < 5)
    want = jax.ops.segment_sum(jnp.where(inside, x, 0.0).reshape(-1), jnp.clip(edge, 0, 4).reshape(-1), 5)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    ints = edge_sum(jnp.ones((4, 50), jnp.int32), edge, 5)
    assert ints.dtype == jnp.int32
    np.testing.assert_array_equal(ints, np.bincount(np.asarray(edge).reshape(-1)[np.asarray(inside).reshape(-1)],
                                                     minlength=5))


def test_edge_sum_keeps_a_nan_in_its_own_bin():
    got = edge_sum(jnp.array([1.0, jnp.nan, 2.0]), jnp.array([0, 1, 0]), 2)
    assert float(got[0]) == 3.0 and np.isnan(float(got[1]))
