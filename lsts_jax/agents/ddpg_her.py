"""DDPG + HER over a stack of E goal-conditioned edge policies, and a one-jit single-task driver.

Follows OpenAI baselines' HER defaults (Plappert et al. 2018): actor and critic 3 x 256 ReLU MLPs (tanh
actions), Adam 1e-3 for both, batch 256, gamma = 1 - 1/T, target networks with polyak 0.95 updated after
each cycle's gradient steps, targets clipped to [-1/(1-gamma), 0], action L2 penalty 1.0, observation and
goal normalisation with running statistics (clip raw 200, normalised 5, std >= 0.01), exploration =
Gaussian noise 0.2 plus a uniformly random action with probability 0.3, HER 'future' with k = 4
(future_p = 0.8), replay of whole episodes (``lsts_jax.agents.replay``). One change where the cycle has
more than baselines' 40 gradient steps: the targets are synced every 40 steps (``target_every``), not
once per cycle.

Everything learnable has a leading edge axis E (E = 1 for a single task), as in the PPO learner:
``act`` takes a per-sample edge index and evaluates all E actors in one call, ``update`` trains every edge
that has data and leaves an edge without data bit-identical (parameters, targets and optimizer state).

Policy input convention: ``obs`` passed to :func:`act` is ``concat(observation, desired_goal)`` (sizes
``obs_size`` + ``goal_size``, as given to :func:`init`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from lsts_jax.agents.networks import DTYPES, any_over_vmap, where_edges
from lsts_jax.agents.replay import EpisodeBuffer, Episodes, HERBatch, add_episodes, init_buffer, sample_her
from lsts_jax.distributed import constrain_envs
from lsts_jax.step_outputs import scan_packed
from lsts_jax.validation import require_positive_ints, require_unit_interval


@dataclass(frozen=True)
class DDPGHERConfig:
    """Hyper-parameters (baselines HER defaults) and the single-task driver's schedule."""

    hidden: tuple[int, ...] = (256, 256, 256)  # hidden layer widths of actor and critic
    # compute dtype of the actor's and critic's dense layers (parameters, outputs, losses and Adam stay
    # float32); bfloat16 runs the gradient step's GEMMs on a GPU's tensor cores (slower on a CPU)
    dtype: str = "float32"
    actor_lr: float = 1e-3  # actor Adam learning rate
    critic_lr: float = 1e-3  # critic Adam learning rate
    batch_size: int = 256  # transitions per gradient step
    gamma: float = 0.98  # discount factor
    polyak: float = 0.95  # target networks' polyak averaging factor
    # gradient steps between polyak syncs of the targets, and one more at the end of the cycle; 0 = once
    # per cycle. Baselines syncs once per cycle of 40 steps: 40 keeps that ratio when n_batches grows
    # (identical for n_batches <= 40). A per-cycle sync with many steps per cycle makes the targets lag
    # by cycles (PandaPush, 320 steps per cycle: 0.90 after 6.16e6 env steps, 1.29e6 with 40). rl-zoo's
    # sync after every step (1) with gamma 0.95 and 640 steps per cycle: 7.6e5 (bench/panda_bench.py's PUSH).
    target_every: int = 40
    action_l2: float = 1.0  # L2 penalty on the actor's actions
    clip_return: bool = True  # clip critic targets to the return range
    noise_eps: float = 0.2  # std of the Gaussian exploration noise
    random_eps: float = 0.3  # probability of a uniformly random action
    future_p: float = 0.8  # replay_k = 4
    clip_obs: float = 200.0  # observation clip before normalisation
    norm_clip: float = 5.0  # clip of the normalised observations
    norm_eps: float = 0.01  # floor of the normaliser's std
    buffer_episodes: int = 20_000  # 1e6 transitions at T = 50
    # driver: one cycle = collect num_envs episodes, store, n_batches gradient steps, polyak
    num_envs: int = 2
    n_batches: int = 40  # gradient steps per cycle
    num_cycles: int = 50  # cycles per epoch of the single-task driver
    eval_envs: int = 10  # evaluation episodes of the single-task driver
    eval_every: int = 10  # cycles between the single-task driver's evaluations
    # how the driver batches its envs: "vmap" (accelerators) or "map" (lax.map, a loop over single envs:
    # XLA:CPU runs vmapped MJX ~30x slower than such a loop)
    env_batch: str = "vmap"

    def __post_init__(self) -> None:
        if not self.hidden or any((not isinstance(h, int)) or h < 1 for h in self.hidden):
            raise ValueError(f"ddpg.hidden must be a non-empty tuple of ints >= 1, got {self.hidden!r}")
        require_positive_ints(
            self, ("batch_size", "buffer_episodes", "num_envs", "n_batches", "num_cycles", "eval_every"), "ddpg."
        )
        if not isinstance(self.target_every, int) or self.target_every < 0:
            raise ValueError(
                f"ddpg.target_every must be an integer >= 0 (0: one sync per cycle), got {self.target_every!r}"
            )
        if self.dtype not in DTYPES:
            raise ValueError(f"ddpg.dtype must be one of {DTYPES}, got {self.dtype!r}")
        if self.env_batch not in ("vmap", "map"):
            raise ValueError(f"ddpg.env_batch must be 'vmap' or 'map', got {self.env_batch!r}")
        if not isinstance(self.eval_envs, int) or self.eval_envs < 0:
            raise ValueError(f"ddpg.eval_envs must be an integer >= 0, got {self.eval_envs!r}")
        for name in ("actor_lr", "critic_lr", "clip_obs", "norm_clip", "norm_eps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ddpg.{name} must be > 0, got {getattr(self, name)}")
        require_unit_interval(self, ("polyak", "random_eps", "future_p"), "ddpg.")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"ddpg.gamma must be in [0, 1), got {self.gamma}")
        for name in ("action_l2", "noise_eps"):
            if getattr(self, name) < 0:
                raise ValueError(f"ddpg.{name} must be >= 0, got {getattr(self, name)}")
        if self.num_envs > self.buffer_episodes:
            raise ValueError(
                f"ddpg.num_envs ({self.num_envs}) must be <= buffer_episodes "
                f"({self.buffer_episodes}): one cycle's episodes must fit in the ring"
            )


