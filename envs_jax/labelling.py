"""Bring your own environment: any gymnax env plus a pure labelling function becomes a labelled env.

A curriculum needs from an environment only the gymnax functional API (``reset_env``, ``step_env``,
``num_actions``, ``default_params``) and the two members of ``envs_jax.core.LabelledEnv``:
``propositions`` and ``labels(state, params) -> bool[P]``. :func:`labelled` adds the two to an existing
gymnax environment (a stock one such as ``gymnax.make("MountainCar-v0")``, a navix or a custom one)
without touching its dynamics, so it trains with every algorithm of ``lsts_jax`` that takes discrete
actions. Labels are predicates of the current state only (not of the history), as the edge tasks expect.

    env, params = gymnax.make("MountainCar-v0")
    env = labelled(env, ("left", "right"), lambda s, p: jnp.stack([s.position < -0.9, s.position > 0.2]),
                   default_spec="left ; right")
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from envs_jax.gymnax_api import environment

_ATOM = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")

LabelsFn = Callable[[Any, Any], jax.Array]
ResetToPropsFn = Callable[[jax.Array, Any, jax.Array], tuple[Any, Any]]


class LabelledGymnaxEnv(environment.Environment):
    """A gymnax environment with ``propositions`` and ``labels``; everything else is the wrapped env's.

    ``step`` and ``reset`` are gymnax's own (auto-reset, truncation at ``max_steps_in_episode``) on top of
    the wrapped ``step_env`` / ``reset_env``; unknown attributes are looked up on the wrapped env.
    """

    def __init__(
        self, env: Any, propositions: tuple[str, ...], labels_fn: LabelsFn, default_spec: str | None = None
    ):
        super().__init__()
        self.env = env
        self.propositions = propositions
        self.default_spec = default_spec
        self._labels_fn = labels_fn

    def labels(self, state: Any, params: Any = None) -> jax.Array:
        """bool[P]: which propositions hold in ``state`` (the labelling function's value)."""
        return jnp.asarray(self._labels_fn(state, self.default_params if params is None else params))

    # ---- the wrapped env's gymnax API ---------------------------------------------------------------
    @property
    def default_params(self) -> Any:
        """The wrapped env's default params."""
        return self.env.default_params

    @property
    def num_actions(self) -> int:
        """Size of the discrete action set (the wrapped env's ``num_actions``, or its Discrete space's n)."""
        n = getattr(self.env, "num_actions", None)
        if n is None:
            n = getattr(self.env.action_space(self.default_params), "n", None)
        if n is None:
            raise ValueError(f"{self.name} has no discrete action set (num_actions); the PPO learners need one")
        return int(n)

    @property
    def name(self) -> str:
        """The wrapped env's name."""
        return getattr(self.env, "name", type(self.env).__name__)

    def reset_env(self, key: jax.Array, params: Any) -> tuple[Any, Any]:
        """The wrapped env's reset: (obs, state)."""
        return self.env.reset_env(key, params)

    def step_env(self, key: jax.Array, state: Any, action: Any, params: Any):
        """The wrapped env's step without auto-reset: (obs, state, reward, terminated, info)."""
        return self.env.step_env(key, state, action, params)

    def get_obs(self, *args: Any, **kwargs: Any) -> Any:
        """The wrapped env's observation (its own ``get_obs`` signature)."""
        return self.env.get_obs(*args, **kwargs)

    def is_terminated(self, state: Any, params: Any) -> jax.Array:
        """The wrapped env's termination test."""
        return self.env.is_terminated(state, params)

    def is_truncated(self, state: Any, params: Any) -> jax.Array:
        """The wrapped env's time limit."""
        return self.env.is_truncated(state, params)

    def action_space(self, params: Any = None) -> Any:
        """The wrapped env's action space."""
        return self.env.action_space(params)

    def observation_space(self, params: Any = None) -> Any:
        """The wrapped env's observation space."""
        return self.env.observation_space(params)

    def state_space(self, params: Any = None) -> Any:
        """The wrapped env's state space."""
        return self.env.state_space(params)

    def __getattr__(self, name: str) -> Any:
        if name == "env":  # not set yet (during copy / unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.env, name)


class _NodeStartLabelledEnv(LabelledGymnaxEnv):
    """A labelled env with hand-built node starts (``envs_jax.core.NodeStartEnv``, ``task.start=reset``)."""

    def __init__(self, env: Any, propositions, labels_fn, default_spec, reset_to_props: ResetToPropsFn):
        super().__init__(env, propositions, labels_fn, default_spec)
        self._reset_to_props = reset_to_props

    def reset_to_props(self, key: jax.Array, params: Any, seen: jax.Array) -> tuple[Any, Any]:
        """(obs, state) of a typical state reached after the propositions in ``seen`` (bool[P])."""
        return self._reset_to_props(key, params, seen)


def _check_propositions(propositions: Sequence[str]) -> tuple[str, ...]:
    if isinstance(propositions, str) or not isinstance(propositions, Sequence) or not propositions:
        raise ValueError(f"propositions must be a non-empty sequence of names, got {propositions!r}")
    props = tuple(propositions)
    bad = [p for p in props if not isinstance(p, str) or not _ATOM.match(p)]
    if bad:
        raise ValueError(f"propositions must be spec atoms ([A-Za-z_][A-Za-z0-9_]*), got {bad!r}")
    if len(set(props)) != len(props):
        raise ValueError(f"propositions must be distinct, got {props!r}")
    return props


def labelled(
    env: Any,
    propositions: Sequence[str],
    labels_fn: LabelsFn,
    default_spec: str | None = None,
    *,
    reset_to_props: ResetToPropsFn | None = None,
) -> LabelledGymnaxEnv:
    """``env`` (a gymnax ``Environment``) with atomic ``propositions`` and ``labels = labels_fn``.

    ``labels_fn(state, params) -> bool[P]`` (P = len(propositions), in that order) must be a pure, jittable
    function of the env's state; it is checked once here, abstractly (``jax.eval_shape`` on a reset state),
    so a wrong shape or dtype is a one-line ValueError now rather than a trace error later.
    ``default_spec``: the specification the CLI and ``lsts_jax.load_config`` use when none is given
    (atoms from ``propositions``; None: every caller must pass a spec). ``reset_to_props(key, params, seen)
    -> (obs, state)`` optionally supplies hand-built node starts (``task.start="reset"``).
    """
    if not all(callable(getattr(env, m, None)) for m in ("reset_env", "step_env")):
        raise ValueError(
            f"labelled needs a gymnax environment (reset_env / step_env), got {type(env).__name__}"
        )
    props = _check_propositions(propositions)
    if not callable(labels_fn):
        raise ValueError(f"labels_fn must be a function (state, params) -> bool[P], got {type(labels_fn).__name__}")
    if default_spec is not None and not isinstance(default_spec, str):
        raise ValueError(f"default_spec must be a string or None, got {type(default_spec).__name__}")
    if reset_to_props is None:
        out = LabelledGymnaxEnv(env, props, labels_fn, default_spec)
    else:
        out = _NodeStartLabelledEnv(env, props, labels_fn, default_spec, reset_to_props)
    params = env.default_params
    shape = jax.eval_shape(lambda k: out.labels(env.reset_env(k, params)[1], params), jax.random.PRNGKey(0))
    if shape.shape != (len(props),) or shape.dtype != jnp.bool_:
        raise ValueError(
            f"labels_fn must return bool[{len(props)}] (one flag per proposition), "
            f"got {shape.dtype}[{', '.join(map(str, shape.shape))}]"
        )
    return out
