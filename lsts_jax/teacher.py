"""The LSTS teacher (Algorithm 1 of the appendix) as pure, jittable, vmappable functions of a TeacherState.

A task is an edge of the spec DAG. Status per edge: INACTIVE -> ACTIVE (out-edge of a reached node, Q = 0)
-> LEARNED (converged, Q = -inf) or DISCARDED (only served to reach a node that is now reached by a learned
edge, Q = -inf). ``sample`` is epsilon-greedy over the active edges; ``update`` moves Q towards the learning
progress (default, reference run) or the return (preprint text); ``record`` appends episode outcomes to a
per-edge ring buffer that ``converged`` reads. Graph logic lives in ``SpecArrays`` (computed once with
networkx); here we only index it, so every function has static shapes and works under ``jit`` and ``vmap``.
"""

from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp

from lsts_jax.spec import SpecArrays
from lsts_jax.validation import require_bools

__all__ = [
    "ACTIVE",
    "DISCARDED",
    "INACTIVE",
    "LEARNED",
    "SIGNALS",
    "TeacherConfig",
    "TeacherState",
    "converged",
    "init",
    "learned_path",
    "on_learned",
    "path_to",
    "record",
    "rollin_route",
    "sample",
    "success_rate",
    "update",
    "window_means",
]

INACTIVE, ACTIVE, LEARNED, DISCARDED = 0, 1, 2, 3
#: each edge status's name (summary.json's ``edge_tests``, plot legends)
STATUS_NAMES = {INACTIVE: "inactive", ACTIVE: "active", LEARNED: "learned", DISCARDED: "discarded"}
SIGNALS = ("progress", "return")


@dataclasses.dataclass(frozen=True)
class TeacherConfig:
    """Teacher hyper-parameters; defaults = the authors' reference run.

    Convergence: more than ``min_episodes`` (default ``window``) outcomes recorded and the mean of the last
    ``window`` strictly above ``threshold``; with ``plateau`` also ``mean(last window) - mean(window before)
    <= plateau_tol`` (needs 2 * window outcomes; the ring buffer then holds 2 * window).
    """

    eps: float = 0.5  # epsilon of the teacher's epsilon-greedy edge choice
    alpha: float = 0.1  # step size of the teacher's Q update
    signal: str = "progress"  # what the teacher's Q tracks: learning progress or success
    episodes_per_step: int = 200  # edge episodes per teacher step (fewer if the edge converges)
    window: int = 100  # outcomes in the convergence window
    threshold: float = 0.93  # an edge converges when its windowed success is above this
    min_episodes: int | None = None  # outcomes needed before the test can pass (None: window)
    plateau: bool = False  # also require the windowed success to have stopped rising
    plateau_tol: float = 0.01  # largest rise between two windows that counts as a plateau

    def __post_init__(self):
        def num(name: str) -> float:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"TeacherConfig.{name} must be a number, got {v!r}")
            return float(v)

        def integer(name: str, lo: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"TeacherConfig.{name} must be an int >= {lo}, got {v!r}")

        if not 0.0 <= num("eps") <= 1.0:
            raise ValueError(f"TeacherConfig.eps must be in [0, 1], got {self.eps!r}")
        if not 0.0 < num("alpha") <= 1.0:
            raise ValueError(f"TeacherConfig.alpha must be in (0, 1], got {self.alpha!r}")
        if self.signal not in SIGNALS:
            raise ValueError(f"TeacherConfig.signal must be one of {', '.join(SIGNALS)}, got {self.signal!r}")
        integer("episodes_per_step", 1)
        integer("window", 1)
        if not 0.0 <= num("threshold") <= 1.0:
            raise ValueError(f"TeacherConfig.threshold must be in [0, 1], got {self.threshold!r}")
        if self.min_episodes is not None:
            integer("min_episodes", 0)
        require_bools(self, ("plateau",), prefix="TeacherConfig.")
        if num("plateau_tol") < 0.0:
            raise ValueError(f"TeacherConfig.plateau_tol must be >= 0, got {self.plateau_tol!r}")

    @property
    def history(self) -> int:
        """Length H of each edge's outcome ring buffer."""
        return 2 * self.window if self.plateau else self.window

    @property
    def min_count(self) -> int:
        """Convergence needs strictly more than this many recorded outcomes."""
        return self.window if self.min_episodes is None else self.min_episodes


