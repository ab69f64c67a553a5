"""Edge-task semantics on top of any labelled env: every env of a batch runs its own edge of the DAG.

An *edge episode* for target edge e = (q, p) starts either in S0 and first follows the learned policies
along the learned path q0 -> q (start mode ``rollin``, the paper's; these steps are real and counted), or
in the env's hand-built start state of q (``reset``, the reference run's). It then executes e: success when
the target step's literals hold; failure on an avoided proposition, on the env terminating otherwise (lava),
or (flag ``avoid_other_edges``, the paper's reach-avoid) on triggering another out-edge of q; time-out after
``edge_budget`` steps. With ``continue_tasks`` (LSTS^ct) a success does not end the episode: the env goes on
with a next task out of p chosen by the teacher's rule, until a failure or an accepting node.

Each step reports which edge acted, whether the step is training data for it, the segment's reward and
done flag, and at segment ends an outcome to record for the teacher (plus, for a roll-in that failed, the
episode's target edge, whose success from S0 it spoils: appendix B's eq. 1). The same machinery evaluates the
composed policy chain (``evaluate.py``) and serves the full-task baselines (``FullTaskEnv``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from lsts_jax import teacher as teacher_lib
from lsts_jax.spec import SpecArrays

START_MODES = ("rollin", "reset")
TEST_STARTS = ("s0", "start")


@dataclass(frozen=True)
class TaskConfig:
    """Edge-episode semantics. Defaults: the paper's (roll-in starts, reach-avoid, T = 100).

    ``test_start``: under ``start="reset"`` training episodes begin at hand-built node starts, and the greedy
    test episodes either at S0, rolling in along the learned route (``"s0"``: appendix B's eq. 1 defines an
    edge's success from S0, prefix included, so the test reads the edge where the composed chain runs it),
    or at the hand-built start too (``"start"``). Under ``start="rollin"`` every episode begins at S0.
    """

    edge_budget: int = 100  # T: steps of an edge episode (and of each roll-in segment)
    start: str = "rollin"  # where edge episodes start: roll-in from S0, or reset to the node
    avoid_other_edges: bool = True  # reach-avoid: triggering another out-edge ends the episode as a failure
    continue_tasks: bool = False  # LSTS^ct: a finished edge episode continues with a next edge
    test_start: str = "s0"  # where start=reset tests an edge: s0 (roll-in from S0, as appendix B) or start

    def __post_init__(self) -> None:
        if self.start not in START_MODES:
            raise ValueError(f"task.start must be one of {START_MODES}, got {self.start!r}")
        if self.test_start not in TEST_STARTS:
            raise ValueError(f"task.test_start must be one of {TEST_STARTS}, got {self.test_start!r}")
        if not isinstance(self.edge_budget, int) or self.edge_budget < 1:
            raise ValueError(f"task.edge_budget must be an integer >= 1, got {self.edge_budget!r}")


@struct.dataclass
class TaskContext:
    """What the edge env needs from the teacher this iteration (traced values, shared by the batch)."""

    new_target: jax.Array  # i32: edge assigned to episodes that start now
    route: jax.Array  # i32[N, N]: learned edge out of n towards q (teacher.rollin_route)
    node_seen: jax.Array  # bool[N, P]: propositions seen along the learned path to each node
    teacher: Any  # TeacherState: LSTS^ct picks continuation tasks with the teacher's own rule


@struct.dataclass
class EdgeEnvState:
    """One env's edge episode: env state, DAG node, target edge, acting edge, step counters."""
    env: Any
    node: jax.Array  # i32: DAG node reached in this episode
    target: jax.Array  # i32: the edge this episode was started for
    exec_edge: jax.Array  # i32: the edge whose policy acts now
    learning: jax.Array  # bool: exec_edge is being trained (False during roll-in)
    seg_t: jax.Array  # i32: steps in the current segment
    ep_t: jax.Array  # i32: steps in the episode
    from_s0: jax.Array  # bool: the episode started at S0 (always under roll-in starts), not at a node start


@struct.dataclass
class StepInfo:
    """Per-env report of one step (all arrays of the batch shape)."""

    edge: jax.Array  # the edge that acted
    learn: jax.Array  # training sample for `edge`
    reward: jax.Array  # segment reward for `edge`: 1 - 0.9 t/T on success
    done: jax.Array  # segment of `edge` ended
    success: jax.Array  # segment of `edge` ended in success
    record: jax.Array  # an outcome of `edge` to hand to the teacher (learning segment ended)
    episode_done: jax.Array
    accepted: jax.Array  # the episode ended by reaching an accepting node (the whole spec holds)
    rollin: jax.Array  # this step was a roll-in step
    seg_len: jax.Array  # steps of `edge`'s segment so far, this one included (its length where `done`)
    target: jax.Array  # the edge the episode was started for
    # a roll-in segment failed (time-out or reach-avoid failure of the rolling edge) and ended the episode:
    # under appendix B's eq. 1 a failure of `target`, whose success is measured from S0
    rollin_failed: jax.Array
    continuation: jax.Array  # `edge` is an LSTS^ct continuation task (learning, not the episode's target)
    ep_len: jax.Array  # steps of the episode so far, this one included (from S0, roll-ins included)
    from_s0: jax.Array  # the episode started at S0 (``EdgeEnvState.from_s0``): its outcomes are the chain's


def node_seen_table(state: teacher_lib.TeacherState, arrays: SpecArrays) -> jax.Array:
    """bool[N, P]: union of the edge propositions along the learned path from q0 to each node."""
    num_nodes = arrays.accepting.shape[0]

    def body(_, seen):
        inc = state.incoming
        parent = jnp.where(inc >= 0, arrays.edge_src[jnp.maximum(inc, 0)], 0)
        own = jnp.where((inc >= 0)[:, None], arrays.edge_props[jnp.maximum(inc, 0)], False)
        return jnp.where((inc >= 0)[:, None], own | seen[parent], seen)

    init = jnp.zeros((num_nodes, arrays.edge_props.shape[1]), bool)
    return jax.lax.fori_loop(0, num_nodes, body, init)


def make_context(
    state: teacher_lib.TeacherState, arrays: SpecArrays, new_target: jax.Array
) -> TaskContext:
    """The TaskContext for this iteration: new episodes target ``new_target`` along the learned routes."""
    return TaskContext(
        new_target=jnp.asarray(new_target, jnp.int32),
        route=teacher_lib.rollin_route(state, arrays),
        node_seen=node_seen_table(state, arrays),
        teacher=state,
    )


def edge_satisfied(arrays: SpecArrays, labels: jax.Array) -> jax.Array:
    """bool[E]: which edges' step literals hold under ``labels`` (bool[P])."""
    pos = jnp.all(~arrays.edge_props | labels[None, :], axis=-1)
    neg = jnp.all(~(arrays.edge_neg & labels[None, :]), axis=-1)
    return pos & neg


def _reach_avoid(
    arrays: SpecArrays, node_seen: jax.Array | None, edge: jax.Array, labels: jax.Array,
    avoid_other_edges: bool, hold_reached: bool,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(p's literals hold, every reached proposition still holds, the avoid half holds) of ``edge``."""
    e = jnp.asarray(edge, jnp.int32)
    q = arrays.edge_src[e]
    sat = edge_satisfied(arrays, labels)
    kept = jnp.all(~node_seen[q] | labels) if hold_reached else jnp.ones((), bool)
    other = jnp.any(sat & arrays.out_edges[q] & (jnp.arange(sat.shape[0]) != e))
    violated = jnp.any(arrays.avoid & labels)
    return sat[e], kept, kept & ~violated & ~(avoid_other_edges & other)


def edge_constraints_hold(
    arrays: SpecArrays,
    node_seen: jax.Array | None,
    edge: jax.Array,
    labels: jax.Array,
    avoid_other_edges: bool = True,
    hold_reached: bool = False,
) -> jax.Array:
    """bool: the *avoid* half of ``edge`` = (q, p)'s reach-avoid task holds in a state labelled ``labels``:
    no avoided proposition holds, with ``avoid_other_edges`` no other out-edge of q triggers, and with
    ``hold_reached`` every proposition reached on the way to q (``node_seen[q]``) still holds.

    Independent of the edge's own goal, so a goal-relabelling learner (HER) can use it as a state
    constraint of the reward. ``node_seen`` is read only with ``hold_reached``; else pass None.
    """
    return _reach_avoid(arrays, node_seen, edge, labels, avoid_other_edges, hold_reached)[2]


def step_outcome(
    arrays: SpecArrays,
    node_seen: jax.Array | None,
    edge: jax.Array,
    labels: jax.Array,
    avoid_other_edges: bool = True,
    hold_reached: bool = False,
) -> tuple[jax.Array, jax.Array]:
    """(success, failure) of executing ``edge`` = (q, p) in a state labelled ``labels`` (bool[P]).

    Success: p's literals hold (and, with ``hold_reached``, so does every proposition reached on the way
    to q, ``node_seen[q]``: a cube already placed must still be placed). Failure (reach-avoid): the
    constraints of :func:`edge_constraints_hold` are broken (an avoided proposition holds, or with
    ``avoid_other_edges`` another out-edge of q triggers, or with ``hold_reached`` a reached proposition
    stopped holding). Success wins ties. Pure; vmap for a batch.
    ``node_seen`` (bool[N, P], ``node_seen_table``) is read only with ``hold_reached``; else pass None.
    """
    sat, kept, holds = _reach_avoid(arrays, node_seen, edge, labels, avoid_other_edges, hold_reached)
    success = sat & kept
    return success, ~success & ~holds


def observes_state(env: Any) -> bool:
    """Whether an auto-resetting step may observe only the state it ends in (``env.get_obs(state, params)``).

    Then the step selects between the stepped and the fresh state first and observes once, and XLA drops the
    two observations ``step_env`` and the reset computed. It needs gymnax's contract that those are
    ``get_obs`` of their states; an env whose observations are not a function of the state sets
    ``obs_from_state = False``.
    """
    return hasattr(env, "get_obs") and bool(getattr(env, "obs_from_state", True))


class EdgeTaskEnv:
    """Wraps a gymnax-style labelled env into edge episodes (single env; vmap for a batch)."""

    def __init__(
        self,
        env: Any,
        env_params: Any,
        arrays: SpecArrays,
        config: TaskConfig,
        teacher_config: teacher_lib.TeacherConfig | None = None,
    ):
        if config.continue_tasks and teacher_config is None:
            raise ValueError("task.continue_tasks (LSTS^ct) needs the teacher_config to pick next tasks")
        if config.start == "reset" and not hasattr(env, "reset_to_props"):
            raise ValueError(
                f"task.start='reset' needs {type(env).__name__}.reset_to_props (hand-built node starts); "
                "use start='rollin'"
            )
        self.env, self.params, self.arrays, self.config = env, env_params, arrays, config
        self.teacher_config = teacher_config
        self.num_actions = int(env.num_actions)
        self.observe_once = observes_state(env)

    # -- episode start ---------------------------------------------------------------------------
    def _first_edge(self, node: jax.Array, target: jax.Array, route: jax.Array) -> jax.Array:
        src = self.arrays.edge_src[target]
        return jnp.where(node == src, target, route[node, src])

    def reset(self, key: jax.Array, ctx: TaskContext, test: jax.Array | bool = False) -> tuple[jax.Array, EdgeEnvState]:
        """Start an episode for ``ctx.new_target`` (roll-in from S0 or the hand-built node start).

        ``test``: the episode is a test episode (greedy, or a sampled one of ``reset_sampled_s0``); under
        ``start="reset"`` with ``test_start="s0"`` it starts from S0 and rolls in along the learned route, so
        the test reads the edge where the composed chain runs it (the other training episodes keep the
        hand-built starts)."""
        target = ctx.new_target
        src = self.arrays.edge_src[target]
        if self.config.start == "reset":
            obs, env_state = self.env.reset_to_props(key, self.params, ctx.node_seen[src])
            node = src
            if self.config.test_start == "s0":
                obs0, state0 = self.env.reset_env(key, self.params)
                test = jnp.asarray(test, bool)
                obs = jnp.where(test, obs0, obs)
                env_state = jax.tree.map(lambda a, b: jnp.where(test, a, b), state0, env_state)
                node = jnp.where(test, 0, node).astype(jnp.int32)
                from_s0 = test
            else:
                from_s0 = jnp.zeros((), bool)
        else:
            obs, env_state = self.env.reset_env(key, self.params)
            node = jnp.zeros((), jnp.int32)
            from_s0 = jnp.ones((), bool)
        exec_edge = self._first_edge(node, target, ctx.route)
        state = EdgeEnvState(
            env=env_state,
            node=node,
            target=target,
            exec_edge=exec_edge,
            learning=exec_edge == target,
            seg_t=jnp.zeros((), jnp.int32),
            ep_t=jnp.zeros((), jnp.int32),
            from_s0=from_s0,
        )
        return obs, state

    # -- one step --------------------------------------------------------------------------------
    def step(
        self, key: jax.Array, state: EdgeEnvState, action: jax.Array, ctx: TaskContext,
        may_continue: jax.Array | bool = True, from_s0: jax.Array | bool | None = None,
    ) -> tuple[jax.Array, EdgeEnvState, StepInfo]:
        """Step the env, judge the executing edge, continue/auto-reset; returns (obs, state, info).

        ``may_continue=False``: a success of the learned edge ends the episode even under LSTS^ct (the
        greedy test envs: their steps train nothing, and a continuation would keep them from starting the
        next episode of the edge under test, so its test window would span many more updates).
        ``from_s0``: whether an episode that ends here starts its next one as :meth:`reset`'s ``test`` does
        (from S0 under ``start="reset"`` with ``test_start="s0"``); by default the greedy envs' episodes do
        (``~may_continue``).
        """
        return self.step_split(jax.random.split(key, 3), state, action, ctx, may_continue, from_s0)

    def step_split(
        self, keys: jax.Array, state: EdgeEnvState, action: jax.Array, ctx: TaskContext,
        may_continue: jax.Array | bool = True, from_s0: jax.Array | bool | None = None,
    ) -> tuple[jax.Array, EdgeEnvState, StepInfo]:
        """:meth:`step` with its key already split in three (``jax.random.split(key, 3)``: the env's step, the
        LSTS^ct continuation's draw, the auto-reset), the same result bit for bit. A rollout splits the keys
        of all its steps in one batched call before its scan: a split inside the scan body is one small
        threefry loop per step, which XLA:CPU runs as dozens of thunks."""
        cfg, arr = self.config, self.arrays
        k_env, k_next, k_reset = keys[0], keys[1], keys[2]
        obs, env_state, _, terminated, _ = self.env.step_env(k_env, state.env, action, self.params)
        labels = self.env.labels(env_state, self.params)

        e = state.exec_edge
        success, fail = step_outcome(arr, None, e, labels, cfg.avoid_other_edges)
        fail = fail | (~success & terminated)  # the env's own termination (e.g. lava) also fails the edge
        seg_t = state.seg_t + 1
        timeout = ~success & ~fail & (seg_t >= cfg.edge_budget)
        seg_done = success | fail | timeout
        reward = jnp.where(success, 1.0 - 0.9 * seg_t / cfg.edge_budget, 0.0)

        # Where does the episode go after a success?
        node = jnp.where(success, arr.edge_dst[e], state.node)
        at_accept = arr.accepting[node]
        reached_target_src = node == arr.edge_src[state.target]
        # roll-in success: go on towards the target's source node
        rollin_next = self._first_edge(node, state.target, ctx.route)
        # learning success under LSTS^ct: a next task out of the new node, by the teacher's rule
        if cfg.continue_tasks:
            cands = arr.out_edges[node] & (ctx.teacher.status != teacher_lib.DISCARDED)
            ct_next = teacher_lib.sample(ctx.teacher, k_next, self.teacher_config, candidates=cands)
            can_continue = success & state.learning & ~at_accept & (ct_next >= 0) & may_continue
        else:
            ct_next = jnp.int32(-1)
            can_continue = jnp.zeros((), bool)
        rollin_continues = success & ~state.learning & ~at_accept
        next_edge = jnp.where(can_continue, ct_next, rollin_next)
        next_learning = can_continue | (rollin_continues & reached_target_src)
        episode_done = (seg_done & ~can_continue & ~rollin_continues) | (success & at_accept)

        info = StepInfo(
            edge=e,
            learn=state.learning,
            reward=reward,
            done=seg_done,
            success=success & seg_done,
            record=seg_done & state.learning,
            episode_done=episode_done,
            accepted=success & at_accept,
            rollin=~state.learning,
            seg_len=seg_t,
            target=state.target,
            rollin_failed=seg_done & ~success & ~state.learning,
            continuation=state.learning & (e != state.target),
            ep_len=state.ep_t + 1,
            from_s0=state.from_s0,
        )

        cont = EdgeEnvState(
            env=env_state,
            node=node,
            target=state.target,
            exec_edge=jnp.where(seg_done, next_edge, e),
            learning=jnp.where(seg_done, next_learning, state.learning),
            seg_t=jnp.where(seg_done, 0, seg_t),
            ep_t=state.ep_t + 1,
            from_s0=state.from_s0,
        )
        # an env that runs greedily (may_continue=False) starts its next episode as a test episode too
        if from_s0 is None:
            from_s0 = ~jnp.asarray(may_continue, bool)
        obs_reset, fresh = self.reset(k_reset, ctx, from_s0)
        new_state = jax.tree.map(lambda a, b: jnp.where(episode_done, a, b), fresh, cont)
        if self.observe_once:
            obs = self.env.get_obs(new_state.env, self.params)
        else:
            obs = jnp.where(episode_done, obs_reset, obs)
        return obs, new_state, info


@struct.dataclass
class FullTaskState:
    """One env's full-task episode: env state, automaton node, step counter."""
    env: Any
    node: jax.Array  # automaton node (the spec's minimised position automaton) reached so far
    t: jax.Array


class FullTaskEnv:
    """The whole specification as one episodic task: the automaton is tracked on the side.

    Reward 1 - 0.9 t/T when an accepting node is reached (sparse; the baselines' full task), 0 otherwise;
    failure on an avoided proposition or env termination. ``step`` also returns the automaton node before
    and after the step, which QRM (counterfactual updates) and GSRS (potential shaping) use.
    """

    def __init__(self, env: Any, env_params: Any, arrays: SpecArrays, budget: int = 500):
        self.env, self.params, self.arrays, self.budget = env, env_params, arrays, budget
        self.num_actions = int(env.num_actions)
        self.observe_once = observes_state(env)

    def reset(self, key: jax.Array) -> tuple[jax.Array, FullTaskState]:
        """A fresh full-task episode from S0 at the automaton's q0."""
        obs, env_state = self.env.reset_env(key, self.params)
        return obs, FullTaskState(env=env_state, node=jnp.zeros((), jnp.int32), t=jnp.zeros((), jnp.int32))

    def advance(self, node: jax.Array, labels: jax.Array) -> jax.Array:
        """The automaton's next node: the first out-edge of ``node`` whose literals hold (else stay)."""
        sat = edge_satisfied(self.arrays, labels) & self.arrays.out_edges[node]
        return jnp.where(jnp.any(sat), self.arrays.edge_dst[jnp.argmax(sat)], node)

    def step(self, key: jax.Array, state: FullTaskState, action: jax.Array):
        """(obs, state, reward, done, info) with info = {node, next_node, success, labels, obs, terminated, t}.

        ``t``: steps of the episode so far, this one included (its length where ``done``).
        """
        k_env, k_reset = jax.random.split(key)
        obs, env_state, _, terminated, _ = self.env.step_env(k_env, state.env, action, self.params)
        labels = self.env.labels(env_state, self.params)
        next_node = self.advance(state.node, labels)
        t = state.t + 1
        success = self.arrays.accepting[next_node]
        fail = ~success & (jnp.any(self.arrays.avoid & labels) | terminated)
        done = success | fail | (t >= self.budget)
        reward = jnp.where(success, 1.0 - 0.9 * t / self.budget, 0.0)
        # "obs" / "terminated": the true next observation before the auto-reset and the env's own
        # termination (QRM stores counterfactual transitions, which continue where the real episode ended).
        info = {"node": state.node, "next_node": next_node, "success": success, "labels": labels,
                "obs": obs, "terminated": terminated, "t": t}
        obs_r, fresh = self.reset(k_reset)
        cont = FullTaskState(env=env_state, node=next_node, t=t)
        new = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, cont)
        obs = self.env.get_obs(new.env, self.params) if self.observe_once else jnp.where(done, obs_r, obs)
        return obs, new, reward, done, info