# ---- networks ----------------------------------------------------------------------------------------
def _dense(features: int, dtype: str) -> nn.Dense:
    """A layer of actor and critic: Xavier-uniform kernel, computed in ``dtype`` (parameters float32)."""
    return nn.Dense(features, kernel_init=nn.initializers.xavier_uniform(), dtype=dtype)


class Actor(nn.Module):
    """Deterministic policy: MLP with ReLU hidden layers and tanh actions in [-1, 1]."""
    hidden: tuple[int, ...]
    act_size: int
    dtype: str = "float32"  # compute dtype of the dense layers (DDPGHERConfig.dtype)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for h in self.hidden:
            x = nn.relu(_dense(h, self.dtype)(x))
        return jnp.tanh(_dense(self.act_size, self.dtype)(x).astype(jnp.float32))


class Critic(nn.Module):
    """Q(s, g, a): MLP with ReLU hidden layers and a scalar output."""
    hidden: tuple[int, ...]
    dtype: str = "float32"  # compute dtype of the dense layers (DDPGHERConfig.dtype)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for h in self.hidden:
            x = nn.relu(_dense(h, self.dtype)(x))
        return _dense(1, self.dtype)(x)[..., 0].astype(jnp.float32)


# ---- running normalisation (per edge) ----------------------------------------------------------------
@struct.dataclass
class RunningNorm:
    """Running mean / variance per edge (Chan et al. parallel update), for observation and goal normalisation."""
    count: jax.Array  # [E]
    mean: jax.Array  # [E, D]
    m2: jax.Array  # [E, D]