@flax.struct.dataclass
class TeacherState:
    """The teacher's state: per-edge status, Q-values, outcome ring buffers, learned path (a pytree)."""
    status: jax.Array  # i32[E]  INACTIVE / ACTIVE / LEARNED / DISCARDED
    q: jax.Array  # f32[E]  teacher Q-values (-inf = not sampleable)
    hist: jax.Array  # f32[E, H]  ring buffer of episode outcomes (1 success, 0 failure)
    hist_count: jax.Array  # i32[E]  outcomes recorded ever (next write slot = count % H)
    prev_score: jax.Array  # f32[E]  score of the edge's previous teacher step
    has_prev: jax.Array  # bool[E]
    incoming: jax.Array  # i32[N]  learned edge into each node, -1 if none
    reached: jax.Array  # bool[N]  node reached from q0 by learned edges (q0: True)
    done: jax.Array  # bool  an accepting node was reached by a learned edge
    final_node: jax.Array  # i32  that accepting node, -1 until then
    num_updates: jax.Array  # i32  calls of ``update``


def init(arrays: SpecArrays, config: TeacherConfig) -> TeacherState:
    """Out-edges of q0 active with Q = 0, every other edge inactive with Q = -inf."""
    n_nodes, n_edges = arrays.out_edges.shape
    active = arrays.out_edges[0]
    return TeacherState(
        status=jnp.where(active, ACTIVE, INACTIVE).astype(jnp.int32),
        q=jnp.where(active, 0.0, -jnp.inf).astype(jnp.float32),
        hist=jnp.zeros((n_edges, config.history), jnp.float32),
        hist_count=jnp.zeros(n_edges, jnp.int32),
        prev_score=jnp.zeros(n_edges, jnp.float32),
        has_prev=jnp.zeros(n_edges, bool),
        incoming=jnp.full(n_nodes, -1, jnp.int32),
        reached=jnp.zeros(n_nodes, bool).at[0].set(True),
        done=jnp.array(False),
        final_node=jnp.array(-1, jnp.int32),
        num_updates=jnp.array(0, jnp.int32),
    )


def sample(
    state: TeacherState, key: jax.Array, config: TeacherConfig, candidates: jax.Array | None = None
) -> jax.Array:
    """i32: epsilon-greedy edge among ``candidates`` (bool[E]; default: the active edges), -1 if none.

    With prob. eps uniform among candidates, else argmax Q among them with ties broken uniformly. If every
    candidate has Q = -inf (LSTS^ct continuation into not-yet-active edges) all of them tie -> uniform.
    """
    cand = state.status == ACTIVE if candidates is None else jnp.asarray(candidates, bool)
    k_explore, k_pick = jax.random.split(key)
    noise = jax.random.gumbel(k_pick, cand.shape)  # finite: argmax over a masked set is uniform in it
    best = jnp.max(jnp.where(cand, state.q, -jnp.inf))
    ties = cand & (state.q == best)  # -inf == -inf, so all -inf candidates tie
    explore = jax.random.uniform(k_explore) < config.eps
    pool = jnp.where(explore | ~jnp.any(ties), cand, ties)
    pick = jnp.argmax(jnp.where(pool, noise, -jnp.inf)).astype(jnp.int32)
    return jnp.where(jnp.any(cand), pick, -1).astype(jnp.int32)


