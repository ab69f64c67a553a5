"""Actor-critic networks stacked over DAG edges: E independent policies evaluated in one call.

Parameters carry a leading edge axis (``init_stack``). A batch in which every env runs its own edge is
evaluated by ``apply_stack`` in one of these ways:

* ``"auto"`` (default): ``"fused"`` for the MLP on an accelerator, ``"present"`` otherwise
  (:func:`resolve_edge_apply`, which says why).
* ``"present"``: run one network per edge present in the batch, each on the whole batch, and
  pick each sample's edge (``apply_present``). A batch that runs one edge (a seed's first edge, a
  reset-start run) costs one network; k edges cost k networks, never more than E.
* ``"group"``: sort the samples by edge and cut the sorted batch into tiles; each (tile, edge)
  pair is one work item that runs one edge's network on one tile (``apply_grouped``). At most
  ``tiles + E - 1`` items of ``ceil(B / tiles)`` samples, so about 1 + (E - 1) / tiles of one network's FLOPs
  on the batch, whatever the edges; the work stays in batched matmuls.
* ``"select"``: run all E networks on the whole batch (dense matmuls, E x the FLOPs) and pick each
  sample's edge. The gradient of an unselected edge is exactly zero here too.
* ``"fused"``: "select"'s work for the MLP written as one matmul: the first layers of every edge and both
  towers are laid side by side as one [features, E x 2 x hidden] matrix (a transpose of the stack, made once
  per rollout before its loop: ``fuse_stack``, ``PPO.rollout_params``), and the later layers run on each
  sample's own first-layer output. Other networks: "select".
* ``"gather"``: gather each sample's parameters and vmap over samples (per-sample mat-vecs). Fewer FLOPs,
  but it reads one weight copy per sample.

A one-edge stack (the focus update of ``PPO.update``) costs one network in every mode.
``python -m bench.run train --set ppo.network.edge_apply=select`` times another mode against the default.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct
from jax.custom_batching import custom_vmap

ARCHS = ("mlp", "paper", "reference")
EDGE_APPLY = ("auto", "present", "group", "select", "fused", "gather")
#: largest edge stack that ``"auto"`` runs through ``"select"`` (E networks on every sample)
AUTO_SELECT_MAX_EDGES = 16
#: tiles the edge-sorted batch is cut into by ``apply_grouped`` (wasted work <= (E - 1) / GROUP_TILES)
GROUP_TILES = 16
#: smallest tile of ``apply_grouped`` (tiny batches: fewer, fuller tiles)
GROUP_MIN_TILE = 8
CONV_IMPLS = ("matmul", "xla")
DTYPES = ("float32", "bfloat16")


@dataclass(frozen=True)
class NetworkConfig:
    """Which network: ``mlp`` (small, fast on CPU), ``paper`` (appendix E: 2 conv [64, 64] + 2 dense) or
    ``reference`` (the published code's: separate actor and critic, conv + 2x2 max-pool stages)."""

    # mlp (small, fast on CPU), paper (2 conv + 2 dense) or reference (separate actor/critic convs with max-pool)
    arch: str = "mlp"
    hidden: int = 64  # width of the dense layers (mlp, paper; the reference network's are 64, 36)
    conv_channels: tuple[int, ...] = (64, 64)  # channels of the paper / reference network's convs
    # how the per-edge networks are applied to a batch: auto, present, group, select or gather (the module
    # docstring); every mode gives the same outputs to float round-off, so this is a speed setting
    edge_apply: str = "auto"
    # "matmul": convs as patch einsums (batched matmuls under the edge/seed vmaps; fast on GPU and CPU);
    # "xla": flax's nn.Conv (grouped convolutions under those vmaps). Same parameters and outputs.
    conv_impl: str = "matmul"
    # compute dtype of the paper network's convs and dense layers (parameters, heads' outputs and the
    # loss stay float32); bfloat16 doubles the matmul rate on tensor-core GPUs
    dtype: str = "float32"
    # gain of the value head's init (PureJaxRL: 1.0, ours: 0.01 like the policy head); see
    # ``_value_init`` for why it matters on sparse-reward edges
    value_init_gain: float = 0.01

    def __post_init__(self) -> None:
        if isinstance(self.value_init_gain, bool) or not isinstance(self.value_init_gain, int | float) \
                or self.value_init_gain < 0:
            raise ValueError(f"network.value_init_gain must be a number >= 0, got {self.value_init_gain!r}")
        if self.dtype not in DTYPES:
            raise ValueError(f"network.dtype must be one of {DTYPES}, got {self.dtype!r}")
        if self.conv_impl not in CONV_IMPLS:
            raise ValueError(f"network.conv_impl must be one of {CONV_IMPLS}, got {self.conv_impl!r}")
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


def _value_init(gain: float) -> nn.initializers.Initializer:
    """The value head's init; gain 0 gives exact zeros.

    Why it matters on sparse-reward edges: before the first success every return is 0, so a critic that
    starts at V(s) = +c makes every terminating step look like a loss of c. On Door-Key the step that ends an
    edge episode early is almost always ``forward`` into lava, so the normalised advantages push ``forward`` to
    ~0 % within ~15 updates and the policy can no longer move to find a reward (bench/RESULTS.md, Findings).
    A critic that starts near 0 predicts the reward-free return and leaves the untrained policy alone.
    """
    return nn.initializers.zeros_init() if gain == 0 else _init(gain)


def _preprocess(obs: jax.Array) -> jax.Array:
    """Observations arrive compact (uint8 one-hot planes or floats); the network works in float32."""
    return obs.astype(jnp.float32)


class MLPActorCritic(nn.Module):
    """Separate actor and critic MLPs (PureJaxRL's default), tanh."""

    num_actions: int
    hidden: int = 64
    value_init_gain: float = NetworkConfig.value_init_gain

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = _preprocess(obs).reshape(obs.shape[0], -1)
        init = _init(2.0**0.5)
        a = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        a = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(a))
        logits = nn.Dense(self.num_actions, kernel_init=_init(0.01))(a)
        c = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        c = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(c))
        value = nn.Dense(1, kernel_init=_value_init(self.value_init_gain))(c)
        return logits, value[..., 0]