def _norm_init(num_edges: int, dim: int) -> RunningNorm:
    return RunningNorm(
        count=jnp.zeros(num_edges), mean=jnp.zeros((num_edges, dim)), m2=jnp.zeros((num_edges, dim))
    )


def _norm_update(norm: RunningNorm, x: jax.Array, w: jax.Array) -> RunningNorm:
    """Merge samples x [M, K, D] weighted per edge by w [M, E] (Chan et al.'s parallel update)."""
    k = x.shape[1]
    n_b = w.sum(0) * k
    s = jnp.einsum("me,mkd->ed", w, x)
    ss = jnp.einsum("me,mkd->ed", w, jnp.square(x))
    mean_b = s / jnp.maximum(n_b, 1.0)[:, None]
    m2_b = jnp.maximum(ss - n_b[:, None] * jnp.square(mean_b), 0.0)
    n = norm.count + n_b
    delta = mean_b - norm.mean
    frac = (n_b / jnp.maximum(n, 1.0))[:, None]
    mean = norm.mean + delta * frac
    m2 = norm.m2 + m2_b + jnp.square(delta) * (norm.count * n_b / jnp.maximum(n, 1.0))[:, None]
    return RunningNorm(count=n, mean=mean, m2=m2)


def _normalize(
    mean: jax.Array, m2: jax.Array, count: jax.Array, x: jax.Array, cfg: DDPGHERConfig
) -> jax.Array:
    std = jnp.sqrt(jnp.maximum(m2 / jnp.maximum(count, 1.0)[..., None], cfg.norm_eps**2))
    x = jnp.clip(x, -cfg.clip_obs, cfg.clip_obs)
    return jnp.clip((x - mean) / std, -cfg.norm_clip, cfg.norm_clip)


# ---- learner state -----------------------------------------------------------------------------------
@struct.dataclass
class DDPGState:
    """Everything learnable of the edge-stacked DDPG + HER learner (leading edge axis E)."""
    actor: Any  # params, leading edge axis E
    critic: Any
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    obs_norm: RunningNorm
    goal_norm: RunningNorm
    updates: jax.Array  # int32[E]: gradient steps taken by each edge
    config: DDPGHERConfig = struct.field(pytree_node=False)
    obs_size: int = struct.field(pytree_node=False)
    goal_size: int = struct.field(pytree_node=False)
    act_size: int = struct.field(pytree_node=False)

    @property
    def num_edges(self) -> int:
        """Number of edge policies E in the stack."""
        return int(self.updates.shape[0])


def _modules(cfg: DDPGHERConfig, act_size: int) -> tuple[Actor, Critic]:
    return Actor(cfg.hidden, act_size, cfg.dtype), Critic(cfg.hidden, cfg.dtype)


def _optimizers(cfg: DDPGHERConfig) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    return optax.adam(cfg.actor_lr), optax.adam(cfg.critic_lr)


def init(
    key: jax.Array, obs_size: int, goal_size: int, act_size: int, num_edges: int, config: DDPGHERConfig
) -> DDPGState:
    """E independently initialised actor/critic pairs (targets = copies), Adam states, empty normalisers."""
    for name, v in (
        ("obs_size", obs_size),
        ("goal_size", goal_size),
        ("act_size", act_size),
        ("num_edges", num_edges),
    ):
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"ddpg_her.init: {name} must be an integer >= 1, got {v!r}")
    actor_m, critic_m = _modules(config, act_size)
    tx_a, tx_c = _optimizers(config)
    k_a, k_c = jax.random.split(key)
    x_a = jnp.zeros((1, obs_size + goal_size))
    x_c = jnp.zeros((1, obs_size + goal_size + act_size))
    actor = jax.vmap(lambda k: actor_m.init(k, x_a))(jax.random.split(k_a, num_edges))
    critic = jax.vmap(lambda k: critic_m.init(k, x_c))(jax.random.split(k_c, num_edges))
    return DDPGState(
        actor=actor,
        critic=critic,
        actor_target=actor,
        critic_target=critic,
        actor_opt=jax.vmap(tx_a.init)(actor),
        critic_opt=jax.vmap(tx_c.init)(critic),
        obs_norm=_norm_init(num_edges, obs_size),
        goal_norm=_norm_init(num_edges, goal_size),
        updates=jnp.zeros(num_edges, jnp.int32),
        config=config,
        obs_size=obs_size,
        goal_size=goal_size,
        act_size=act_size,
    )