def update(
    state: TeacherState,
    edge: jax.Array,
    score: jax.Array,
    config: TeacherConfig,
    apply: jax.Array | bool = True,
) -> TeacherState:
    """Q[e] <- alpha r + (1 - alpha) Q[e] with r = score - previous score (progress) or r = score (return).

    The first teacher step of an edge has previous score 0. ``apply=False`` (the step in which e converged)
    keeps Q but still stores the score. Q of a non-active edge never changes; ``edge = -1`` is a no-op.
    """
    edge = jnp.asarray(edge, jnp.int32)
    valid = edge >= 0
    e = jnp.maximum(edge, 0)
    score = jnp.asarray(score, jnp.float32)
    prev = jnp.where(state.has_prev[e], state.prev_score[e], 0.0)
    r = score - prev if config.signal == "progress" else score
    q_new = config.alpha * r + (1.0 - config.alpha) * state.q[e]
    change = valid & jnp.asarray(apply, bool) & (state.status[e] == ACTIVE)
    return state.replace(
        q=state.q.at[e].set(jnp.where(change, q_new, state.q[e])),
        prev_score=state.prev_score.at[e].set(jnp.where(valid, score, state.prev_score[e])),
        has_prev=state.has_prev.at[e].set(state.has_prev[e] | valid),
        num_updates=state.num_updates + valid.astype(jnp.int32),
    )


def record(state: TeacherState, edges: jax.Array, outcomes: jax.Array, valid: jax.Array) -> TeacherState:
    """Append episode outcomes (in index order) to each edge's ring buffer; invalid entries are skipped.

    Vectorised: the rank of an entry among those of its edge is a one-hot cumsum; if one call brings more
    than H outcomes for an edge only the last H are written (so no two writes hit the same slot).
    """
    n_edges, hist_len = state.hist.shape
    edges = jnp.asarray(edges, jnp.int32)
    valid = jnp.asarray(valid, bool) & (edges >= 0) & (edges < n_edges)
    onehot = (edges[:, None] == jnp.arange(n_edges)[None, :]) & valid[:, None]  # [B, E]
    counts = onehot.sum(0).astype(jnp.int32)  # [E]
    safe = jnp.clip(edges, 0, n_edges - 1)
    rank = jnp.take_along_axis(jnp.cumsum(onehot, 0), safe[:, None], 1)[:, 0] - 1  # [B]
    keep = valid & (rank >= counts[safe] - hist_len)
    slot = (state.hist_count[safe] + rank) % hist_len
    row = jnp.where(keep, safe, n_edges)  # out of bounds -> dropped
    hist = state.hist.at[row, slot].set(jnp.asarray(outcomes, jnp.float32), mode="drop")
    return state.replace(hist=hist, hist_count=state.hist_count + counts)


def _window_mean(state: TeacherState, config: TeacherConfig, skip: int) -> jax.Array:
    """f32[E]: mean of ``window`` outcomes ending ``skip`` outcomes before the newest (0 where none)."""
    hist_len = state.hist.shape[1]
    back = skip + jnp.arange(config.window)  # 0 = newest
    idx = (state.hist_count[:, None] - 1 - back[None, :]) % hist_len
    vals = jnp.take_along_axis(state.hist, idx, 1)
    mask = back[None, :] < state.hist_count[:, None]
    n = mask.sum(1)
    return jnp.where(n > 0, (vals * mask).sum(1) / jnp.maximum(n, 1), 0.0)


def success_rate(state: TeacherState, config: TeacherConfig) -> jax.Array:
    """f32[E]: mean of the last ``window`` recorded outcomes of each edge (0 where none)."""
    return _window_mean(state, config, 0)


def window_means(state: TeacherState, config: TeacherConfig) -> tuple[jax.Array, jax.Array]:
    """(last window, window before it), each f32[E]; the second needs ``plateau=True`` (H = 2 window)."""
    if not config.plateau:
        raise ValueError("window_means needs TeacherConfig.plateau=True (the buffer holds one window)")
    return _window_mean(state, config, 0), _window_mean(state, config, config.window)


def converged(state: TeacherState, edge: jax.Array, config: TeacherConfig) -> jax.Array:
    """bool: more than min_count outcomes, last-window success > threshold (and plateaued if enabled)."""
    edge = jnp.asarray(edge, jnp.int32)
    e = jnp.maximum(edge, 0)
    count = state.hist_count[e]
    ok = (edge >= 0) & (count > config.min_count) & (success_rate(state, config)[e] > config.threshold)
    if config.plateau:
        recent, before = window_means(state, config)
        ok = ok & (count >= 2 * config.window) & (recent[e] - before[e] <= config.plateau_tol)
    return ok


