"""A saved run back in memory: its env, spec, config and learned policies, to evaluate and to watch.

``lsts train --out DIR`` leaves ``summary.json`` (env, env options, spec, config, seeds) and
``policies.msgpack`` (every seed's policies and teacher, :mod:`lsts_jax.policies`). :func:`load_run`
rebuilds the run from them, on any machine: a PandaPush2 run trained on a GPU can be evaluated and rendered
on a laptop. Runs saved before ``policies.msgpack`` existed load from their latest checkpoint instead.

``SavedRun.evaluate`` reruns summary.json's final evaluation (same keys, same episodes: on the same device
it gives the same success rates); ``SavedRun.episode`` plays one episode of the learned chain from S0 and
``frames`` turns it into RGB pictures (``lsts render`` writes them as a GIF or a PNG strip).
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from lsts_jax import policies
from lsts_jax import teacher as teacher_lib
from lsts_jax.curricula.lsts_her import OUTCOMES  # OUTCOMES: how an edge's episode ends
from lsts_jax.results import edge_label as results_label


class RunLoadError(ValueError):
    """A run directory that cannot be loaded (missing or foreign files); the message says what to do."""


@dataclass
class Episode:
    """One episode from S0 of the learned policy chain, or of one edge after its roll-in, on the host."""

    states: list[Any]  # env states: the start state, then one per step taken
    nodes: list[int]  # the automaton node at each state (q0 first)
    accepted: bool  # the episode reached an accepting node: the whole spec holds
    learned: bool  # the seed had learned a chain; without one a chain episode is edge 0's policy (PPO) or empty
    edge: int | None = None  # the edge this episode plays (None: the learned chain)
    outcome: str = ""  # how it ended: "accepted" / "not accepted" (chain); for an edge one of OUTCOMES:
    # "success", "broken" (a constraint), "timeout", "rollin_failed"


@dataclass
class SavedRun:
    """A run directory loaded by :func:`load_run`; ``state`` holds every seed (leading seed axis)."""

    directory: str
    summary: dict[str, Any]
    env: Any
    env_params: Any
    spec: Any
    config: Any
    run: Any
    state: Any
    source: str  # the file the policies came from
    _compiled: dict = field(default_factory=dict, repr=False, compare=False)  # jitted players, by signature

    @property
    def seeds(self) -> list[int]:
        return [int(s["seed"]) for s in self.summary["seeds"]]

    @property
    def her(self) -> bool:
        """An LSTS + DDPG/HER run (its learner kind, ``lsts_jax.algorithms``)."""
        return self.run.learner == "ddpg_her"

    def index(self, seed: int) -> int:
        """Position of ``seed`` in the run's seed axis; a seed the run did not train is a RunLoadError."""
        if seed not in self.seeds:
            raise RunLoadError(f"seed {seed} is not in this run; its seeds: {', '.join(map(str, self.seeds))}")
        return self.seeds.index(seed)

    def seed_state(self, seed: int) -> Any:
        """One seed's run state (no seed axis)."""
        i = self.index(seed)
        return jax.tree.map(lambda x: x[i], self.state)

    def evaluate(self, episodes: int | None = None) -> tuple[Any, Any]:
        """(main, greedy) ``EvalResult``s of every seed, as ``train`` computed summary.json's success rates
        (default: the summary's number of episodes)."""
        from lsts_jax.driver import evaluate_seeds

        n = episodes if episodes is not None else int(self.summary["seeds"][0]["eval_episodes"])
        return evaluate_seeds(self.run, self.state, self.seeds, n)

    def episode(self, seed: int, key: jax.Array, greedy: bool = False, edge: int | None = None) -> Episode:
        """One episode of ``seed``'s learned chain from S0, or with ``edge`` one episode of that edge as
        training runs it (roll-in along the learned edges to its source, then its own policy). PPO policies
        sample their actions, as the evaluation behind summary.json's ``success_rate`` does (``greedy``:
        their most likely actions); DDPG's policy is deterministic either way."""
        s = self.seed_state(seed)
        learned = bool(s.teacher.done)
        if edge is not None:
            if not 0 <= edge < self.spec.num_edges:
                labels = ", ".join(f"{e} ({results_label(self.spec, e)})" for e in range(self.spec.num_edges))
                raise RunLoadError(f"edge must be one of {labels}; got {edge}")
            src = int(np.asarray(self.run.arrays.edge_src)[edge])
            if src != 0 and int(np.asarray(teacher_lib.rollin_route(s.teacher, self.run.arrays))[0, src]) < 0:
                raise RunLoadError(f"edge {edge} ({results_label(self.spec, edge)}) cannot be played in seed "
                                   f"{seed}: no learned route from q0 to q{src} (the teacher never samples it)")
        if self.her:
            return self._her_episode(s, key, learned, edge)
        from lsts_jax.evaluate import chain_episode

        run, cfg = self.run, self.config
        play = self._jitted(("chain", greedy, edge), lambda p, t, k: chain_episode(  # one compile per signature
            self.env, self.env_params, run.arrays, cfg.task, run.agent, p, t, k, greedy=greedy, edge=edge))
        ep = jax.device_get(play(s.learner.params, s.teacher, key))
        n = int(ep.length)
        states = [ep.initial] + [jax.tree.map(lambda x, t=t: x[t], ep.states) for t in range(n)]
        accepted, success = bool(ep.accepted), bool(ep.success)
        nodes = _nodes_along(self.run.arrays, np.asarray(ep.edge[:n]), accepted if edge is None else success)
        if edge is None:
            outcome = "accepted" if accepted else "not accepted"
        else:
            own = int((np.asarray(ep.edge[:n]) == edge).sum())  # the edge's own steps (the rest: roll-in)
            outcome = OUTCOMES[int(_ppo_outcome(success, own, self.config.task.edge_budget))]
        return Episode(states=states, nodes=nodes, accepted=accepted, learned=learned, edge=edge, outcome=outcome)

    def _her_episode(self, s: Any, key: jax.Array, learned: bool, edge: int | None) -> Episode:
        run = self.run
        k_reset, k_drive, k_edge = jax.random.split(key, 3)
        states0 = run._reset(k_reset[None])
        src = int(np.asarray(run.arrays.edge_src)[edge]) if edge is not None else None
        goal = jnp.maximum(s.teacher.final_node, 0) if edge is None else jnp.int32(src)
        traj, node, status, length = self._jitted("drive", run.drive_trajectory)(s.learner, s.teacher, states0,
                                                                                 goal, k_drive)
        n = int(length[0])
        states = [jax.tree.map(lambda x: x[0], states0)] + [jax.tree.map(lambda x, t=t: x[t, 0], traj)
                                                             for t in range(n)]
        nodes = [0] + [int(v) for v in np.asarray(node[:n, 0])]
        arrived = src == 0 or (n > 0 and int(status[n - 1, 0]) == 1)
        if edge is None:
            accepted = learned and arrived and n > 0
            return Episode(states=states, nodes=nodes, accepted=accepted, learned=learned,
                           outcome="accepted" if accepted else "not accepted")
        if not arrived:
            return Episode(states=states, nodes=nodes, accepted=False, learned=learned, edge=edge,
                           outcome="rollin_failed")
        start = jax.tree.map(lambda x: x[None], states[-1])
        etraj, estatus = self._jitted("edge", run.edge_trajectory)(s.learner, s.teacher, start, jnp.int32(edge),
                                                                   k_edge)
        st = np.asarray(estatus[:, 0])
        m = int(np.argmax(st != 0)) + 1 if (st != 0).any() else st.shape[0]
        states += [jax.tree.map(lambda x, t=t: x[t, 0], etraj) for t in range(m)]
        outcome = OUTCOMES[int(_her_outcome(True, st[m - 1]))]
        dst = int(np.asarray(run.arrays.edge_dst)[edge])
        nodes += [src] * (m - 1) + [dst if outcome == "success" else src]
        accepted = outcome == "success" and bool(np.asarray(run.arrays.accepting)[dst])
        return Episode(states=states, nodes=nodes, accepted=accepted, learned=learned, edge=edge, outcome=outcome)

    def _jitted(self, key: Any, fn: Any) -> Any:
        """``jax.jit(fn)``, compiled once per ``key`` (a name or a signature) for this run."""
        if key not in self._compiled:
            self._compiled[key] = jax.jit(fn)
        return self._compiled[key]

    def edge_outcomes(self, seed: int, episodes: int = 100, greedy: bool = False) -> list[dict[str, int] | None]:
        """Per edge, how ``episodes`` of its episodes from S0 end with ``seed``'s final policies, as training
        runs them (roll-in along the learned edges, then the edge's own policy; DDPG deterministic, PPO
        sampled unless ``greedy``): counts of ``success``, ``broken`` (a reach-avoid constraint),
        ``timeout`` and ``rollin_failed``. None for an edge with no learned route to its source. The final
        policies' version of summary.json's ``edge_outcomes`` (those count the training episodes)."""
        s = self.seed_state(seed)
        arrays = self.run.arrays
        route = np.asarray(teacher_lib.rollin_route(s.teacher, arrays))
        src = np.asarray(arrays.edge_src)
        out: list[dict[str, int] | None] = []
        for e in range(self.spec.num_edges):
            if src[e] != 0 and route[0, src[e]] < 0:
                out.append(None)
                continue
            key = jax.random.fold_in(jax.random.PRNGKey(30_000 + seed), e)
            codes = np.asarray(self._edge_outcome_fn(episodes, greedy)(s.learner, s.teacher, jnp.int32(e), key))
            out.append({name: int((codes == i).sum()) for i, name in enumerate(OUTCOMES)})
        return out

    def _edge_outcome_fn(self, episodes: int, greedy: bool):
        """A jitted ``(learner, teacher, edge, key) -> i32[episodes]`` outcome codes (OUTCOMES)."""
        run = self.run
        if self.her:
            def codes(learner, teacher, edge, key):
                k_reset, k_drive, k_edge = jax.random.split(key, 3)
                states = run._reset(jax.random.split(k_reset, episodes))
                states, reached, _, _ = run.drive(learner, teacher, states, run.arrays.edge_src[edge], k_drive)
                _, status = run.edge_trajectory(learner, teacher, states, edge, k_edge)
                return _her_outcome(reached, status[-1])  # decided statuses persist to the last step
        else:
            from lsts_jax.evaluate import chain_episode

            T = self.config.task.edge_budget

            def one(learner, teacher, edge, key):
                ep = chain_episode(self.env, self.env_params, run.arrays, self.config.task, run.agent,
                                   learner.params, teacher, key, greedy=greedy, edge=edge)
                steps = jnp.arange(ep.edge.shape[0]) < ep.length
                own = jnp.sum(steps & (ep.edge == edge))  # the edge's own steps (the rest were roll-in)
                return _ppo_outcome(ep.success, own, T)

            def codes(learner, teacher, edge, key):
                return jax.vmap(one, in_axes=(None, None, None, 0))(learner, teacher, edge,
                                                                    jax.random.split(key, episodes))
        return self._jitted(("outcomes", episodes, greedy), codes)

    def frames(self, episode: Episode, tile_size: int = 16, size: tuple[int, int] = (240, 320),
               view: str = "auto") -> tuple[list[np.ndarray], str]:
        """RGB uint8 pictures of ``episode``'s states and the view drawn (:func:`render_states`): gridworld
        tiles, the nav arena from above, the Panda scene through mujoco's renderer or as a GL-free sketch."""
        return render_states(self.env, self.env_params, episode.states, tile_size=tile_size, size=size, view=view)


