"""Device-resident ring buffers of whole episodes, one per edge, with HER ('future') sampling.

Why our own: flashbax is not installed, and HER needs whole episodes (a relabelled goal is an achieved
goal of a later step of the same episode). Layout, per edge e and slot n (T = episode length):
``obs[e, n, t]`` for t = 0..T (the last one is the state after the final action), ``ag`` likewise
(achieved goals), ``goal[e, n]`` (the episode's desired goal, constant within an episode) and
``act[e, n, t]`` for t < T and ``keep[e, n, t]`` for t = 0..T (the task's state constraints hold in
step t's state: for an LSTS edge, its reach-avoid "avoid" half; all True for a plain goal-reaching task).
Every array has a leading edge axis so that one buffer serves E policies.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EpisodeBuffer:
    """Ring buffer of whole episodes per edge (HER relabels goals within an episode)."""
    obs: jax.Array  # [E, N, T+1, O]
    ag: jax.Array  # [E, N, T+1, G]
    goal: jax.Array  # [E, N, G]
    act: jax.Array  # [E, N, T, A]
    keep: jax.Array  # bool[E, N, T+1]: the constraints hold in state t (else the reward is ``fail_reward``)
    ptr: jax.Array  # int32[E]: next slot to write
    size: jax.Array  # int32[E]: filled slots (<= N)

    @property
    def capacity(self) -> int:
        """Episodes each edge's ring holds (N)."""
        return self.obs.shape[1]

    @property
    def episode_length(self) -> int:
        """Steps per stored episode (T)."""
        return self.act.shape[2]


@struct.dataclass
class Episodes:
    """A batch of M whole episodes (leading axis M), in the buffer's layout."""

    obs: jax.Array  # [M, T+1, O]
    ag: jax.Array  # [M, T+1, G]
    goal: jax.Array  # [M, G]
    act: jax.Array  # [M, T, A]
    keep: jax.Array | None = None  # bool[M, T+1]; None: no constraint (all True)


@struct.dataclass
class HERBatch:
    """Relabelled transitions, [E, B, ...] (one minibatch per edge) plus which edges had any data."""

    obs: jax.Array
    goal: jax.Array
    act: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    valid: jax.Array  # bool[E]


def init_buffer(
    num_edges: int, capacity: int, episode_length: int, obs_size: int, goal_size: int, act_size: int
) -> EpisodeBuffer:
    """An empty buffer of ``capacity`` episodes per edge."""
    for name, v in (
        ("num_edges", num_edges),
        ("capacity", capacity),
        ("episode_length", episode_length),
        ("obs_size", obs_size),
        ("goal_size", goal_size),
        ("act_size", act_size),
    ):
        if int(v) < 1:
            raise ValueError(f"replay.{name} must be >= 1, got {v}")
    E, N, T = num_edges, capacity, episode_length
    z = lambda *s: jnp.zeros(s, jnp.float32)
    return EpisodeBuffer(
        obs=z(E, N, T + 1, obs_size),
        ag=z(E, N, T + 1, goal_size),
        goal=z(E, N, goal_size),
        act=z(E, N, T, act_size),
        keep=jnp.ones((E, N, T + 1), bool),
        ptr=jnp.zeros(E, jnp.int32),
        size=jnp.zeros(E, jnp.int32),
    )


def add_episodes(
    buf: EpisodeBuffer, eps: Episodes, edge: jax.Array, valid: jax.Array | None = None
) -> EpisodeBuffer:
    """Write episode m into edge ``edge[m]``'s ring (oldest overwritten); ``valid[m] = False`` skips it.

    One scatter for the whole batch: the slot of an episode is its edge's pointer plus its rank among the
    batch's episodes of that edge. At most ``capacity`` valid episodes per edge per call.
    """
    M = eps.goal.shape[0]
    E, N = buf.ptr.shape[0], buf.capacity
    edge = jnp.asarray(edge, jnp.int32).reshape(M)
    valid = jnp.ones(M, bool) if valid is None else jnp.asarray(valid, bool).reshape(M)
    onehot = jax.nn.one_hot(edge, E, dtype=jnp.int32) * valid[:, None]  # [M, E]
    rank = jnp.take_along_axis(jnp.cumsum(onehot, axis=0) - 1, edge[:, None], 1)[:, 0]
    slot = (buf.ptr[edge] + rank) % N
    e_idx = jnp.where(valid, edge, E)  # out of bounds -> dropped
    count = onehot.sum(0)

    def put(dst, src):
        return dst.at[e_idx, slot].set(src, mode="drop")

    return buf.replace(
        obs=put(buf.obs, eps.obs),
        ag=put(buf.ag, eps.ag),
        goal=put(buf.goal, eps.goal),
        act=put(buf.act, eps.act),
        keep=put(buf.keep, jnp.ones(eps.ag.shape[:2], bool) if eps.keep is None else jnp.asarray(eps.keep, bool)),
        ptr=(buf.ptr + count) % N,
        size=jnp.minimum(buf.size + count, N),
    )


def sample_her(
    buf: EpisodeBuffer,
    key: jax.Array,
    batch_size: int,
    future_p: float,
    reward_fn: Callable[[jax.Array, jax.Array], jax.Array],
    fail_reward: float = -1.0,
) -> HERBatch:
    """``batch_size`` transitions per edge; with probability ``future_p`` the goal is replaced by the
    achieved goal of a uniformly chosen later step of the same episode (HER 'future', k = p / (1 - p)).
    Rewards are recomputed with ``reward_fn(achieved_next, goal)``, and are ``fail_reward`` (the sparse
    -1 / 0 convention's failure) wherever the next state breaks the episode's constraints (``keep``
    False): relabelling changes the goal, never the constraints. Edges with no episode: valid False.
    """
    E, T = buf.ptr.shape[0], buf.episode_length

    def one_edge(b_obs, b_ag, b_goal, b_act, b_keep, size, k):
        k_ep, k_t, k_her, k_fut = jax.random.split(k, 4)
        ep = jax.random.randint(k_ep, (batch_size,), 0, jnp.maximum(size, 1))
        t = jax.random.randint(k_t, (batch_size,), 0, T)
        her = jax.random.uniform(k_her, (batch_size,)) < future_p
        offset = (jax.random.uniform(k_fut, (batch_size,)) * (T - t)).astype(jnp.int32)
        future = jnp.minimum(t + 1 + offset, T)
        goal = jnp.where(her[:, None], b_ag[ep, future], b_goal[ep])
        ag_next = b_ag[ep, t + 1]
        reward = jnp.where(b_keep[ep, t + 1], reward_fn(ag_next, goal), fail_reward)
        return b_obs[ep, t], goal, b_act[ep, t], reward, b_obs[ep, t + 1]

    o, g, a, r, o2 = jax.vmap(one_edge)(
        buf.obs, buf.ag, buf.goal, buf.act, buf.keep, buf.size, jax.random.split(key, E)
    )
    return HERBatch(obs=o, goal=g, act=a, reward=r, next_obs=o2, valid=buf.size > 0)