def on_learned(
    state: TeacherState, edge: jax.Array, arrays: SpecArrays, config: TeacherConfig
) -> TeacherState:
    """Edge e = (q, p) converged: learn it, discard what only served to reach p, activate p's out-edges.

    Discarded = ``discard_on_learn[p]`` minus learned edges; Next_Tasks = out-edges of p still INACTIVE
    (Q = 0). If p is accepting, ``done`` and ``final_node = p``. ``edge = -1`` is a no-op.
    """
    del config  # kept in the signature for symmetry; the rules have no parameters
    edge = jnp.asarray(edge, jnp.int32)
    valid = edge >= 0
    e = jnp.maximum(edge, 0)
    dst = arrays.edge_dst[e]
    status = state.status.at[e].set(LEARNED)
    q = state.q.at[e].set(-jnp.inf)
    disc = arrays.discard_on_learn[dst] & (status != LEARNED)
    status = jnp.where(disc, DISCARDED, status)
    q = jnp.where(disc, -jnp.inf, q)
    nxt = arrays.out_edges[dst] & (status == INACTIVE)
    status = jnp.where(nxt, ACTIVE, status).astype(jnp.int32)
    q = jnp.where(nxt, 0.0, q)
    acc = arrays.accepting[dst]
    new = state.replace(
        status=status,
        q=q,
        incoming=state.incoming.at[dst].set(e),
        reached=state.reached.at[dst].set(True),
        done=state.done | acc,
        final_node=jnp.where(acc, dst, state.final_node).astype(jnp.int32),
    )
    return jax.tree.map(lambda a, b: jnp.where(valid, a, b), new, state)


def path_to(state: TeacherState, arrays: SpecArrays, node: jax.Array) -> jax.Array:
    """i32[N-1]: learned edge ids q0 -> ``node`` (following ``incoming``), padded with -1 at the end.

    All -1 when ``node`` is -1, q0, or not reached by learned edges.
    """
    n_nodes = arrays.out_edges.shape[0]
    length = max(n_nodes - 1, 1)
    node = jnp.asarray(node, jnp.int32)

    def back(cur, _):
        e = jnp.where(cur >= 0, state.incoming[jnp.maximum(cur, 0)], -1)
        nxt = jnp.where(e >= 0, arrays.edge_src[jnp.maximum(e, 0)], -1)
        return nxt, e

    start = jnp.where(state.reached[jnp.maximum(node, 0)] & (node >= 0), node, -1)
    _, rev = jax.lax.scan(back, start, None, length=length)  # newest edge first, then -1s
    k = (rev >= 0).sum()
    i = jnp.arange(length)
    out = jnp.where(i < k, rev[jnp.clip(k - 1 - i, 0, length - 1)], -1)
    return out[: n_nodes - 1].astype(jnp.int32)


def learned_path(state: TeacherState, arrays: SpecArrays) -> jax.Array:
    """i32[N-1]: learned edge ids q0 -> final_node, padded with -1 (all -1 until done)."""
    return path_to(state, arrays, state.final_node)


def rollin_route(state: TeacherState, arrays: SpecArrays) -> jax.Array:
    """i32[N, N]: route[n, q] = learned edge out of n on the learned path q0 -> q, else -1.

    An env at node n heading for q executes route[n, q]; route[:, q] is all -1 for q0 and unreached q.
    """
    n_nodes = arrays.out_edges.shape[0]
    targets = jnp.arange(n_nodes)
    route = jnp.full((n_nodes, n_nodes), -1, jnp.int32)

    def back(carry, _):
        cur, route = carry
        e = jnp.where(cur >= 0, state.incoming[jnp.maximum(cur, 0)], -1)
        src = arrays.edge_src[jnp.maximum(e, 0)]
        row = jnp.where(e >= 0, src, n_nodes)  # out of bounds -> dropped
        route = route.at[row, targets].set(e, mode="drop")
        return (jnp.where(e >= 0, src, -1), route), None

    start = jnp.where(state.reached, targets, -1)
    (_, route), _ = jax.lax.scan(back, (start, route), None, length=max(n_nodes - 1, 1))
    return route
