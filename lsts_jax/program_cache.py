"""Traced programs kept on disk, so a warm start skips Python tracing as XLA's cache skips the compile.

XLA's persistent cache (:mod:`lsts_jax.compile_cache`) stores compiled programs, but JAX still traces and
lowers the whole curriculum in Python before it can look one up: on a 2-core CPU 5-6 s of the main job's
8-9 s warm compile. This cache stores the traced program itself (a ``jax.export.Exported``: StableHLO and
its signature) under a key of everything that could change it (see :func:`program_key`); a warm start loads
it, wraps it in a tiny ``jit`` and hands that to XLA, whose cache then has the compiled program.

It is on wherever the compilation cache is on (``compile_cache.enable``), in ``<that directory>-programs``;
``LSTS_PROGRAM_CACHE=0`` turns only it off (a test that monkeypatches library functions should).
A key that misses, a program that cannot be exported (a platform-specific custom call) or a file that cannot
be read falls back to the normal trace: the cache can make a start faster, never wrong or failing. The key
includes a digest of this package's and ``envs_jax``'s sources, so editing either retraces.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import inspect
import json
import os
import pickle
import sys
from collections.abc import Callable, Mapping
from typing import Any

import jax

#: Packages whose versions enter every key (they shape the traced program).
KEY_PACKAGES = ("jax", "jaxlib", "flax", "optax", "chex", "gymnax", "brax", "mujoco", "mujoco-mjx")
_dir: str | None = None
_digests: dict[str, str] = {}


#: ``LSTS_PROGRAM_CACHE=0`` keeps the traced-program cache off while XLA's cache stays on.
ENV_VAR = "LSTS_PROGRAM_CACHE"


def set_directory(path: str | None) -> None:
    """Where programs are kept (None: the cache is off). ``compile_cache.enable`` calls this; the
    environment variable ``LSTS_PROGRAM_CACHE=0`` overrides it."""
    global _dir
    off = os.environ.get(ENV_VAR, "").strip().lower() in ("0", "off", "false", "no", "none")
    _dir = None if off else path


def directory() -> str | None:
    """The directory in use, or None when the cache is off."""
    return _dir


def _tree_digest(root: str) -> str:
    if root not in _digests:
        h = hashlib.sha256()
        for base, dirs, files in sorted(os.walk(root)):
            dirs.sort()
            for name in sorted(files):
                if name.endswith(".py"):
                    path = os.path.join(base, name)
                    h.update(os.path.relpath(path, root).encode())
                    with open(path, "rb") as f:
                        h.update(f.read())
        _digests[root] = h.hexdigest()
    return _digests[root]


def source_digest(*objects: Any) -> str:
    """Digest of the ``lsts_jax`` and ``envs_jax`` sources and of the source files defining ``objects``
    (a user's own env class, say), so that changed code never reuses a program traced from the old."""
    import envs_jax

    roots = [os.path.dirname(os.path.abspath(__file__)), os.path.dirname(os.path.abspath(envs_jax.__file__))]
    parts = [_tree_digest(r) for r in roots]
    for path in sorted(_source_files(objects)):
        if not any(path.startswith(r + os.sep) for r in roots):
            with open(path, "rb") as f:
                parts.append(hashlib.sha256(f.read()).hexdigest())
    return hashlib.sha256("".join(parts).encode()).hexdigest()


def _source_files(objects: tuple[Any, ...]) -> set[str]:
    """The files defining each object's class (its MRO) and the callables among its attributes, following
    wrapped objects (``env.env``) two levels down: a user's env, its labelling function, ..."""
    files: set[str] = set()

    def add_file(x: Any) -> None:
        try:
            path = inspect.getsourcefile(x)
        except TypeError:
            path = None
        if path:
            files.add(os.path.abspath(path))

    def visit(o: Any, depth: int) -> None:
        for cls in type(o).__mro__:
            add_file(cls)
        for v in getattr(o, "__dict__", {}).values():
            if inspect.isfunction(v) or inspect.ismethod(v) or inspect.isclass(v):
                add_file(v)
            elif depth < 2 and hasattr(v, "__dict__") and not callable(v):
                visit(v, depth + 1)

    for obj in objects:
        if obj is not None:
            visit(obj, 0)
    return files


def _versions() -> dict[str, str]:
    out = {}
    for name in KEY_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = ""
    return out


def fingerprint(obj: Any) -> str:
    """Digest of an object's plain attributes (numbers, strings, tuples, numpy arrays; recursively one level
    into objects it wraps), e.g. an env's constructor options that its class alone does not tell."""
    import numpy as np

    h = hashlib.sha256()

    def add(o: Any, depth: int) -> None:
        h.update(type(o).__qualname__.encode())
        for k, v in sorted(getattr(o, "__dict__", {}).items()):
            h.update(k.encode())
            if isinstance(v, (bool, int, float, str, type(None))):
                h.update(repr(v).encode())
            elif isinstance(v, (tuple, list)) and all(isinstance(x, (bool, int, float, str)) for x in v):
                h.update(repr(v).encode())
            elif isinstance(v, np.ndarray):
                h.update(v.tobytes() + str(v.shape).encode())
            elif depth < 2 and hasattr(v, "__dict__") and not callable(v):
                add(v, depth + 1)

    if obj is not None:
        add(obj, 0)
    return h.hexdigest()


def program_key(name: str, parts: Mapping[str, Any], args: Any, *objects: Any) -> str:
    """A key of everything that shapes the traced program: ``name`` (which program), ``parts`` (the
    config, env, spec, seed count, ...), the shapes and dtypes of ``args``, the sources (``source_digest``
    of ``objects``), the package versions, the backend and JAX's numerics flags."""
    avals = [(tuple(x.shape), str(x.dtype)) for x in jax.tree.leaves(args)]
    material = {
        "name": name, "parts": parts, "avals": avals, "tree": str(jax.tree.structure(args)),
        "sources": source_digest(*objects), "versions": _versions(), "python": sys.version_info[:2],
        "backend": jax.default_backend(), "devices": [d.device_kind for d in jax.local_devices()[:1]],
        "x64": bool(jax.config.jax_enable_x64), "precision": str(jax.config.jax_default_matmul_precision),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    return hashlib.sha256(json.dumps(material, sort_keys=True, default=str).encode()).hexdigest()[:32]


def lower_cached(fn: Callable[..., Any], args: Any, key: str) -> tuple[Any, bool]:
    """``jax.jit(fn)`` lowered for ``args`` (arrays or ``ShapeDtypeStruct``s, one positional argument): from
    the stored program of ``key`` when there is one (returns ``(lowered, True)``), else traced now and stored
    (``(lowered, False)``). With the cache off, a plain ``jit(fn).lower(args)``. Compile it with
    ``compile_cache.compiler_options()``, as :func:`compile_cached` does."""
    shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), args)
    if _dir is None:
        return jax.jit(fn).lower(args), False
    path = os.path.join(_dir, f"{key}.pkl")
    if os.path.exists(path):
        try:
            with open(path, "rb") as f:
                exported = pickle.load(f)
            return jax.jit(exported.call).lower(shapes), True
        except Exception:  # noqa: BLE001 - an unreadable or foreign file: trace again (and replace it)
            pass
    try:
        exported = jax.export.export(jax.jit(fn))(shapes)
    except Exception:  # noqa: BLE001 - not exportable (e.g. a custom call): the normal path
        return jax.jit(fn).lower(args), False
    lowered = jax.jit(exported.call).lower(shapes)
    _store(path, exported)
    return lowered, False


def compile_cached(fn: Callable[..., Any], args: Any, key: str) -> tuple[Any, bool]:
    """:func:`lower_cached`'s program compiled with the run's compiler options: ``(compiled, hit)``."""
    from lsts_jax.compile_cache import compiler_options

    lowered, hit = lower_cached(fn, args, key)
    return lowered.compile(compiler_options()), hit


def _store(path: str, exported: Any) -> None:
    """Pickle ``exported`` atomically (its VJP builder, a local function, is dropped: runs never
    differentiate a whole program); a directory that cannot be written is skipped."""
    from lsts_jax.rundir import atomic_write_bytes

    names = {f.name for f in dataclasses.fields(exported)}
    slim = dataclasses.replace(exported, **{k: None for k in ("_get_vjp",) if k in names})
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        atomic_write_bytes(path, pickle.dumps(slim))
    except Exception:  # noqa: BLE001 - a full disk, a read-only cache or an unpicklable program: the run goes on
        pass


def entries(path: str | None = None) -> int:
    """How many programs the cache at ``path`` (default: the one in use) holds."""
    path = _dir if path is None else path
    if not path or not os.path.isdir(path):
        return 0
    return sum(1 for name in os.listdir(path) if name.endswith(".pkl"))