def _ppo_outcome(success: Any, own_steps: Any, budget: int) -> Any:
    """Index into OUTCOMES of a PPO edge episode: success; else no step of its own (the roll-in failed);
    else ended before its budget (a constraint broke it: lava, another edge's proposition); else timeout."""
    return jnp.where(success, 0, jnp.where(own_steps == 0, 3, jnp.where(own_steps < budget, 1, 2)))


def _her_outcome(rolled_in: Any, status: Any) -> Any:
    """Index into OUTCOMES of a DDPG + HER edge episode from its roll-in and its decided
    ``edge_trajectory`` status (1 success, 2 broken, 0 still running at the end: timeout)."""
    return jnp.where(~jnp.asarray(rolled_in), 3, jnp.where(status == 1, 0, jnp.where(status == 2, 1, 2)))


def _nodes_along(arrays: Any, edges: np.ndarray, arrived: bool) -> list[int]:
    """The automaton node at each state of a PPO episode: the source of the edge whose policy acts next,
    and at the end the last edge's destination if it succeeded (``arrived``)."""
    src, dst = np.asarray(arrays.edge_src), np.asarray(arrays.edge_dst)
    if len(edges) == 0:
        return [0]
    last = int(edges[-1])
    return [int(src[e]) for e in edges] + [int(dst[last]) if arrived else int(src[last])]