class PatchConv(nn.Module):
    """3x3-style SAME convolution written as shifted slices + one einsum (same parameters as ``nn.Conv``).

    Why: the edge stack and the seed vmap put a batch axis on the conv *weights*. XLA lowers a conv with
    batched weights to a grouped convolution, whose gradient is very slow on GPU (cuDNN) and inside
    ``lax.scan`` on CPU; as an einsum over patches the same computation is a batched matmul. The
    ``kernel`` [kh, kw, cin, cout] and ``bias`` params match ``nn.Conv``'s layout, values and init.
    """

    features: int
    kernel_size: tuple[int, int] = (3, 3)
    kernel_init: nn.initializers.Initializer = nn.initializers.lecun_normal()
    dtype: Any = None  # compute dtype (None: the input's)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kh, kw = self.kernel_size
        cin = x.shape[-1]
        kernel = self.param("kernel", self.kernel_init, (kh, kw, cin, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        h, w = x.shape[-3], x.shape[-2]
        top, left = (kh - 1) // 2, (kw - 1) // 2
        pad = [(0, 0)] * (x.ndim - 3) + [(top, kh - 1 - top), (left, kw - 1 - left), (0, 0)]
        if self.dtype is not None:
            x, kernel, bias = (v.astype(self.dtype) for v in (x, kernel, bias))
        xp = jnp.pad(x, pad)
        patches = jnp.stack(
            [jnp.stack([xp[..., i : i + h, j : j + w, :] for j in range(kw)], -2) for i in range(kh)], -3
        )  # [..., H, W, kh, kw, cin]
        return jnp.einsum("...hwijc,ijco->...hwo", patches, kernel) + bias


class PaperActorCritic(nn.Module):
    """Appendix E: 2 conv layers [64, 64] then 2 linear layers with relu; shared torso, two heads."""

    num_actions: int
    hidden: int = 64
    conv_channels: Sequence[int] = (64, 64)
    conv_impl: str = "matmul"
    dtype: str = "float32"
    value_init_gain: float = NetworkConfig.value_init_gain

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = _preprocess(obs)
        dt = jnp.dtype(self.dtype)
        if x.ndim == 2:  # flat observations: no spatial structure to convolve
            x = x[:, None, None, :]
        init = _init(2.0**0.5)
        for i, ch in enumerate(self.conv_channels):
            if self.conv_impl == "matmul":
                conv = PatchConv(ch, (3, 3), kernel_init=init, dtype=dt, name=f"Conv_{i}")
            else:
                conv = nn.Conv(ch, (3, 3), padding="SAME", kernel_init=init, dtype=dt, name=f"Conv_{i}")
            x = nn.relu(conv(x))
        x = x.reshape(x.shape[0], -1)
        x = nn.relu(nn.Dense(self.hidden, kernel_init=init, dtype=dt)(x))
        x = nn.relu(nn.Dense(self.hidden, kernel_init=init, dtype=dt)(x))
        logits = nn.Dense(self.num_actions, kernel_init=_init(0.01))(x.astype(jnp.float32))
        value = nn.Dense(1, kernel_init=_value_init(self.value_init_gain))(x.astype(jnp.float32))
        return logits, value[..., 0]


#: The reference network's linear widths after the convs: Linear(features, 64)-ReLU-Linear(64, 36)-ReLU.
REFERENCE_DENSE = (64, 36)


class ReferenceTorso(nn.Module):
    """One tower of the reference network: per conv, Conv(k3, SAME)-ReLU-MaxPool(2x2, stride 2), then flatten
    and the ReLU dense layers. A 10 x 10 grid pools to 5 x 5, then 2 x 2 (floor: the last row and column of
    the 5 x 5 map are dropped, as PyTorch's MaxPool2d does), so 16 channels give 64 features."""

    conv_channels: Sequence[int] = (8, 16)
    dense: Sequence[int] = REFERENCE_DENSE
    conv_impl: str = "matmul"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        init = _init(2.0**0.5)
        for i, ch in enumerate(self.conv_channels):
            if self.conv_impl == "matmul":
                conv = PatchConv(ch, (3, 3), kernel_init=init, name=f"Conv_{i}")
            else:
                conv = nn.Conv(ch, (3, 3), padding="SAME", kernel_init=init, name=f"Conv_{i}")
            x = nn.max_pool(nn.relu(conv(x)), (2, 2), strides=(2, 2), padding="VALID")
        x = x.reshape(x.shape[0], -1)
        for width in self.dense:
            x = nn.relu(nn.Dense(width, kernel_init=init)(x))
        return x


class ReferenceActorCritic(nn.Module):
    """The published code's network: separate actor and critic towers (``ReferenceTorso``) on the raw
    integer grid (cast to float, not normalised), a linear policy head (softmax in the loss) and a linear
    value head. Top-level modules are named ``actor`` and ``critic`` (``critic_labels`` reads the names)."""

    num_actions: int
    conv_channels: Sequence[int] = (8, 16)
    conv_impl: str = "matmul"
    value_init_gain: float = NetworkConfig.value_init_gain

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = _preprocess(obs)
        if x.ndim != 4:
            raise ValueError(f"network.arch=reference needs grid observations [B, H, W, C], got shape {obs.shape}")
        a = ReferenceTorso(self.conv_channels, conv_impl=self.conv_impl, name="actor")(x)
        c = ReferenceTorso(self.conv_channels, conv_impl=self.conv_impl, name="critic")(x)
        logits = nn.Dense(self.num_actions, kernel_init=_init(0.01), name="actor_head")(a)
        value = nn.Dense(1, kernel_init=_value_init(self.value_init_gain), name="critic_head")(c)
        return logits, value[..., 0]


def critic_labels(params: Any) -> Any:
    """"critic" for every parameter under a top-level module whose name starts with ``critic``, else "actor"
    (the labels of ``optax.multi_transform`` for a separate critic learning rate)."""

    def label(path: tuple, _: Any) -> str:
        names = [str(getattr(k, "key", k)) for k in path]
        return "critic" if any(n.startswith("critic") for n in names) else "actor"

    return jax.tree_util.tree_map_with_path(label, params)


def make_network(config: NetworkConfig, num_actions: int) -> nn.Module:
    """The flax module for one edge's policy."""
    if config.arch == "mlp":
        return MLPActorCritic(num_actions=num_actions, hidden=config.hidden, value_init_gain=config.value_init_gain)
    if config.arch == "reference":
        return ReferenceActorCritic(num_actions=num_actions, conv_channels=config.conv_channels,
                                    conv_impl=config.conv_impl, value_init_gain=config.value_init_gain)
    return PaperActorCritic(
        num_actions=num_actions,
        hidden=config.hidden,
        conv_channels=config.conv_channels,
        conv_impl=config.conv_impl,
        dtype=config.dtype,
        value_init_gain=config.value_init_gain,
    )


def init_stack(module: nn.Module, key: jax.Array, num_edges: int, obs_example: jax.Array) -> Any:
    """Parameters of ``num_edges`` independently initialised networks, stacked on a leading axis."""
    keys = jax.random.split(key, num_edges)
    return jax.vmap(lambda k: module.init(k, obs_example[None]))(keys)


def where_edges(mask: jax.Array, new: Any, old: Any) -> Any:
    """Pytrees with a leading edge (or env) axis: ``new``'s entries where ``mask`` (bool[E]) holds, else ``old``'s.

    How the learners keep an edge bit-identical when it must not change (no data, a KL stop, a rollback).
    """

    def sel(n: jax.Array, o: jax.Array) -> jax.Array:
        return jnp.where(mask.reshape((-1,) + (1,) * (n.ndim - 1)), n, o)

    return jax.tree.map(sel, new, old)


def resolve_edge_apply(mode: str, arch: str, num_edges: int, backend: str | None = None) -> str:
    """The mode ``apply_stack`` runs for ``network.edge_apply = mode``; "auto" picks one for the device.

    Why "auto" is "fused" for the MLP on an accelerator: "present" guards every edge's network with a
    ``lax.cond``, whose predicate the GPU must hand to the host before each branch, so a rollout step waits on
    E round trips; "select" runs the E small MLPs as batched matmuls with no conditional. One H100, our
    learner against the single-task anchor (bench/RESULTS.md): 0.517 -> 0.683 of the anchor's rate at 128
    envs x 10 seeds, 0.771 -> 0.803 at 4,096 x 4. "fused" is "select" with one first-layer matmul laid out
    before the rollout's loop (``apply_fused_mlp``): 0.755 -> 0.780 at 128 x 10 and 0.822 -> 0.836 at
    4,096 x 4 (one H100, side by side). On a CPU a conditional costs nothing and "present" is the faster
    one; for the conv networks "select" would multiply the rollout's convolutions by E. Stacks of more than
    ``AUTO_SELECT_MAX_EDGES`` edges stay on "present" (select's work grows with E).
    """
    if mode != "auto":
        return mode
    accelerator = (backend or jax.default_backend()) != "cpu"
    return "fused" if accelerator and arch == "mlp" and num_edges <= AUTO_SELECT_MAX_EDGES else "present"


def apply_stack(
    module: nn.Module, params: Any, obs: jax.Array, edge: jax.Array, mode: str = "group"
) -> tuple[jax.Array, jax.Array]:
    """(logits [B, A], value [B]) where sample b uses the network of edge ``edge[b]``.

    Negative edge indices (no edge) are clipped to 0; callers mask such samples out. ``params`` may be a
    ``FusedMLPStack`` (``fuse_stack``), which runs the "fused" mode.
    """
    first = None
    if isinstance(params, FusedMLPStack):  # laid out by ``fuse_stack`` for "fused"
        params, first, mode = params.params, params.first, "fused"
    num_edges = jax.tree.leaves(params)[0].shape[0]
    if mode not in EDGE_APPLY:
        raise ValueError(f"edge_apply must be one of {EDGE_APPLY}, got {mode!r}")
    if mode == "auto":  # callers that know the network's arch resolve it first (resolve_edge_apply)
        mode = "present"
    if num_edges == 1:  # a one-edge stack (the focus update): one network without the edge axis, as a
        # single-task PPO applies it (a vmap over an axis of 1 makes XLA:CPU batch every matmul)
        return module.apply(jax.tree.map(lambda p: p[0], params), obs)
    edge = jnp.clip(edge, 0, num_edges - 1)
    if mode == "present":
        return apply_present(module, params, obs, edge)
    if mode == "group":
        return apply_grouped(module, params, obs, edge)
    if mode == "fused" and isinstance(module, MLPActorCritic):
        return apply_fused_mlp(params, obs, edge, first)
    if mode in ("select", "fused"):
        logits_all, values_all = jax.vmap(lambda p: module.apply(p, obs))(params)  # [E, B, A], [E, B]
        onehot = jax.nn.one_hot(edge, logits_all.shape[0], dtype=logits_all.dtype)  # [B, E]
        logits = jnp.einsum("eba,be->ba", logits_all, onehot)
        value = jnp.einsum("eb,be->b", values_all, onehot)
        return logits, value
    per_sample = jax.tree.map(lambda p: p[edge], params)
    logits, value = jax.vmap(lambda p, o: module.apply(p, o[None]))(per_sample, obs)
    return logits[:, 0], value[:, 0]


#: The parameter names of ``MLPActorCritic``'s layers: (first, second, head) of the actor, then of the critic.
_MLP_TOWERS = (("Dense_0", "Dense_1", "Dense_2"), ("Dense_3", "Dense_4", "Dense_5"))


@struct.dataclass
class FusedMLPStack:
    """An ``MLPActorCritic`` stack with its first layers already laid out for ``apply_fused_mlp``.

    Why: a rollout applies the same parameters at every step; laying the first layers out once before
    its loop (``fuse_stack``) keeps that copy out of the loop whatever XLA's loop passes decide.
    ``apply_stack`` accepts it wherever it accepts the stack itself.
    """

    params: Any  # the stack, as ``init_stack`` makes it
    first: jax.Array  # [features, E x 2 x hidden]: both towers' first-layer kernels of every edge, side by side


def _fused_first(params: Any) -> jax.Array:
    p = params["params"]
    (a0, _, _), (c0, _, _) = _MLP_TOWERS
    w = jnp.concatenate([p[a0]["kernel"], p[c0]["kernel"]], -1)  # [E, F, 2H]
    return jnp.transpose(w, (1, 0, 2)).reshape(w.shape[1], -1)


def fuse_stack(module: nn.Module, params: Any, mode: str) -> Any:
    """``params`` as the rollout of mode ``mode`` applies them: a ``FusedMLPStack`` for "fused" on an MLP
    stack of several edges, else ``params`` unchanged."""
    if mode != "fused" or not isinstance(module, MLPActorCritic) or jax.tree.leaves(params)[0].shape[0] == 1:
        return params
    return FusedMLPStack(params=params, first=_fused_first(params))


def apply_fused_mlp(
    params: Any, obs: jax.Array, edge: jax.Array, first: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """``apply_stack``'s "fused" mode for an ``MLPActorCritic`` stack (``edge`` in [0, E)).

    Why: "select" runs the E networks as a dot batched over the edge axis; the GPU programs then hold
    layout transposes of the stacked [E, features, hidden] first-layer kernels inside their loops, and the
    first layer is most of the network's work. Here both towers' first layers of all edges form one
    [features, E x 2H] matrix (``first``, laid out by ``fuse_stack`` before a rollout's loop; computed
    here if not given), one matmul gives every edge's first layer, each sample keeps its own edge's, and
    the later (hidden x hidden) layers run for every edge on that one input and are picked again. A
    sample's result is its edge's network on its observation, as in "select", to float round-off.
    """
    p = params["params"]
    (a0, a1, a2), (c0, c1, c2) = _MLP_TOWERS
    num_edges, _, hidden = p[a0]["kernel"].shape
    w = _fused_first(params) if first is None else first
    x = _preprocess(obs).reshape(obs.shape[0], -1)
    onehot = jax.nn.one_hot(edge, num_edges, dtype=x.dtype)  # [B, E]
    h = jnp.einsum("bej,be->bj", (x @ w).reshape(x.shape[0], num_edges, 2 * hidden), onehot)
    h = jnp.tanh(h + onehot @ jnp.concatenate([p[a0]["bias"], p[c0]["bias"]], -1))  # [B, 2H]

    def dense(name: str, z: jax.Array) -> jax.Array:  # every edge's layer on z [B, in], each sample's kept
        out = jnp.einsum("bj,ejk->bek", z, p[name]["kernel"]) + p[name]["bias"][None]
        return jnp.einsum("bek,be->bk", out, onehot)

    logits = dense(a2, jnp.tanh(dense(a1, h[:, :hidden])))
    value = dense(c2, jnp.tanh(dense(c1, h[:, hidden:])))
    return logits, value[:, 0]


def loss_edge_apply(mode: str) -> str:
    """The mode a loss differentiates through: "select" for "present" (and "auto"; same forward values; the
    learner's gradients stay those of the full stack, bit for bit), else ``mode`` itself."""
    return "select" if mode in ("present", "auto") else mode


def apply_grouped(
    module: nn.Module, params: Any, obs: jax.Array, edge: jax.Array, tiles: int = GROUP_TILES
) -> tuple[jax.Array, jax.Array]:
    """``apply_stack``'s "group" mode: each sample through its own edge's network at ~1 network's cost.

    Why: running all E networks on the whole batch and selecting costs E x the FLOPs, and a batch of a
    run mostly uses one or two edges. Samples are sorted by edge (``edge`` in [0, E)), the sorted batch is
    cut into ``tiles`` tiles of T samples, and every run of equal edges inside a tile is a work item: a
    tile holds one item per edge it contains, so there are at most ``tiles + E - 1`` items, each a
    T-sample batch through one edge's parameters (gathered per item). Rows of an item that belong to
    another edge are computed and dropped. Static shapes throughout; differentiable (the parameter gather
    transposes to a scatter-add, so an edge without samples gets an exactly zero gradient).
    """
    num_edges = jax.tree.leaves(params)[0].shape[0]
    batch = obs.shape[0]
    tile = max(GROUP_MIN_TILE, -(-batch // tiles))
    n_tiles = -(-batch // tile)
    padded = n_tiles * tile
    order = jnp.argsort(edge, stable=True)
    group = edge[order]
    x = obs[order]
    if padded > batch:  # pad with rows of the last edge: no new item boundary
        group = jnp.concatenate([group, jnp.broadcast_to(group[-1], (padded - batch,))])
        x = jnp.concatenate([x, jnp.zeros((padded - batch,) + x.shape[1:], x.dtype)])
    pos = jnp.arange(padded)
    tile_of = pos // tile
    change = (tile_of[1:] != tile_of[:-1]) | (group[1:] != group[:-1])
    item = jnp.concatenate([jnp.zeros(1, jnp.int32), jnp.cumsum(change, dtype=jnp.int32)])  # [padded]
    n_items = min(n_tiles + num_edges - 1, n_tiles * num_edges)
    item_tile = jnp.zeros(n_items, jnp.int32).at[item].set(tile_of.astype(jnp.int32))
    item_edge = jnp.zeros(n_items, jnp.int32).at[item].set(group.astype(jnp.int32))
    xs = x.reshape((n_tiles, tile) + x.shape[1:])[item_tile]  # [items, T, ...]
    ps = jax.tree.map(lambda p: p[item_edge], params)
    logits, value = jax.vmap(module.apply)(ps, xs)  # [items, T, A], [items, T]
    lane = pos % tile
    logits_sorted, value_sorted = logits[item, lane][:batch], value[item, lane][:batch]
    inverse = jnp.zeros(batch, jnp.int32).at[order].set(jnp.arange(batch, dtype=jnp.int32))
    return logits_sorted[inverse], value_sorted[inverse]


@custom_vmap
def any_over_vmap(x: jax.Array) -> jax.Array:
    """``x`` (bool) unchanged; under ``vmap``, ``any`` over the mapped axis, unmapped.

    Why: ``lax.cond`` under ``vmap`` with a batched predicate runs both branches. A predicate made the
    same for every mapped member ("some seed needs this") keeps the cond a cond, so the skipped branch
    costs nothing for all of them at once.
    """
    return x


@any_over_vmap.def_vmap
def _any_over_vmap_rule(axis_size: int, in_batched: list[bool], x: jax.Array) -> tuple[jax.Array, bool]:
    del axis_size
    return any_over_vmap(jnp.any(x, 0) if in_batched[0] else x), False


def apply_present(module: nn.Module, params: Any, obs: jax.Array, edge: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``apply_stack``'s "present" mode: one network on the whole batch per edge the batch uses.

    Slot j holds the j-th smallest edge present in the batch; its network is computed only if some
    batch (any seed under ``vmap``, see ``any_over_vmap``) has a j-th edge, so the cost is the largest
    number of distinct edges of one batch. Each slot's outputs are kept for its edge's samples; a sample's
    result is its own edge's network on its own observation, as in "select".
    """
    num_edges = jax.tree.leaves(params)[0].shape[0]
    present = jnp.any(edge[:, None] == jnp.arange(num_edges)[None, :], 0)  # [E]
    slots = jnp.sort(jnp.where(present, jnp.arange(num_edges), num_edges))  # present edges first, then E
    shapes = jax.eval_shape(module.apply, jax.tree.map(lambda p: p[0], params), obs)
    out = jax.tree.map(lambda sd: jnp.zeros(sd.shape, sd.dtype), shapes)

    def slot(j: int, acc: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        e = slots[j]

        def run(acc: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
            p = jax.tree.map(lambda x: x[jnp.minimum(e, num_edges - 1)], params)
            logits, value = module.apply(p, obs)
            mine = edge == e
            return jnp.where(mine[:, None], logits, acc[0]), jnp.where(mine, value, acc[1])

        return jax.lax.cond(any_over_vmap(e < num_edges), run, lambda a: a, acc)

    for j in range(num_edges):
        out = slot(j, out)
    return out
