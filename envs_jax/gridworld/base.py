"""gymnax plumbing shared by the gridworld maps: params, reset, step, observations, spaces.

A map subclass supplies its text map, legend, propositions, ``labels``, ``reset_to_props`` and
``_outcome`` (termination and reward of the state just reached); everything else lives here once.
"""

from __future__ import annotations

from functools import partial
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from envs_jax.gridworld import grid as g
from envs_jax.gymnax_api import environment, spaces

OBS_MODES = ("onehot", "minigrid")


def random_heading(key: jax.Array) -> jax.Array:
    """Uniform heading in {0, 1, 2, 3} from the top two bits of one draw (cheaper than randint)."""
    return (jax.random.bits(key, (), jnp.uint32) >> 30).astype(jnp.int32)


def hashed_heading(key: jax.Array) -> jax.Array:
    """Uniform heading in {0, 1, 2, 3} from a cheap integer hash of the key's words (auto-reset path).

    The key words (a threefry output whenever the key came from ``split`` / ``fold_in``) are folded and
    put through murmur3's 32-bit finaliser; the top two bits are the heading. A dozen integer ops per
    env instead of a threefry call, which on CPU is a rolled 5-iteration while loop of its own and cost
    more than the whole grid step (see bench/RESULTS.md).
    """
    data = jax.random.key_data(key) if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    words = jnp.asarray(data).astype(jnp.uint32).reshape(-1)
    h = words[0]
    for i in range(1, words.shape[0]):
        h = h ^ (words[i] * jnp.uint32(0x9E3779B9))
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    h = h ^ (h >> 16)
    return (h >> 30).astype(jnp.int32)


@struct.dataclass
class EnvParams(environment.EnvParams):
    """Step budget T of an episode (reward 1 - 0.9 t / T); 500 = the full-task budget."""

    max_steps_in_episode: int = 500