VIEWS = ("auto", "mujoco", "sketch")


def render_states(env: Any, params: Any, states: list[Any], tile_size: int = 16,
                  size: tuple[int, int] = (240, 320), view: str = "auto") -> tuple[list[np.ndarray], str]:
    """RGB uint8 frames of a list of unbatched env states, for any of the library's environments, and the
    view drawn: ``grid``, ``nav``, or for Panda ``mujoco`` (mujoco's renderer: needs an OpenGL context,
    ``MUJOCO_GL=egl`` headless) or ``sketch`` (``envs_jax.panda.sketch``: matplotlib, no GL). ``view="auto"``
    tries mujoco and falls back to the sketch."""
    from envs_jax.gridworld.grid import GridState
    from envs_jax.gridworld.render import render as grid_render

    if view not in VIEWS:
        raise RunLoadError(f"view must be one of {', '.join(VIEWS)}, got {view!r}")
    if isinstance(states[0], GridState):
        return [grid_render(s, params, tile_size=tile_size) for s in states], "grid"
    from envs_jax.nav.nav import Nav

    if isinstance(env, Nav):
        return [_nav_frame(env, s) for s in states], "nav"
    if not hasattr(env, "mj_model"):
        raise RunLoadError(f"no renderer for environment {type(env).__name__}")
    if view in ("auto", "mujoco"):  # the MJX Panda envs
        try:
            with warnings.catch_warnings():  # glfw warns before it fails where there is no display
                warnings.simplefilter("ignore")
                return env.render(states, height=size[0], width=size[1]), "mujoco"
        except Exception as e:  # noqa: BLE001  (mujoco raises plain exceptions for a missing GL context)
            if view == "mujoco":
                raise RunLoadError(
                    f"rendering {type(env).__name__} with mujoco needs an OpenGL context ({type(e).__name__}: "
                    f"{e}); set MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (CPU) where that library is installed, "
                    "or draw the GL-free sketch (view sketch)"
                ) from None
    from envs_jax.panda.sketch import sketch_frames

    return sketch_frames(env, states, titles=[f"t={t}" for t in range(len(states))]), "sketch"


