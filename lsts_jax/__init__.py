"""lsts-jax: logic-guided curriculum RL (LSTS) in pure JAX.

Data flows one way: spec text -> SpecGraph arrays -> (teacher, learner, env) inside one jitted loop ->
results on the host::

    import jax
    import lsts_jax as L

    env, env_params = L.make_env("doorkey")           # or "my_module:my_env" (envs_jax.registry.resolve)
    spec = L.parse_spec(env.default_spec)
    config = L.load_config("lsts", env="doorkey", preset="quick", overrides={"budget": 400_000})
    algo = L.make_algo("lsts", config, env, env_params, spec)
    final = jax.jit(jax.vmap(algo.run))(jax.random.split(jax.random.PRNGKey(0), 2))
    summary = L.train(algo, seeds=[0, 1], out="runs/quick", env_name="doorkey")
    saved = L.load_run("runs/quick")

The names are imported on first use, so ``import lsts_jax`` (and ``lsts --help``) loads no JAX.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: public name -> the module that defines it
_EXPORTS = {
    "parse_spec": "lsts_jax.spec",
    "SpecError": "lsts_jax.spec",
    "make_env": "envs_jax.registry",
    "load_config": "lsts_jax.config",
    "make_algo": "lsts_jax.algorithms",
    "Algorithm": "lsts_jax.algorithms",
    "train": "lsts_jax.driver",
    "load_run": "lsts_jax.playback",
}
_SOURCE_NAME = {"make_env": "resolve"}

__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'lsts_jax' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), _SOURCE_NAME.get(name, name))
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