def _inputs(state: DDPGState, e_norm: tuple, obs: jax.Array, goal: jax.Array) -> jax.Array:
    (oc, om, o2), (gc, gm, g2) = e_norm
    cfg = state.config
    return jnp.concatenate([_normalize(om, o2, oc, obs, cfg), _normalize(gm, g2, gc, goal, cfg)], -1)


def _edge_norms(state: DDPGState) -> tuple:
    on, gn = state.obs_norm, state.goal_norm
    return (on.count, on.mean, on.m2), (gn.count, gn.mean, gn.m2)


def policy(state: DDPGState, obs: jax.Array, edge_idx: jax.Array) -> jax.Array:
    """Deterministic actions [B, A] in [-1, 1]; sample b uses edge ``edge_idx[b]``'s actor."""
    actor_m, _ = _modules(state.config, state.act_size)
    o, g = obs[..., : state.obs_size], obs[..., state.obs_size :]
    all_e = jax.vmap(lambda p, n: actor_m.apply(p, _inputs(state, n, o, g)))(state.actor, _edge_norms(state))
    edge = jnp.clip(jnp.asarray(edge_idx, jnp.int32), 0, state.num_edges - 1)
    onehot = jax.nn.one_hot(jnp.broadcast_to(edge, obs.shape[:1]), state.num_edges, dtype=all_e.dtype)
    return jnp.einsum("eba,be->ba", all_e, onehot)


def act(
    state: DDPGState, obs: jax.Array, edge_idx: jax.Array, key: jax.Array, explore: bool | jax.Array
) -> jax.Array:
    """Actions [B, A]; with ``explore``: + N(0, noise_eps) clipped, then uniform with prob. random_eps."""
    cfg = state.config
    u = policy(state, obs, edge_idx)
    k_n, k_r, k_u = jax.random.split(key, 3)
    noisy = jnp.clip(u + cfg.noise_eps * jax.random.normal(k_n, u.shape), -1.0, 1.0)
    rand = jax.random.uniform(k_r, u.shape[:1] + (1,)) < cfg.random_eps
    noisy = jnp.where(rand, jax.random.uniform(k_u, u.shape, minval=-1.0, maxval=1.0), noisy)
    return jnp.where(jnp.asarray(explore), noisy, u)


def update_normalizers(
    state: DDPGState, eps: Episodes, edge: jax.Array, valid: jax.Array | None = None
) -> DDPGState:
    """Fold new episodes into their edges' running statistics (observations; achieved and desired goals)."""
    M = eps.goal.shape[0]
    valid = jnp.ones(M, bool) if valid is None else jnp.asarray(valid, bool)
    w = jax.nn.one_hot(jnp.asarray(edge, jnp.int32).reshape(M), state.num_edges) * valid[:, None]
    goals = jnp.concatenate([eps.ag, eps.goal[:, None]], axis=1)
    return state.replace(
        obs_norm=_norm_update(state.obs_norm, eps.obs, w), goal_norm=_norm_update(state.goal_norm, goals, w)
    )


