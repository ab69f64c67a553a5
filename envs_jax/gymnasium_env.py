"""Gymnasium's stateful API over a functional labelled env: ``gymnasium.make("lsts/DoorKey-v0")``.

``import envs_jax`` registers the ids (``envs_jax.registry.register_gymnasium``) without importing this
module; the entry point :func:`make_gymnasium` builds the env on ``gymnasium.make``, whose keyword arguments
are the env's constructor options (``gymnasium.make("lsts/DoorKey-v0", obs_mode="minigrid")``).

Why not gymnax's ``GymnaxToGymWrapper``: its ``step`` auto-resets (the observation after a terminal step
already belongs to the next episode, which Gymnasium's wrappers and vector envs do not expect), it returns
jax arrays where Gymnasium's checker expects numpy arrays and Python scalars, and it writes its render modes
into the metadata dict that every ``gymnasium.Env`` shares. :class:`GymnasiumEnv` instead calls the
functional ``reset_env`` / ``step_env`` (jitted once) with explicit jax keys drawn from Gymnasium's seeding,
truncates at ``params.max_steps_in_episode`` (gymnax's ``is_truncated``) and leaves resets to the caller.
``info["labels"]`` (bool[P], ``env.propositions`` order) says which propositions hold after each reset
and step.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

from envs_jax.gymnax_api import spaces

gymnax_space_to_gym_space = spaces.gymnax_space_to_gym_space


class GymnasiumEnv(gymnasium.Env):
    """A gymnax-style env (``reset_env``, ``step_env``, ``action_space``, ``observation_space``) as a
    ``gymnasium.Env``. ``render_mode="rgb_array"`` draws gridworld and Nav states."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(self, env: Any, params: Any = None, render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.env = env
        self.params = env.default_params if params is None else params
        self.render_mode = render_mode
        self.action_space = gymnax_space_to_gym_space(env.action_space(self.params))
        self.observation_space = gymnax_space_to_gym_space(env.observation_space(self.params))
        self._key: jax.Array | None = None
        self._state: Any = None
        labels = getattr(env, "labels", None) or (lambda state, params: jnp.zeros((0,), bool))

        def reset(key, params):
            obs, state = env.reset_env(key, params)
            return obs, state, labels(state, params)

        def step(key, state, action, params):
            obs, state, reward, terminated, _ = env.step_env(key, state, action, params)
            truncated = env.is_truncated(state, params) & ~terminated
            return obs, state, reward, terminated, truncated, labels(state, params)

        self._reset, self._step = jax.jit(reset), jax.jit(step)

    @property
    def propositions(self) -> tuple[str, ...]:
        """The wrapped env's atomic propositions, in the order of ``info["labels"]``."""
        return tuple(getattr(self.env, "propositions", ()))

    def _next_key(self) -> jax.Array:
        if self._key is None:  # never seeded: Gymnasium's (random) np_random picks the jax key
            self._key = jax.random.PRNGKey(int(self.np_random.integers(2**31 - 1)))
        self._key, key = jax.random.split(self._key)
        return key

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """A new episode; ``seed`` fixes the jax key stream (and Gymnasium's ``np_random``)."""
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        obs, self._state, labels = self._reset(self._next_key(), self.params)
        return np.asarray(obs), {"labels": np.asarray(labels)}

    def step(self, action: Any):
        """(obs, reward, terminated, truncated, info); call ``reset`` after either flag, as Gymnasium does."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        obs, self._state, reward, terminated, truncated, labels = self._step(
            self._next_key(), self._state, jnp.asarray(action), self.params
        )
        return np.asarray(obs), float(reward), bool(terminated), bool(truncated), {"labels": np.asarray(labels)}

    def render(self) -> np.ndarray | None:
        """uint8 [H, W, 3] picture of the current state with ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None or self._state is None:
            return None
        return rgb_array(self.env, self._state, self.params)


def rgb_array(env: Any, state: Any, params: Any = None) -> np.ndarray:
    """uint8 [H, W, 3] picture of one state of a gridworld, a Nav arena, or an env with ``render(state,
    params)``."""
    from envs_jax.gridworld.base import GridEnv

    if isinstance(env, GridEnv):
        from envs_jax.gridworld.render import render

        return render(state, params)
    from envs_jax.nav.nav import Nav

    if isinstance(env, Nav):
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        from envs_jax.nav.render import render_topdown

        fig, ax = plt.subplots(figsize=(3, 3), dpi=80)
        render_topdown(env, state, ax)
        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        plt.close(fig)
        return img
    if hasattr(env, "render"):
        return np.asarray(env.render(state, params))
    raise ValueError(f"{type(env).__name__} has no picture: rgb_array draws gridworlds, Nav or envs with render()")


def make_gymnasium(name: str, render_mode: str | None = None, **options: Any) -> GymnasiumEnv:
    """Gymnasium's entry point: ``envs_jax.make(name, **options)`` behind :class:`GymnasiumEnv`."""
    from envs_jax.registry import make

    env, params = make(name, **options)
    return GymnasiumEnv(env, params, render_mode=render_mode)
