"""gymnax's environment API (``environment`` and ``spaces``) without importing all of gymnax.

``import gymnax`` (and so ``from gymnax.environments import environment``) runs gymnax's package
``__init__``, which imports every bundled environment; its Pong imports seaborn and scipy.stats for
rendering. That is 2 s of every CPU run's start, and the envs here need only the two self-contained modules
that define the API: ``gymnax/environments/environment.py`` (``Environment``, ``EnvState``, ``EnvParams``)
and ``gymnax/environments/spaces.py``. This module loads those two files from the installed gymnax under
their own names, so they are the very modules a later ``import gymnax`` uses (it finds them in
``sys.modules``): the envs' classes are ``gymnax.environments.environment.Environment`` subclasses either
way, and ``gymnax.make`` and its wrappers work as before. Where gymnax is imported already, or its files
cannot be loaded this way (another layout), the normal import is used.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from types import ModuleType

#: The gymnax modules the envs use, loaded by :func:`load` without gymnax's package import.
PARTS = ("environment", "spaces")


def _load_file(name: str, path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def load(part: str) -> ModuleType:
    """``gymnax.environments.<part>`` (one of :data:`PARTS`), from ``sys.modules`` when it is there, else
    loaded from its file without running gymnax's package ``__init__``."""
    if part not in PARTS:
        raise ValueError(f"part must be one of {', '.join(PARTS)}, got {part!r}")
    name = f"gymnax.environments.{part}"
    if name in sys.modules:
        return sys.modules[name]
    if "gymnax" not in sys.modules:
        try:
            spec = importlib.util.find_spec("gymnax")  # finds the package without running it
            if spec is not None and spec.origin:
                path = os.path.join(os.path.dirname(spec.origin), "environments", f"{part}.py")
                if os.path.isfile(path):
                    return _load_file(name, path)
        except Exception:  # noqa: BLE001 - any surprise: the normal import below
            pass
    return importlib.import_module(name)


environment = load("environment")
spaces = load("spaces")
