"""A rollout step's per-env outputs packed into one array per dtype, so ``lax.scan`` stacks a few buffers.

Why: every output leaf of a ``lax.scan`` body is written into its own [T, ...] buffer, one
dynamic-update-slice per leaf and step, and on a GPU each is a kernel. The edge-task env's step reports 15
per-env fields (``tasks.StepInfo``) beside the policy's action, log-probability and value; at the small env
batches of the table's baselines a rollout step is bound by its kernel count, and those writes were 23 of
its 54 kernels (H100, 128 envs x 10 seeds). Packed by dtype, the flags as bits of int32 rows, the per-env
fields are two writes. Values are unchanged (a stack and a slice, a shift and a mask), so every run is bit
for bit the one it was.

    layout = StepLayout.of(out, (num_envs,))   # in the scan body, from the step's outputs
    return carry, layout.pack(out)
    ...
    out = layout.unpack(stacked)              # after the scan: the outputs' tree, each leaf [T, B]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

_BITS = 31  # flags per int32 word (the sign bit unused)


@dataclass(frozen=True)
class StepLayout:
    """Where each leaf of a step's output tree goes: a row of its dtype's packed array, a bit of an int32
    row (a bool), or an array of its own.

    Leaves of shape ``batch_shape`` are packed: a row each of a [K, *batch_shape] array per dtype, and the
    bools as bits of int32 rows of the int32 array (an elementwise shift and or, which XLA fuses into the
    buffer write); others (observations, per-action log-probabilities) stay arrays of their own.
    """

    treedef: Any  # the output tree's structure
    slots: tuple[tuple[int, int, int], ...]  # per leaf: (array index, row or -1 for its own array, bit or -1)
    dtypes: tuple[str | None, ...]  # per packed array: its dtype (None: a leaf's own array)

    @staticmethod
    def of(tree: Any, batch_shape: tuple[int, ...]) -> StepLayout:
        """The layout of ``tree``'s leaves (arrays or scalars) for one step of a batch of ``batch_shape``."""
        leaves, treedef = jax.tree.flatten(tree)
        kinds = [jnp.result_type(x).name if tuple(np.shape(x)) == tuple(batch_shape) else None for x in leaves]
        n_bools = sum(k == "bool" for k in kinds)
        dtypes: list[str | None] = []
        rows: dict[str, int] = {}
        index: dict[str, int] = {}

        def array_of(dt: str) -> int:
            if dt not in index:
                index[dt], rows[dt] = len(dtypes), 0
                dtypes.append(dt)
            return index[dt]

        slots: list[tuple[int, int, int]] = [(-1, -1, -1)] * len(leaves)
        for j, k in enumerate(kinds):
            if k is None:
                slots[j] = (len(dtypes), -1, -1)
                dtypes.append(None)
            elif k != "bool":
                i = array_of(k)
                slots[j] = (i, rows[k], -1)
                rows[k] += 1
        if n_bools:  # the flags, after the int32 leaves' rows
            i, first = array_of("int32"), rows.get("int32", 0)
            b = 0
            for j, k in enumerate(kinds):
                if k == "bool":
                    slots[j] = (i, first + b // _BITS, b % _BITS)
                    b += 1
        return StepLayout(treedef, tuple(slots), tuple(dtypes))

    def pack(self, tree: Any) -> tuple[jax.Array, ...]:
        """``tree`` (of this layout) as the packed tuple: per dtype a [K, *batch] stack, or a leaf's own."""
        parts: dict[int, dict[int, jax.Array]] = {}
        own: dict[int, jax.Array] = {}
        for x, (i, row, bit) in zip(jax.tree.leaves(tree), self.slots, strict=True):
            x = jnp.asarray(x)
            if row < 0:
                own[i] = x
            elif bit < 0:
                parts.setdefault(i, {})[row] = x
            else:
                word = jnp.left_shift(x.astype(jnp.int32), bit)
                prev = parts.setdefault(i, {}).get(row)
                parts[i][row] = word if prev is None else prev | word
        return tuple(own[i] if dt is None else jnp.stack([parts[i][r] for r in sorted(parts[i])])
                     for i, dt in enumerate(self.dtypes))

    def unpack(self, packed: tuple[jax.Array, ...], axis: int = 1) -> Any:
        """The tree back from packed arrays with leading axes (a scan's [T, ...]): a packed array's row
        axis is ``axis`` (1 after one scan)."""
        leaves = []
        for i, row, bit in self.slots:
            if row < 0:
                leaves.append(packed[i])
                continue
            x = jax.lax.index_in_dim(packed[i], row, axis, keepdims=False)
            leaves.append(x if bit < 0 else (jnp.right_shift(x, bit) & 1).astype(bool))
        return jax.tree.unflatten(self.treedef, leaves)


def scan_packed(body: Any, init: Any, xs: Any, batch_shape: tuple[int, ...], length: int | None = None
                ) -> tuple[Any, Any]:
    """``jax.lax.scan(body, init, xs)`` with the per-step outputs stacked as a :class:`StepLayout` packs
    them (leaves of ``batch_shape`` one array per dtype); returns ``(carry, outputs)`` as ``lax.scan`` does."""
    layout: list[StepLayout] = []

    def packed_body(carry: Any, x: Any) -> tuple[Any, tuple[jax.Array, ...]]:
        carry, out = body(carry, x)
        if not layout:
            layout.append(StepLayout.of(out, batch_shape))
        return carry, layout[0].pack(out)

    carry, stacked = jax.lax.scan(packed_body, init, xs, length=length)
    return carry, layout[0].unpack(stacked)


__all__ = ["StepLayout", "scan_packed"]
