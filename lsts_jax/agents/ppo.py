"""PPO over a stack of edge policies: one update trains every edge that has data, and only those.

PureJaxRL-style (GAE, minibatch epochs, clipped objective, global-norm clipping, optax), with two twists:

* every sample is tagged with the edge whose policy acted and a ``learn`` flag (roll-in steps run a learned
  policy but are not training data), and the loss is a sum of per-edge means, so the gradient w.r.t. edge
  e's parameters depends only on edge e's samples;
* the optimizer is vmapped over the edge axis and its result is kept only for edges that had samples in the
  minibatch: an edge without data gets a zero update and its Adam moments/count stay bit-identical.

Advantages are normalised per edge (edges learn at very different reward scales).

``advantage="mc"`` is the reference run's variant instead of GAE: discounted Monte-Carlo returns of the
rollout, normalised per edge, as the value targets, and advantage = normalised return - rollout value.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from lsts_jax.agents.networks import (
    NetworkConfig,
    apply_stack,
    critic_labels,
    fuse_stack,
    init_stack,
    loss_edge_apply,
    make_network,
    resolve_edge_apply,
    where_edges,
)
from lsts_jax.distributed import constrain_envs
from lsts_jax.edge_sums import edge_sum
from lsts_jax.step_outputs import scan_packed
from lsts_jax.validation import require_positive_ints, require_unit_interval

ADVANTAGES = ("gae", "mc")
#: Added to the per-edge std of the Monte-Carlo returns before dividing (``advantage="mc"``).
MC_STD_EPS = 1e-7


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters; defaults follow the paper's table (appendix E) where it gives one."""

    num_envs: int = 32  # parallel envs per seed
    num_steps: int = 32  # steps per env per rollout (one PPO iteration)
    gamma: float = 0.99  # discount factor
    gae_lambda: float = 0.95  # GAE lambda
    # gae, or mc: normalised Monte-Carlo returns (no bootstrap, also at the rollout's end) as in the reference run
    advantage: str = "gae"
    lr: float = 1e-3  # Adam learning rate (of the actor's parameters where critic_lr is set)
    critic_lr: float | None = None  # Adam learning rate of the critic's parameters (network.arch=reference); None = lr
    clip_eps: float = 0.2  # PPO's clipping range
    ent_coef: float = 0.001  # entropy bonus coefficient
    vf_coef: float = 0.5  # value loss coefficient
    max_grad_norm: float | None = 0.5  # global gradient norm clip; None = off
    vf_clip: bool = True  # clip the value loss around the rollout's values (PPO2); off: plain squared error
    adam_eps: float = 1e-5  # PureJaxRL's; Adam's step is ~lr per coordinate for gradients much larger than this
    update_epochs: int = 4  # epochs over each rollout
    num_minibatches: int = 4  # minibatches per epoch
    norm_adv: bool = True  # normalise advantages per minibatch
    adv_std_floor: float = 0.01  # smallest advantage std used in that normalisation
    # Per-edge KL early stop (SB3's target_kl): an edge whose approximate KL to the rollout policy exceeds
    # 1.5 x target_kl before a minibatch step takes no more steps in this update; None = off.
    target_kl: float | None = None
    # Per-edge update rollback: an edge whose policy moved by more than this KL (old || new, averaged over
    # its own samples, measured after the whole update) keeps its parameters and Adam state from before the update,
    # as if the update had not happened; None = off. On by default: it costs LSTS nothing
    # (10 of 10 Door-Key seeds identical) and turns DiRL's dead ends from 8 of 10 seeds into 1 of 10
    # (bench/RESULTS.md, Findings).
    rollback_kl: float | None = 0.3
    # Adam's moments as one flat vector per edge (``optax.flatten``) instead of one array per parameter leaf,
    # and (with one learning rate) the update's epochs on one flat parameter vector per edge: the same update
    # up to float rounding, with fewer small kernels per iteration, but no faster on an H200 side by side
    # (bench/RESULTS.md, PPO training throughput). Off: the per-leaf moments of PureJaxRL.
    flat_adam: bool = False
    network: NetworkConfig = field(default_factory=NetworkConfig)

    def __post_init__(self) -> None:
        require_positive_ints(self, ("num_envs", "num_steps", "update_epochs", "num_minibatches"), "ppo.")
        require_unit_interval(self, ("gamma", "gae_lambda"), "ppo.")
        for name in ("lr", "clip_eps", "adam_eps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ppo.{name} must be > 0, got {getattr(self, name)}")
        if self.advantage not in ADVANTAGES:
            raise ValueError(f"ppo.advantage must be one of {ADVANTAGES}, got {self.advantage!r}")
        if self.critic_lr is not None and self.network.arch != "reference":
            raise ValueError(f"ppo.critic_lr needs network.arch=reference (separate named actor and critic), "
                             f"got {self.network.arch!r}; set it to none")
        for name in ("target_kl", "rollback_kl", "max_grad_norm", "critic_lr"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise ValueError(f"ppo.{name} must be > 0 or None (off), got {getattr(self, name)}")
        for name in ("ent_coef", "vf_coef"):
            if getattr(self, name) < 0:
                raise ValueError(f"ppo.{name} must be >= 0, got {getattr(self, name)}")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ValueError(
                f"ppo.num_minibatches ({self.num_minibatches}) must divide num_envs * num_steps "
                f"({self.num_envs * self.num_steps})"
            )


@struct.dataclass
class Transition:
    """One env step of the batch, tagged with the acting edge. Leading axes [T, B] in a rollout."""

    obs: jax.Array
    edge: jax.Array  # int32: whose policy acted
    learn: jax.Array  # bool: training data for `edge` (False for roll-in steps)
    action: jax.Array
    logp: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array  # the edge's segment ended at this step (success, failure or time-out)
    # log-probabilities of every action under the acting policy [..., A] (``PPO.act_log_probs``), kept for the
    # update's rollback check so that it needs no forward pass with the old parameters; None: recomputed
    log_probs: jax.Array | None = None


@struct.dataclass
class PPOState:
    """Edge-stacked PPO state: parameters and optimiser state with a leading edge axis E."""
    params: Any  # leading edge axis E
    opt_state: Any  # leading edge axis E
    updates: jax.Array  # int32: number of minibatch steps taken (any edge)


def _discarded(discard: jax.Array | None, metrics: dict[str, jax.Array]) -> jax.Array | None:
    """Whether an update is dropped (``PPO.update``'s ``discard``): asked to, or its loss is NaN."""
    return None if discard is None else discard | jnp.isnan(metrics["loss"])


def _unless(drop: jax.Array | None, old: PPOState, new: PPOState) -> PPOState:
    """``old`` where ``drop`` (bool scalar) holds, else ``new``; ``new`` itself when there is nothing to drop."""
    return new if drop is None else jax.tree.map(lambda o, n: jnp.where(drop, o, n), old, new)


def gae(
    reward: jax.Array, value: jax.Array, done: jax.Array, last_value: jax.Array, gamma: float, lam: float
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over the time axis of [T, B] arrays; returns (adv, returns).

    ``done[t]`` means the segment ended at step t: no bootstrapping from t+1 (which belongs to another
    segment, possibly another edge's policy).
    """

    def back(carry, xs):
        next_adv, next_value = carry
        r, v, d = xs
        nonterminal = 1.0 - d.astype(jnp.float32)
        delta = r + gamma * next_value * nonterminal - v
        adv = delta + gamma * lam * nonterminal * next_adv
        return (adv, v), adv

    _, adv = jax.lax.scan(back, (jnp.zeros_like(last_value), last_value), (reward, value, done), reverse=True)
    return adv, adv + value


def mc_returns(reward: jax.Array, done: jax.Array, gamma: float) -> jax.Array:
    """Discounted Monte-Carlo returns over the time axis of [T, B] arrays: G_t = r_t + gamma G_{t+1}, restarted
    at 0 after every ``done``. A segment still running at the rollout's end is not bootstrapped: its returns
    count only the rewards inside the rollout, as if it had ended there: a return computed from the stored
    rollout alone, which is what Monte-Carlo returns without a value bootstrap (the reference run's) give."""

    def back(next_ret, xs):
        r, d = xs
        ret = r + gamma * next_ret * (1.0 - d.astype(jnp.float32))
        return ret, ret

    _, ret = jax.lax.scan(back, jnp.zeros_like(reward[0]), (reward, done), reverse=True)
    return ret


def normalise_per_edge(x: jax.Array, edge: jax.Array, weight: jax.Array, num_edges: int,
                       eps: float = MC_STD_EPS) -> jax.Array:
    """(x - mean) / (std + eps) with each edge's mean and (population) std over its weighted samples; same
    shape as ``x`` (any shape; ``edge`` and ``weight`` alike). Samples of weight 0 are transformed by their
    edge's statistics but do not enter them."""
    flat_x, flat_e, flat_w = x.reshape(-1), edge.reshape(-1), weight.reshape(-1)
    mean, _ = _edge_mean(flat_x, flat_e, flat_w, num_edges)
    var, _ = _edge_mean(jnp.square(flat_x - mean[flat_e]), flat_e, flat_w, num_edges)
    return ((flat_x - mean[flat_e]) / (jnp.sqrt(var[flat_e]) + eps)).reshape(x.shape)


def _edge_mean(x: jax.Array, edge: jax.Array, weight: jax.Array, num_edges: int) -> tuple[jax.Array, jax.Array]:
    """Per-edge weighted means of x (0 where an edge has no weight) and per-edge weights."""
    w = weight.astype(jnp.float32)
    total = edge_sum(x * w, edge, num_edges)
    count = edge_sum(w, edge, num_edges)
    return total / jnp.maximum(count, 1.0), count


#: ``update_means``' names and the loss metrics they average
_MEANS = {"policy_loss": "pg_loss", "value_loss": "vf_loss", "entropy": "entropy", "approx_kl": "approx_kl",
          "clip_fraction": "clip_fraction"}


def update_means(metrics: dict[str, jax.Array], any_learn: jax.Array) -> dict[str, jax.Array]:
    """Per edge, the sample-weighted mean over an update's epochs and minibatches ([epochs, minibatches, E]
    each) of ``chunk_metrics.PPO_METRICS``, and ``trained`` (bool[E]: the edge had learning samples)."""
    w = metrics["samples"]
    total = jnp.sum(w, (0, 1))
    out = {name: jnp.sum(metrics[key] * w, (0, 1)) / jnp.maximum(total, 1.0) for name, key in _MEANS.items()}
    out["trained"] = (total > 0) & any_learn
    return out


def _flatten(params: Any) -> jax.Array:
    """One edge's parameters as one vector, in ``optax.flatten``'s order (the leaves', each raveled).

    Why not ``jax.flatten_util.ravel_pytree``: its unravel compiles to more ops per minibatch step (95 against
    90 on XLA:CPU at 128 envs x 10 seeds, ``bench.profile_train.executed_ops``)."""
    return jnp.concatenate([jnp.reshape(x, -1) for x in jax.tree.leaves(params)])


def _unflatten(like: Any, flat: jax.Array) -> Any:
    """``_flatten``'s inverse for a tree shaped like ``like``."""
    leaves, treedef = jax.tree.flatten(like)
    out, start = [], 0
    for x in leaves:
        out.append(jnp.reshape(flat[start:start + x.size], x.shape))
        start += x.size
    return jax.tree.unflatten(treedef, out)


class PPO:
    """The learner: ``init``, ``act`` and ``update`` over a stack of E edge policies."""

    def __init__(self, config: PPOConfig, num_actions: int, num_edges: int):
        self.config = config
        self.num_actions = num_actions
        self.num_edges = num_edges
        self.network: nn.Module = make_network(config.network, num_actions)
        #: the mode the rollout's forward passes run (``network.edge_apply`` with "auto" resolved for the
        #: default backend, read when the learner is built, before tracing)
        self.edge_apply = resolve_edge_apply(config.network.edge_apply, config.network.arch, num_edges)
        flat = optax.flatten if config.flat_adam else (lambda tx: tx)
        inner = optax.adam(config.lr, eps=config.adam_eps)
        adam = flat(inner)
        if config.critic_lr is not None:  # the reference run's two learning rates (actor, critic)
            critic = flat(optax.adam(config.critic_lr, eps=config.adam_eps))
            adam = optax.multi_transform({"actor": adam, "critic": critic}, critic_labels)
        clip = [] if config.max_grad_norm is None else [optax.clip_by_global_norm(config.max_grad_norm)]
        self.tx = optax.chain(*clip, adam)
        #: with ``flat_adam`` (one learning rate): ``tx`` on one flat parameter vector per edge, whose state
        #: is ``tx``'s own (``optax.flatten`` keeps its inner state on the flat vector). ``_update`` then runs
        #: its minibatch steps on flat parameters, so a step's update, its Adam moments and its edge
        #: selections are one array each instead of one per parameter leaf.
        self.flat_tx = optax.chain(*clip, inner) if config.flat_adam and config.critic_lr is None else None

    def init(self, key: jax.Array, obs_example: jax.Array) -> PPOState:
        """Initial parameters for all E edges (independent draws) and their optimiser states."""
        params = init_stack(self.network, key, self.num_edges, obs_example)
        opt_state = jax.vmap(self.tx.init)(params)
        return PPOState(params=params, opt_state=opt_state, updates=jnp.zeros((), jnp.int32))

    def rollout_params(self, params: Any) -> Any:
        """``params`` as a rollout's steps apply them (``apply``, ``act``): laid out once before the rollout's
        loop where the mode has a layout of its own (``networks.fuse_stack``), else unchanged."""
        return fuse_stack(self.network, params, self.edge_apply)

    def apply(self, params: Any, obs: jax.Array, edge: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(logits [B, A], value [B]) for a batch whose samples use their own edge's policy (``params``: the
        stack, or ``rollout_params`` of it)."""
        return apply_stack(self.network, params, obs, edge, self.edge_apply)

    def act(
        self, params: Any, obs: jax.Array, edge: jax.Array, key: jax.Array, greedy: bool | jax.Array = False
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Sample (action, log-prob, value) for each env of the batch.

        ``greedy`` may be a traced bool, so that one compiled evaluation serves both policy modes.
        """
        return self.act_log_probs(params, obs, edge, key, greedy)[:3]

    def act_log_probs(
        self, params: Any, obs: jax.Array, edge: jax.Array, key: jax.Array, greedy: bool | jax.Array = False
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """``act``'s (action, log-prob, value) and the log-probabilities of all actions [B, A] (a rollout
        stores them in ``Transition.log_probs`` for the update's rollback check)."""
        logits, value = self.apply(params, obs, edge)
        if isinstance(greedy, bool):
            action = jnp.argmax(logits, -1) if greedy else jax.random.categorical(key, logits)
        else:
            action = jnp.where(greedy, jnp.argmax(logits, -1), jax.random.categorical(key, logits))
        log_probs = jax.nn.log_softmax(logits)
        logp = jnp.take_along_axis(log_probs, action[:, None], -1)[:, 0]
        return action.astype(jnp.int32), logp, value, log_probs

    def loss(self, params: Any, mb: Transition, adv: jax.Array, ret: jax.Array) -> tuple[jax.Array, Any]:
        """Sum over edges of each edge's mean clipped-PPO loss on its own samples.

        ``params`` may be any stack of edge policies (all E, or the focus sub-stack of ``update``); the
        edge count is read from it.
        """
        cfg, E = self.config, jax.tree.leaves(params)[0].shape[0]
        logits, value = apply_stack(self.network, params, mb.obs, mb.edge, loss_edge_apply(self.edge_apply))
        logp_all = jax.nn.log_softmax(logits)
        logp = jnp.take_along_axis(logp_all, mb.action[:, None], -1)[:, 0]
        w = mb.learn
        if cfg.norm_adv:
            mean, count = _edge_mean(adv, mb.edge, w, E)
            var, _ = _edge_mean(jnp.square(adv - mean[mb.edge]), mb.edge, w, E)
            # The std floor matters: an edge that has not succeeded yet has advantages that are pure
            # value-function noise; scaling that noise to unit variance drives the policy into a random
            # deterministic corner (entropy collapse) before the first success is ever seen.
            adv = (adv - mean[mb.edge]) / jnp.maximum(jnp.sqrt(var[mb.edge]), cfg.adv_std_floor)
        ratio = jnp.exp(logp - mb.logp)
        pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - cfg.clip_eps, 1 + cfg.clip_eps) * adv)
        vf = 0.5 * jnp.square(value - ret)
        if cfg.vf_clip:
            v_clip = mb.value + jnp.clip(value - mb.value, -cfg.clip_eps, cfg.clip_eps)
            vf = jnp.maximum(vf, 0.5 * jnp.square(v_clip - ret))
        entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, -1)
        per_sample = pg + cfg.vf_coef * vf - cfg.ent_coef * entropy
        per_edge, count = _edge_mean(per_sample, mb.edge, w, E)
        log_ratio = logp - mb.logp
        metrics = {
            "pg_loss": _edge_mean(pg, mb.edge, w, E)[0],
            "vf_loss": _edge_mean(vf, mb.edge, w, E)[0],
            "entropy": _edge_mean(entropy, mb.edge, w, E)[0],
            # KL(rollout policy || current) per edge, the low-variance estimator (ratio - 1) - log ratio,
            # measured before this minibatch's step
            "approx_kl": jax.lax.stop_gradient(_edge_mean(jnp.expm1(log_ratio) - log_ratio, mb.edge, w, E)[0]),
            # share of samples whose ratio left the clipping range (their policy gradient is cut)
            "clip_fraction": _edge_mean((jnp.abs(ratio - 1.0) > cfg.clip_eps).astype(jnp.float32), mb.edge, w, E)[0],
            "samples": count,
        }
        return jnp.sum(per_edge), metrics

    def _minibatch_step(self, carry: tuple[PPOState, jax.Array], mb: tuple[Transition, jax.Array, jax.Array],
                        tree_of: Any = None):
        """One minibatch step for every edge with data that has not hit its KL stop (``carry[1]``, bool[E]).

        ``tree_of``: the parameters are flat [E, P] vectors (``flat_tx``) and this gives their tree."""
        state, stopped = carry
        traj, adv, ret = mb
        if tree_of is None:
            loss_fn, tx = self.loss, self.tx
        else:
            loss_fn, tx = (lambda flat, *a: self.loss(tree_of(flat), *a)), self.flat_tx
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, traj, adv, ret)
        # Adam and the norm clip read no parameters (a flat Adam would otherwise ravel them every step)
        updates, new_opt = jax.vmap(tx.update)(grads, state.opt_state)
        new_params = optax.apply_updates(state.params, updates)
        if self.config.target_kl is not None:
            stopped = stopped | (metrics["approx_kl"] > 1.5 * self.config.target_kl)
        metrics["kl_stopped"] = stopped
        has_data = (metrics["samples"] > 0) & ~stopped  # [E]
        state = PPOState(
            params=where_edges(has_data, new_params, state.params),
            opt_state=where_edges(has_data, new_opt, state.opt_state),
            updates=state.updates + 1,
        )
        return (state, stopped), (loss, metrics)

    def update(
        self,
        state: PPOState,
        traj: Transition,
        last_value: jax.Array,
        key: jax.Array,
        focus: jax.Array | None = None,
        discard: jax.Array | None = None,
    ) -> tuple[PPOState, dict[str, jax.Array]]:
        """Epochs of shuffled minibatch steps on a [T, B] rollout; returns the new state and metrics.

        ``focus`` (int32[K] of distinct edge indices, optional) restricts the update to those edges: their
        parameters and Adam states are gathered into a K-stack, trained on their own samples, and scattered
        back; samples of other edges are not used. With K = 1 this costs one network's update, like a
        single-task PPO's (a one-edge stack is applied directly). LSTS uses it with the teacher's current edge:
        the only edge a teacher step trains in Algorithm 1.

        ``discard`` (bool scalar, optional): where it holds, or where this update's loss is NaN, the update is
        dropped and ``state`` comes back unchanged (a run whose loss went NaN earlier, a seed that stopped
        inside a vmapped loop). Under ``focus`` the choice is made on the K-stack before it is scattered
        back: a choice between the whole old and new stacks would keep the old stack alive past the
        scatter, and XLA then copies every parameter and Adam moment of every edge in every iteration.
        """
        if focus is None:
            new, metrics = self._update(state, traj, last_value, key)
            return _unless(_discarded(discard, metrics), state, new), metrics
        focus = focus.astype(jnp.int32)
        hit = traj.edge[..., None] == focus  # [T, B, K]
        sub_traj = traj.replace(edge=jnp.argmax(hit, -1).astype(jnp.int32), learn=traj.learn & jnp.any(hit, -1))
        take = partial(jax.tree.map, lambda x: x[focus])
        old = PPOState(params=take(state.params), opt_state=take(state.opt_state), updates=state.updates)
        sub, metrics = self._update(old, sub_traj, last_value, key)
        sub = _unless(_discarded(discard, metrics), old, sub)

        def put(full, part):
            return full.at[focus].set(part)

        new = PPOState(
            params=jax.tree.map(put, state.params, sub.params),
            opt_state=jax.tree.map(put, state.opt_state, sub.opt_state),
            updates=sub.updates,
        )
        # Per-edge metrics back on the full edge axis (zeros for edges outside the focus).
        out = {
            k: (jnp.zeros((self.num_edges,), v.dtype).at[focus].set(v) if v.ndim == 1 else v)
            for k, v in metrics.items()
        }
        return new, out

    def _update(
        self, state: PPOState, traj: Transition, last_value: jax.Array, key: jax.Array
    ) -> tuple[PPOState, dict[str, jax.Array]]:
        cfg = self.config
        num_edges = jax.tree.leaves(state.params)[0].shape[0]  # the stack's (the focus sub-stack's) edges
        if cfg.advantage == "mc":
            ret = normalise_per_edge(mc_returns(traj.reward, traj.done, cfg.gamma), traj.edge, traj.learn,
                                     num_edges)
            adv = ret - traj.value
        else:
            adv, ret = gae(traj.reward, traj.value, traj.done, last_value, cfg.gamma, cfg.gae_lambda)
        old_log_probs = None if traj.log_probs is None else traj.log_probs.reshape((-1,) + traj.log_probs.shape[2:])
        # the minibatches leave the stored log-probabilities out (only the rollback check reads them)
        flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), (traj.replace(log_probs=None), adv, ret))
        n = adv.size
        any_learn = jnp.any(traj.learn)
        tree_of, start = None, state  # ``start``: the state the epochs carry (flat parameters with flat_tx)
        if self.flat_tx is not None:  # the epochs run on one flat vector per edge
            tree_of = jax.vmap(partial(_unflatten, jax.tree.map(lambda x: x[0], state.params)))
            start = state.replace(params=jax.vmap(_flatten)(state.params))
        as_tree = tree_of or (lambda params: params)
        step = partial(self._minibatch_step, tree_of=tree_of)

        def epoch(carry, k):
            perm = jax.random.permutation(k, n)
            mbs = jax.tree.map(
                lambda x: x[perm].reshape((cfg.num_minibatches, n // cfg.num_minibatches) + x.shape[1:]), flat
            )
            # The global shuffle gathers from the whole rollout; each minibatch is then split over the
            # mesh's env axis (if any), so gradients are per-device partial sums that GSPMD all-reduces.
            mbs = constrain_envs(mbs, 1)
            # the per-edge metrics [E] of each minibatch stacked as one array per dtype (step_outputs)
            return scan_packed(step, carry, mbs, (num_edges,))

        stopped = jnp.zeros((num_edges,), bool)
        (new_state, _), (loss, metrics) = scan_packed(
            epoch, (start, stopped), jax.random.split(key, cfg.update_epochs), (cfg.num_minibatches, num_edges)
        )
        # A rollout with no training data at all (pure roll-ins) leaves the learner untouched.
        new_state = _unless(~any_learn, start, new_state)
        out = {k: v[-1, -1] for k, v in metrics.items()}
        out["loss"] = loss[-1, -1]
        out |= update_means(metrics, any_learn)
        if cfg.rollback_kl is not None:  # one more forward pass over the batch (two without stored log-probs)
            out["update_kl"] = self._update_kl(state.params, as_tree(new_state.params), constrain_envs(flat[0], 0),
                                               old_log_probs)
            back = out["rolled_back"] = out["update_kl"] > cfg.rollback_kl
            new_state = PPOState(
                params=where_edges(back, start.params, new_state.params),
                opt_state=where_edges(back, start.opt_state, new_state.opt_state),
                updates=new_state.updates,
            )
        return new_state.replace(params=as_tree(new_state.params)), out

    def _update_kl(self, old_params: Any, new_params: Any, flat: Transition,
                   old_log_probs: jax.Array | None = None) -> jax.Array:
        """KL(old || new) [E] of each edge's policy, averaged over the edge's own samples, exact over the actions.

        Exact rather than the sampled estimator (ratio - 1) - log ratio: for a near-deterministic old policy
        the sampled actions are (almost) always the same one, and that estimator then reads a fraction of
        the true KL (0.19 instead of 0.69 when the action's probability drops from 1 to 0.5).
        ``old_log_probs`` ([N, A], the rollout's, whose policy is ``old_params``) saves the old forward pass.
        """
        E = jax.tree.leaves(new_params)[0].shape[0]
        kl = jax.lax.stop_gradient(self.action_kl(old_params, new_params, flat.obs, flat.edge, old_log_probs))
        return _edge_mean(kl, flat.edge, flat.learn, E)[0]

    def action_kl(self, old_params: Any, new_params: Any, obs: jax.Array, edge: jax.Array,
                  old_log_probs: jax.Array | None = None) -> jax.Array:
        """KL(old || new) [N] of the action distributions at each of N observations, each under its own edge's
        policy, exact over the discrete actions (the rollback's measure; bench/_dirl's per-sample zooms).
        ``old_log_probs`` [N, A]: the old policy's log-probabilities where already known (no forward pass)."""
        lp_old = jax.nn.log_softmax(self.apply(old_params, obs, edge)[0]) if old_log_probs is None else old_log_probs
        lp_new = jax.nn.log_softmax(self.apply(new_params, obs, edge)[0])
        return jnp.sum(jnp.exp(lp_old) * (lp_old - lp_new), -1)