def update(state: DDPGState, batch: HERBatch, key: jax.Array | None = None) -> tuple[DDPGState, dict]:
    """One gradient step of actor and critic for every edge with ``batch.valid``; others stay identical.

    ``batch`` holds [E, B] transitions (``replay.sample_her``). Both losses use the pre-step critic, as in
    baselines. ``key`` is unused (DDPG's update is deterministic) and kept for the learner interface.
    """
    cfg = state.config
    actor_m, critic_m = _modules(cfg, state.act_size)
    tx_a, tx_c = _optimizers(cfg)
    lo = -1.0 / (1.0 - cfg.gamma) if cfg.clip_return else -jnp.inf

    def edge_step(actor, critic, actor_t, critic_t, opt_a, opt_c, norms, b):
        inp = lambda o, g: _inputs(state, norms, o, g)
        x, x2 = inp(b.obs, b.goal), inp(b.next_obs, b.goal)
        a2 = actor_m.apply(actor_t, x2)
        q2 = critic_m.apply(critic_t, jnp.concatenate([x2, a2], -1))
        y = jax.lax.stop_gradient(jnp.clip(b.reward + cfg.gamma * q2, lo, 0.0))

        def critic_loss(p):
            q = critic_m.apply(p, jnp.concatenate([x, b.act], -1))
            return jnp.mean(jnp.square(q - y)), q

        def actor_loss(p):
            pi = actor_m.apply(p, x)
            q_pi = critic_m.apply(critic, jnp.concatenate([x, pi], -1))
            return -jnp.mean(q_pi) + cfg.action_l2 * jnp.mean(jnp.square(pi))

        (c_loss, q), g_c = jax.value_and_grad(critic_loss, has_aux=True)(critic)
        a_loss, g_a = jax.value_and_grad(actor_loss)(actor)
        up_c, opt_c = tx_c.update(g_c, opt_c, critic)
        up_a, opt_a = tx_a.update(g_a, opt_a, actor)
        metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q)}
        return optax.apply_updates(actor, up_a), optax.apply_updates(critic, up_c), opt_a, opt_c, metrics

    actor, critic, opt_a, opt_c, metrics = jax.vmap(edge_step)(
        state.actor,
        state.critic,
        state.actor_target,
        state.critic_target,
        state.actor_opt,
        state.critic_opt,
        _edge_norms(state),
        batch,
    )
    m = batch.valid
    new = state.replace(
        actor=where_edges(m, actor, state.actor),
        critic=where_edges(m, critic, state.critic),
        actor_opt=where_edges(m, opt_a, state.actor_opt),
        critic_opt=where_edges(m, opt_c, state.critic_opt),
        updates=state.updates + m.astype(jnp.int32),
    )
    metrics = jax.tree.map(lambda v: jnp.where(m, v, jnp.nan), metrics)
    return new, metrics


def sync_targets(state: DDPGState, mask: jax.Array) -> DDPGState:
    """Polyak-average the target networks of the edges in ``mask``: target <- p * target + (1 - p) * main."""
    p = state.config.polyak
    mix = lambda t, n: p * t + (1.0 - p) * n
    return state.replace(
        actor_target=where_edges(mask, jax.tree.map(mix, state.actor_target, state.actor), state.actor_target),
        critic_target=where_edges(
            mask, jax.tree.map(mix, state.critic_target, state.critic), state.critic_target
        ),
    )