def _nav_frame(env: Any, state: Any) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from envs_jax.nav.render import render_topdown

    fig = Figure(figsize=(3.2, 3.2), dpi=80)  # off pyplot: whatever backend is active stays untouched
    canvas = FigureCanvasAgg(fig)
    render_topdown(env, state, ax=fig.add_subplot())
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def load_run(directory: str | os.PathLike, env: Any = None, env_params: Any = None) -> SavedRun:
    """Rebuild the run in ``directory`` (``lsts train --out``, or ``train(..., out=directory)``) with its
    learned policies; see the module docstring. Raises :class:`RunLoadError` with what is missing.

    ``env`` / ``env_params``: the environment the run was trained on, for one that the registry cannot
    rebuild from summary.json's name (your own ``from_ascii`` grid, say); default: ``resolve(env, **env_options)``
    (a registry name, or the ``module:attr`` the run was trained with).
    """
    from envs_jax.registry import resolve
    from lsts_jax import algorithms
    from lsts_jax.config import from_dict
    from lsts_jax.spec import parse_spec

    directory = os.fspath(directory)
    path = os.path.join(directory, "summary.json")
    if not os.path.exists(path):
        raise RunLoadError(f"no summary.json in {directory}: train into it first (lsts train --out {directory})")
    try:
        with open(path, encoding="utf-8") as f:
            summary = json.load(f)
    except (ValueError, OSError) as e:  # truncated or garbled (JSONDecodeError, UnicodeDecodeError), unreadable
        raise RunLoadError(f"{path} cannot be read ({type(e).__name__}: {e}): a damaged summary") from None
    if not isinstance(summary, dict):
        raise RunLoadError(f"{path} is not a JSON object: not a summary written by lsts train")
    for k in ("env", "spec", "config", "seeds"):
        if k not in summary:
            raise RunLoadError(f"{path} has no {k!r}: not a summary written by lsts train")
    env_name = summary["env"]
    if env is None:
        try:
            env, env_params = resolve(env_name, **summary.get("env_options", {}))
        except (KeyError, ValueError, TypeError) as e:
            raise RunLoadError(f"{path}: cannot rebuild environment {env_name!r} ({e}); pass env= to "
                               "load_run for an environment of your own") from None
    elif env_params is None:
        env_params = getattr(env, "default_params", None)  # brax-style envs take none
    algo_name = summary.get("algo", "lsts")
    try:
        spec = parse_spec(summary["spec"])
        # the learner the run recorded; a summary written before that field: the registry's choice for its env
        entry = algorithms.entry(algo_name, env_name, summary.get("learner"))
        config = from_dict(entry.config_class(), summary["config"])
        seeds = [int(s["seed"]) for s in summary["seeds"]]
    except (ValueError, KeyError, TypeError, AttributeError) as e:  # SpecError is a ValueError
        raise RunLoadError(f"{path}: {type(e).__name__}: {e} (a damaged summary)") from None
    if not seeds:
        raise RunLoadError(f"{path} lists no seeds")
    her = entry.learner == "ddpg_her"
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    policy_file = os.path.join(directory, "policies.msgpack")
    ckpt = None
    if os.path.exists(policy_file):
        if her:  # the replay ring is not restored: keep the template small (1 cycle's episodes)
            config = replace(config, ddpg=replace(config.ddpg, buffer_episodes=config.ddpg.num_envs))
    else:  # a run saved before policies.msgpack existed: its latest checkpoint (the exact state shape)
        from lsts_jax.checkpoint import RunCheckpointer

        ckpt_dir = os.path.join(directory, "checkpoints")
        ckpt = RunCheckpointer(ckpt_dir) if os.path.isdir(ckpt_dir) else None
        if ckpt is None or ckpt.latest_step() is None:
            raise RunLoadError(f"{directory} has neither policies.msgpack nor a checkpoint: nothing to load")
    run = algorithms.make_algo(algo_name, config, env, env_params, spec)
    template = jax.jit(jax.vmap(run.init))(keys)
    if ckpt is None:
        try:
            with open(policy_file, "rb") as f:
                state = policies.restore(template, f.read())
        except Exception as e:  # noqa: BLE001  (msgpack raises many kinds for damaged bytes)
            first = next(iter(str(e).splitlines()), "")
            raise RunLoadError(f"{policy_file} cannot be read ({type(e).__name__}: {first[:200]}): damaged or "
                               "from another run") from None
        source = policy_file
    else:
        source = f"{ckpt.directory} (step {ckpt.latest_step()})"
        restored = ckpt.restore(template)
        ckpt.close()
        assert restored is not None
        state = restored[0]
    return SavedRun(directory=directory, summary=summary, env=env, env_params=env_params, spec=spec,
                    config=config, run=run, state=state, source=source)


def path_text(nodes: list[int]) -> str:
    """``q0 -> q2 -> q4`` for the distinct nodes of an episode."""
    seen = [nodes[0]] + [b for a, b in zip(nodes, nodes[1:], strict=False) if b != a]
    return " -> ".join(f"q{n}" for n in seen)

