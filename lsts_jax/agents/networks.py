"""Actor-critic networks stacked over DAG edges: E independent policies evaluated in one call.

Parameters carry a leading edge axis (``init_stack``). A batch in which every env runs its own edge is
evaluated by ``apply_stack`` in one of two ways:

* ``"select"`` (default): run all E networks on the whole batch (dense matmuls, E x the FLOPs) and pick
  each sample's edge. For the small E of logical specs (2..16) this wins on CPU and GPU: the work stays in
  large matmuls and the gradient of an unselected edge is exactly zero.
* ``"gather"``: gather each sample's parameters and vmap over samples (per-sample mat-vecs). Fewer FLOPs,
  but it reads one weight copy per sample; kept for large E.

``bench/edge_apply.py`` measures both (numbers in bench/RESULTS.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

ARCHS = ("mlp", "paper")
EDGE_APPLY = ("select", "gather")


@dataclass(frozen=True)
class NetworkConfig:
    """Which network: ``mlp`` (small, fast on CPU) or ``paper`` (appendix E: 2 conv [64, 64] + 2 dense)."""

    arch: str = "mlp"
    hidden: int = 64
    conv_channels: tuple[int, ...] = (64, 64)
    edge_apply: str = "select"

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"network.arch must be one of {ARCHS}, got {self.arch!r}")
        if self.edge_apply not in EDGE_APPLY:
            raise ValueError(f"network.edge_apply must be one of {EDGE_APPLY}, got {self.edge_apply!r}")
        if self.hidden < 1:
            raise ValueError(f"network.hidden must be >= 1, got {self.hidden}")


def _init(gain: float) -> nn.initializers.Initializer:
    """Variance-scaling init with the gain PureJaxRL gives its orthogonal init (sqrt 2 hidden, 0.01 policy).

    Orthogonal init needs a QR decomposition; several batched LAPACK QRs in one XLA:CPU program (the
    edge-stacked init inside the jitted, seed-vmapped run) were seen to deadlock on jax 0.10.2, so we
    avoid QR altogether. The gains keep PureJaxRL's scale of the initial logits and values.
    """
    return nn.initializers.variance_scaling(gain**2, "fan_avg", "truncated_normal")


def _preprocess(obs: jax.Array) -> jax.Array:
    """Observations arrive compact (uint8 one-hot planes or floats); the network works in float32."""
    return obs.astype(jnp.float32)


class MLPActorCritic(nn.Module):
    """Separate actor and critic MLPs (PureJaxRL's default), tanh."""

    num_actions: int
    hidden: int = 64

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = _preprocess(obs).reshape(obs.shape[0], -1)
        init = _init(2.0**0.5)
        a = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        a = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(a))
        logits = nn.Dense(self.num_actions, kernel_init=_init(0.01))(a)
        c = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        c = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(c))
        value = nn.Dense(1, kernel_init=_init(1.0))(c)
        return logits, value[..., 0]


class PaperActorCritic(nn.Module):
    """Appendix E: 2 conv layers [64, 64] then 2 linear layers with relu; shared torso, two heads."""

    num_actions: int
    hidden: int = 64
    conv_channels: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = _preprocess(obs)
        if x.ndim == 2:  # flat observations: no spatial structure to convolve
            x = x[:, None, None, :]
        init = _init(2.0**0.5)
        for ch in self.conv_channels:
            x = nn.relu(nn.Conv(ch, (3, 3), padding="SAME", kernel_init=init)(x))
        x = x.reshape(x.shape[0], -1)
        x = nn.relu(nn.Dense(self.hidden, kernel_init=init)(x))
        x = nn.relu(nn.Dense(self.hidden, kernel_init=init)(x))
        logits = nn.Dense(self.num_actions, kernel_init=_init(0.01))(x)
        value = nn.Dense(1, kernel_init=_init(1.0))(x)
        return logits, value[..., 0]


def make_network(config: NetworkConfig, num_actions: int) -> nn.Module:
    """The flax module for one edge's policy."""
    if config.arch == "mlp":
        return MLPActorCritic(num_actions=num_actions, hidden=config.hidden)
    return PaperActorCritic(num_actions=num_actions, hidden=config.hidden, conv_channels=config.conv_channels)


def init_stack(module: nn.Module, key: jax.Array, num_edges: int, obs_example: jax.Array) -> Any:
    """Parameters of ``num_edges`` independently initialised networks, stacked on a leading axis."""
    keys = jax.random.split(key, num_edges)
    return jax.vmap(lambda k: module.init(k, obs_example[None]))(keys)


def apply_stack(
    module: nn.Module, params: Any, obs: jax.Array, edge: jax.Array, mode: str = "select"
) -> tuple[jax.Array, jax.Array]:
    """(logits [B, A], value [B]) where sample b uses the network of edge ``edge[b]``.

    Negative edge indices (no edge) are clipped to 0; callers mask such samples out.
    """
    edge = jnp.clip(edge, 0, jax.tree.leaves(params)[0].shape[0] - 1)
    if mode == "select":
        logits_all, values_all = jax.vmap(lambda p: module.apply(p, obs))(params)  # [E, B, A], [E, B]
        onehot = jax.nn.one_hot(edge, logits_all.shape[0], dtype=logits_all.dtype)  # [B, E]
        logits = jnp.einsum("eba,be->ba", logits_all, onehot)
        value = jnp.einsum("eb,be->b", values_all, onehot)
        return logits, value
    if mode == "gather":
        per_sample = jax.tree.map(lambda p: p[edge], params)
        logits, value = jax.vmap(lambda p, o: module.apply(p, o[None]))(per_sample, obs)
        return logits[:, 0], value[:, 0]
    raise ValueError(f"edge_apply must be one of {EDGE_APPLY}, got {mode!r}")