def learn(
    state: DDPGState,
    buf: EpisodeBuffer,
    key: jax.Array,
    reward_fn: Callable[[jax.Array, jax.Array], jax.Array],
    focus: jax.Array | None = None,
) -> tuple[DDPGState, dict]:
    """One cycle's learning: ``n_batches`` HER minibatch steps per edge with data, and polyak syncs.

    The targets are synced after every ``target_every`` steps and after the last one (``0``: only then).
    The metrics (actor and critic loss, Q mean; [E] each) are the means over the cycle's steps.

    ``focus`` (int32[K] of distinct edge indices, optional) restricts the cycle to those edges, as
    ``PPO.update``'s focus does: their learner state and replay rings are gathered into a K-stack, trained,
    and scattered back, so every other edge stays bit-identical and the cost is K/E of the full cycle (LSTS
    trains only the teacher's current edge). Metrics come back on the full edge axis (NaN outside the focus).
    """
    if focus is not None:
        focus = jnp.asarray(focus, jnp.int32)
        take = lambda tree: jax.tree.map(lambda x: x[focus], tree)
        sub, metrics = learn(take(state), take(buf), key, reward_fn)
        new = jax.tree.map(lambda full, part: full.at[focus].set(part), state, sub)
        out = jax.tree.map(lambda v: jnp.full((state.num_edges,), jnp.nan, v.dtype).at[focus].set(v), metrics)
        return new, out
    cfg = state.config

    def body(s, k):
        k_s, k_u = jax.random.split(k)
        # the minibatch axis split over the mesh's env axis (if any): data-parallel gradient steps
        return update(s, constrain_envs(sample_her(buf, k_s, cfg.batch_size, cfg.future_p, reward_fn), 1), k_u)

    every = min(cfg.target_every or cfg.n_batches, cfg.n_batches)
    n_full, rest = divmod(cfg.n_batches, every)
    has_data = buf.size > 0

    def block(s, keys):
        s, m = scan_packed(body, s, keys, (state.num_edges,))  # the step's [E] metrics as one buffer
        return sync_targets(s, has_data), jax.tree.map(lambda v: jnp.sum(v, 0), m)

    keys = jax.random.split(key, cfg.n_batches)
    full = keys[: n_full * every].reshape((n_full, every) + keys.shape[1:])
    state, sums = jax.lax.scan(block, state, full)
    sums = jax.tree.map(lambda v: jnp.sum(v, 0), sums)
    if rest:  # the cycle's last steps, then its last sync
        state, last = block(state, keys[n_full * every :])
        sums = jax.tree.map(jnp.add, sums, last)
    return state, jax.tree.map(lambda v: v / cfg.n_batches, sums)


class DDPGHER:
    """Object view of this module (init / act / update bound to one config), mirroring ``PPO``."""

    def __init__(self, config: DDPGHERConfig, obs_size: int, goal_size: int, act_size: int, num_edges: int):
        self.config, self.obs_size, self.goal_size = config, obs_size, goal_size
        self.act_size, self.num_edges = act_size, num_edges

    def init(self, key: jax.Array) -> DDPGState:
        """Fresh learner state for this learner's sizes and config."""
        return init(key, self.obs_size, self.goal_size, self.act_size, self.num_edges, self.config)

    act = staticmethod(act)
    update = staticmethod(update)
    learn = staticmethod(learn)


# ---- single-task driver ------------------------------------------------------------------------------
class TrainCarry(NamedTuple):
    """State of the single-task driver between cycles: learner, replay, PRNG key, counters."""
    agent: DDPGState
    buffer: EpisodeBuffer
    key: jax.Array
    env_steps: jax.Array  # int32: training interactions so far (evaluation excluded)
    cycle: jax.Array  # int32


class Trainer(NamedTuple):
    """``init(key) -> carry`` and ``run(carry, num_cycles) -> (carry, metrics)``, both jitted."""

    init: Callable[[jax.Array], TrainCarry]
    run: Callable[[TrainCarry, int], tuple[TrainCarry, dict]]
    rollout: Callable[..., tuple[Episodes, dict]]


def env_batched(f: Callable, mode: str) -> Callable:
    """``f`` over a leading batch axis: ``jax.vmap`` (``mode="vmap"``, accelerators) or ``lax.map`` (``"map"``,
    a loop over single envs: XLA:CPU runs vmapped MJX ~30x slower than such a loop)."""
    if mode == "vmap":
        return jax.vmap(f)
    return lambda *xs: jax.lax.map(lambda x: f(*x), xs)