class GridEnv(environment.Environment[g.GridState, EnvParams]):
    """A fully observable gridworld on :mod:`envs_jax.gridworld.grid`'s mechanics."""

    #: Text map, one string per row y; characters are mapped by ``LEGEND`` (others = floor).
    MAP: ClassVar[tuple[str, ...]] = ()
    LEGEND: ClassVar[dict[str, int]] = {}
    START_CHAR: ClassVar[str] = "A"
    #: Tile codes with a one-hot channel, and pickable codes with a carried-item plane.
    OBS_TILES: ClassVar[tuple[int, ...]] = ()
    OBS_CARRIED: ClassVar[tuple[int, ...]] = ()
    NUM_ACTIONS: ClassVar[int] = 6
    CONSUME_KEY: ClassVar[bool] = False
    #: (object, colour, state) of each tile code in the ``minigrid`` observation; a map may recolour.
    minigrid_encoding: jax.Array = g.MINIGRID_ENCODING
    #: ``step_env`` ignores its key (the grid dynamics are deterministic), so ``step`` hands the same key
    #: to the auto-reset; a subclass with random dynamics sets this False to get a split.
    DETERMINISTIC_STEP: ClassVar[bool] = True

    propositions: tuple[str, ...] = ()
    default_spec: str = ""

    def __init__(self, obs_mode: str = "onehot", max_steps_in_episode: int = 500, obs_impl: str = "auto"):
        super().__init__()
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode={obs_mode!r} is not supported; allowed: {', '.join(OBS_MODES)}")
        if obs_impl not in g.OBS_IMPLS:
            raise ValueError(f"obs_impl={obs_impl!r} is not supported; allowed: {', '.join(g.OBS_IMPLS)}")
        self.obs_impl = obs_impl
        if int(max_steps_in_episode) < 1:
            raise ValueError(f"max_steps_in_episode must be >= 1, got {max_steps_in_episode}")
        self.obs_mode = obs_mode
        self._max_steps = int(max_steps_in_episode)
        grid0, where = g.parse_map(self.MAP, self.LEGEND)
        self.height, self.width = grid0.shape
        self._grid0_np = grid0
        self._where = where
        self.start_pos = tuple(where[self.START_CHAR][0])

    # ------------------------------------------------------------------------------------ gymnax API
    @property
    def default_params(self) -> EnvParams:
        """EnvParams with this env's episode step budget."""
        return EnvParams(max_steps_in_episode=self._max_steps)

    @property
    def num_actions(self) -> int:
        """Size of the discrete action set."""
        return self.NUM_ACTIONS

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        """Discrete action space (6 actions, 8 with extinguish / rescue)."""
        return spaces.Discrete(self.NUM_ACTIONS)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        """Box of the observation (one-hot planes, or MiniGrid's 3-channel encoding)."""
        if self.obs_mode == "minigrid":
            return spaces.Box(0, 255, (self.height, self.width, 3), jnp.uint8)
        c = len(self.OBS_TILES) + 5 + len(self.OBS_CARRIED)
        return spaces.Box(0, 1, (self.height, self.width, c), jnp.uint8)

    def state_space(self, params: EnvParams | None = None) -> spaces.Dict:
        """Dict space of the GridState fields."""
        return spaces.Dict(
            {
                "agent_pos": spaces.Box(0, max(self.height, self.width) - 1, (2,), jnp.int32),
                "agent_dir": spaces.Discrete(4),
                "carrying": spaces.Discrete(g.NUM_TILES),
                "grid": spaces.Box(0, g.NUM_TILES - 1, (self.height, self.width), jnp.int8),
                "time": spaces.Discrete(self._max_steps + 1),
                "terminated": spaces.Discrete(2),
            }
        )

    @property
    def onehot_channels(self) -> tuple[str, ...]:
        """Names of the ``onehot`` observation channels, in order."""
        return g.onehot_channel_names(self.OBS_TILES, self.OBS_CARRIED)

    def get_obs(self, state: g.GridState, params: Any = None, key: Any = None) -> jax.Array:
        """Observation of ``state`` in this env's ``obs_mode``."""
        if self.obs_mode == "minigrid":
            return g.obs_minigrid(state, self.minigrid_encoding)
        return g.obs_onehot(state, self.OBS_TILES, self.OBS_CARRIED, self.obs_impl)

    def is_terminated(self, state: g.GridState, params: EnvParams) -> jax.Array:
        """Whether the episode ended in ``state`` (goal, lava, whole task)."""
        return state.terminated

    @partial(jax.jit, static_argnames=("self",))
    def step(
        self, key: jax.Array, state: g.GridState, action: Any, params: EnvParams | None = None
    ) -> tuple[jax.Array, g.GridState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """gymnax 1.0's auto-resetting step, computing the observation once, of the state returned.

        Same outputs as ``Environment.step`` (obs, state, reward, terminated, truncated, info with
        ``terminated``, ``truncated``, ``final_observation``). Two costs of gymnax's generic version are
        avoided, with the same distribution of outcomes: it computes the stepped and the reset
        observation and selects between them (here: select the state, observe once), and it draws the
        reset with a full ``reset_env`` behind a key split (here: the start state is a constant and only
        its heading is random, ``hashed_heading(key)``; the deterministic ``step_env`` needs no key of
        its own, see ``DETERMINISTIC_STEP``). ``final_observation`` is only computed when a caller uses
        it (XLA drops it otherwise).
        """
        if params is None:
            params = self.default_params
        if self.DETERMINISTIC_STEP:
            key_step = key_reset = key
        else:
            key_step, key_reset = jax.random.split(key)
        obs_st, state_st, reward, terminated, info = self.step_env(key_step, state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = jnp.logical_or(terminated, truncated)
        state_re = self.initial_state(key_reset, heading=hashed_heading(key_reset))
        state = jax.tree.map(lambda x, y: jax.lax.select(done, x, y), state_re, state_st)
        info = {**info, "terminated": terminated, "truncated": truncated, "final_observation": obs_st}
        return self.get_obs(state), state, reward, terminated, truncated, info

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, g.GridState]:
        """The map's start state (random heading) and its observation."""
        state = self.initial_state(key)
        return self.get_obs(state), state

    def step_env(
        self, key: jax.Array, state: g.GridState, action: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, g.GridState, jax.Array, jax.Array, dict[str, Any]]:
        """One step without auto-reset: (obs, state, reward, terminated, info)."""
        state = g.apply_action(state, action, consume_key=self.CONSUME_KEY)
        state = state.replace(time=state.time + 1)
        terminated, success = self._outcome(state)
        reward = jnp.where(success, g.success_reward(state.time, params.max_steps_in_episode), 0.0)
        state = state.replace(terminated=terminated)
        return self.get_obs(state), state, reward, terminated, {}

    # ------------------------------------------------------------------------------- map helpers
    def initial_state(self, key: jax.Array, heading: jax.Array | None = None) -> g.GridState:
        """The map's start state with a uniformly random heading (``random_heading(key)`` unless given)."""
        return g.GridState(
            time=jnp.int32(0),
            agent_pos=jnp.asarray(self.start_pos, jnp.int32),
            agent_dir=random_heading(key) if heading is None else jnp.asarray(heading, jnp.int32),
            carrying=jnp.int32(g.EMPTY),
            grid=jnp.asarray(self._grid0_np),
            terminated=jnp.bool_(False),
        )

    def cells(self, char: str) -> list[tuple[int, int]]:
        """(x, y) cells of a map character."""
        return list(self._where.get(char, []))

    def count(self, state: g.GridState, tile: int) -> jax.Array:
        """How many cells hold ``tile``."""
        return jnp.sum(state.grid == tile)

    def _outcome(self, state: g.GridState) -> tuple[jax.Array, jax.Array]:
        """(terminated, success) of the state just reached; success pays 1 - 0.9 t / T."""
        raise NotImplementedError

    def labels(self, state: g.GridState, params: Any = None) -> jax.Array:
        """bool[P]: which propositions hold in ``state`` (maps implement this)."""
        raise NotImplementedError

    def reset_to_props(self, key: jax.Array, params: Any, seen: jax.Array) -> tuple[jax.Array, g.GridState]:
        """Hand-built start of the DAG node reached after the propositions ``seen`` (maps implement this)."""
        raise NotImplementedError

    # Convenience for hand-built starts.
    @staticmethod
    def _pick(conds_values: list[tuple[jax.Array, Any]], default: Any) -> jax.Array:
        """First value whose condition holds (priority order), else ``default``; jnp.where chain."""
        out = jnp.asarray(default)
        for cond, val in reversed(conds_values):
            out = jnp.where(cond, jnp.asarray(val), out)
        return out


def as_seen(seen: Any, n: int) -> jax.Array:
    """bool[n] from a mask; host-side shape check with a clear error."""
    seen = jnp.asarray(seen, bool)
    if seen.shape != (n,):
        raise ValueError(f"seen must be bool[{n}] (one flag per proposition), got shape {seen.shape}")
    return seen