def _build(env: Any, config: DDPGHERConfig):
    """DDPG + HER on one goal-conditioned brax-API env with ``goal_slices`` / ``compute_reward`` / ``dt``.

    Episodes run for ``env.episode_length`` steps without resetting on success (HER needs whole episodes);
    ``success`` is panda-gym's: the goal was reached at some step (the episode would have ended there).
    Evaluation episodes (deterministic policy) are not counted in ``env_steps``.

    A cycle learns first and collects after: ``learn`` on the episodes collected so far (skipped in cycle
    0, whose ring is empty), then one batched rollout, then the new episodes go into the ring and the
    normalisers. Over a run this is the same sequence as collect-then-learn (collect, learn, collect, learn,
    ...); what it buys is the evaluation: on an evaluation cycle the ``eval_envs`` deterministic episodes of
    the just-updated policy run in the same env batch as the cycle's ``num_envs`` exploring ones, so they
    share its 50 control steps instead of running 50 more after them (at these batches the GPU is bound by
    the steps' latency more than by their width). Evaluation
    episodes never enter the ring, the normalisers or ``env_steps``; ``eval_env_steps`` is the number of
    training interactions the evaluated policy learned from.
    """
    sl = env.goal_slices
    obs_size, goal_size, act_size = env.obs_dim, env.goal_size, env.action_size
    T = int(env.episode_length)
    cfg = config

    def split(obs):
        return obs[..., sl["observation"]], obs[..., sl["achieved_goal"]], obs[..., sl["desired_goal"]]

    def batched(f):
        return env_batched(f, cfg.env_batch)

    def episodes(agent: DDPGState, key: jax.Array, n: int, explore: bool | jax.Array) -> tuple[Episodes, jax.Array]:
        """n episodes (``explore``: one bool, or bool[n] per episode) and bool[T, n]: the goal holds at step t."""
        k_reset, k_steps = jax.random.split(key)
        states = batched(env.reset)(jax.random.split(k_reset, n))
        edge = jnp.zeros(n, jnp.int32)
        mode = explore if isinstance(explore, bool) else jnp.asarray(explore)[:, None]

        def body(s, k):
            o, ag, g = split(s.obs)
            a = act(agent, jnp.concatenate([o, g], -1), edge, k, mode)
            s2 = batched(env.step)(s, a)
            return s2, (o, ag, a, s2.info["is_success"])

        final, (o, ag, a, succ) = jax.lax.scan(body, states, jax.random.split(k_steps, T))
        o_f, ag_f, _ = split(final.obs)
        g0 = split(states.obs)[2]
        eps = Episodes(
            obs=jnp.concatenate([o, o_f[None]]).swapaxes(0, 1),
            ag=jnp.concatenate([ag, ag_f[None]]).swapaxes(0, 1),
            goal=g0,
            act=a.swapaxes(0, 1),
        )
        return eps, succ > 0

    def success_rate(succ: jax.Array) -> jax.Array:
        """The share of episodes (bool[T, n]) that reached the goal at some step, float32."""
        return jnp.mean(jnp.any(succ, axis=0)).astype(jnp.float32)

    def rollout(agent: DDPGState, key: jax.Array, n: int, explore: bool) -> tuple[Episodes, dict]:
        eps, succ = episodes(agent, key, n, explore)
        return eps, {"success": success_rate(succ), "success_final": jnp.mean(succ[-1])}

    def init_carry(key: jax.Array) -> TrainCarry:
        k_agent, k_run = jax.random.split(key)
        agent = init(k_agent, obs_size, goal_size, act_size, 1, cfg)
        buf = init_buffer(1, cfg.buffer_episodes, T, obs_size, goal_size, act_size)
        return TrainCarry(agent, buf, k_run, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def cycle(c: TrainCarry, _):
        key, k_roll, k_learn = jax.random.split(c.key, 3)

        def learned(agent: DDPGState) -> tuple[DDPGState, dict]:
            return learn(agent, c.buffer, k_learn, env.compute_reward)

        def skipped(agent: DDPGState) -> tuple[DDPGState, dict]:  # cycle 0: nothing stored yet
            shapes = jax.eval_shape(learned, agent)[1]
            return agent, jax.tree.map(lambda sd: jnp.full(sd.shape, jnp.nan, sd.dtype), shapes)

        # every seed of make_trainer's seed vmap counts the same cycles: an unbatched predicate keeps a cond
        agent, m = jax.lax.cond(any_over_vmap(c.cycle > 0), learned, skipped, c.agent)
        n, n_eval = cfg.num_envs, cfg.eval_envs

        def explore_only(k: jax.Array) -> tuple[Episodes, jax.Array, jax.Array]:
            eps, succ = episodes(agent, k, n, True)
            return eps, succ, jnp.float32(jnp.nan)

        if n_eval > 0:
            do_eval = (c.cycle + 1) % cfg.eval_every == 0

            def with_eval(k: jax.Array) -> tuple[Episodes, jax.Array, jax.Array]:
                both, succ = episodes(agent, k, n + n_eval, jnp.arange(n + n_eval) < n)
                eps = jax.tree.map(lambda x: x[:n], both)
                return eps, succ[:, :n], success_rate(succ[:, n:])

            eps, succ, eval_success = jax.lax.cond(any_over_vmap(do_eval), with_eval, explore_only, k_roll)
            eval_success = jnp.where(do_eval, eval_success, jnp.nan)
        else:
            eps, succ, eval_success = explore_only(k_roll)
        edge = jnp.zeros(n, jnp.int32)
        buf = add_episodes(c.buffer, eps, edge)
        agent = update_normalizers(agent, eps, edge)
        steps = c.env_steps + n * T
        metrics = {
            "env_steps": steps,
            "eval_env_steps": c.env_steps,
            "train_success": success_rate(succ),
            "eval_success": eval_success,
            "critic_loss": m["critic_loss"][0],
            "actor_loss": m["actor_loss"][0],
            "q_mean": m["q_mean"][0],
        }
        return TrainCarry(agent, buf, key, steps, c.cycle + 1), metrics

    def run(c: TrainCarry, num_cycles: int) -> tuple[TrainCarry, dict]:
        return jax.lax.scan(cycle, c, None, length=num_cycles)

    return init_carry, run, rollout


def make_trainer(env: Any, config: DDPGHERConfig, seeds: int = 0) -> Trainer:
    """Jitted pieces of the single-task driver, for runs in chunks (stop at a success threshold).

    ``seeds`` > 0 vmaps the driver over that many independent runs: ``init(key)`` splits ``key`` into a
    stacked carry and ``run`` advances all of them in one program (metrics get a leading seed axis). At
    the small env batches of a sample-efficient setting the GPU is latency-bound, so S seeds cost about
    as much wall time as one. ``rollout`` stays a one-run function: give it one seed's agent
    (``jax.tree.map(lambda x: x[i], carry.agent)``).
    """
    if not isinstance(seeds, int) or seeds < 0:
        raise ValueError(f"make_trainer: seeds must be an integer >= 0, got {seeds!r}")
    init_carry, run, rollout = _build(env, config)
    if seeds:
        one_init = init_carry
        init_carry = lambda key: jax.vmap(one_init)(jax.random.split(key, seeds))
        one_run = run
        run = lambda carry, num_cycles: jax.vmap(lambda c: one_run(c, num_cycles))(carry)
    return Trainer(
        init=jax.jit(init_carry),
        run=jax.jit(run, static_argnums=1),
        rollout=jax.jit(rollout, static_argnums=(2, 3)),
    )


def train(env: Any, config: DDPGHERConfig, key: jax.Array) -> tuple[DDPGState, dict]:
    """The whole single-task run as one jitted function: ``num_cycles`` cycles of learn / collect / store
    (cycle 0 only collects: see ``_build``).

    Returns the final learner state and per-cycle metrics (``env_steps``, ``train_success``,
    ``eval_success`` (NaN between evaluations) with ``eval_env_steps``, the interactions the evaluated
    policy learned from, and the losses (NaN in cycle 0)).
    """

    init_carry, run, _ = _build(env, config)

    def full(k):
        carry, metrics = run(init_carry(k), config.num_cycles)
        return carry.agent, metrics

    return jax.jit(full)(key)
