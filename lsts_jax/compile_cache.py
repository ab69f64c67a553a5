"""XLA's persistent compilation cache, on by default for the command line and the host driver.

A curriculum compiles one large program (the rollout, the update and the teacher in one ``lax.while_loop``);
compiling it takes 10-60 s on a CPU, and the same command run again would compile it again. JAX can keep
compiled programs on disk keyed by the program, the backend and the compiler version, so an identical second
run only traces and lowers. The cache lives in the user's cache directory (``$XDG_CACHE_HOME/lsts-jax/xla``,
else ``~/.cache/lsts-jax/xla``). ``LSTS_COMPILATION_CACHE=0`` (or ``lsts ... --no-compile-cache``) turns it
off, ``LSTS_COMPILATION_CACHE=/some/dir`` moves it, and a cache the user configured for JAX already
(``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``) is left as it is. The traced programs themselves are
kept beside it (:mod:`lsts_jax.program_cache`, ``<cache>-programs``) under the same switch.

:func:`compiler_options` are the XLA options every program of a run is compiled with: on a CPU, LLVM's
optimisation level 1 instead of XLA's default 2, which cuts the main job's cold compile by about a quarter
and leaves its programs' speed as it was (the kernels that matter are XLA's own fusions and Eigen's
matmuls, not LLVM's late passes).
"""

from __future__ import annotations

import os

import jax

ENV_VAR = "LSTS_COMPILATION_CACHE"
_OFF = ("0", "off", "false", "no", "none")
#: ``LSTS_CPU_OPT_LEVEL=0..3`` sets the CPU's LLVM optimisation level; ``default`` leaves XLA's own (2).
OPT_LEVEL_VAR = "LSTS_CPU_OPT_LEVEL"
CPU_OPT_LEVEL = 1
_OPT_FLAG = "xla_backend_optimization_level"


def compiler_options(backend: str | None = None) -> dict[str, int]:
    """The ``compiler_options`` of ``Lowered.compile`` for a run's programs on ``backend`` (default: JAX's).

    On a CPU: ``{"xla_backend_optimization_level": 1}`` (:data:`OPT_LEVEL_VAR` sets another level), else
    nothing. A level that ``XLA_FLAGS`` sets already is the user's and stays. Raises ValueError (one line)
    for a level that is not 0-3 or ``default``.
    """
    if (backend or jax.default_backend()) != "cpu" or _OPT_FLAG in os.environ.get("XLA_FLAGS", ""):
        return {}
    value = os.environ.get(OPT_LEVEL_VAR, "").strip().lower()
    if value == "default":
        return {}
    if value and value not in ("0", "1", "2", "3"):
        raise ValueError(f"{OPT_LEVEL_VAR} must be one of 0, 1, 2, 3, default; got {value!r}")
    return {_OPT_FLAG: int(value) if value else CPU_OPT_LEVEL}


def default_cache_dir() -> str:
    """``$XDG_CACHE_HOME/lsts-jax/xla`` (``~/.cache`` when XDG_CACHE_HOME is unset)."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "lsts-jax", "xla")


def cache_dir_setting(enabled: bool = True) -> str | None:
    """The directory the cache should use, or None when it is off (``enabled=False`` or the env variable)."""
    if not enabled:
        return None
    value = os.environ.get(ENV_VAR, "").strip()
    if value.lower() in _OFF:
        return None
    return value or default_cache_dir()


def enable(enabled: bool = True) -> str | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir_setting` and return the directory in use.

    Programs that compile in under a second are not stored (they cost more to store than to compile). Where
    JAX already has a cache directory (set by the user), that one stays and is returned. With the cache off,
    nothing is changed and None is returned. An unusable directory disables the cache with no error: a run
    must never fail because its cache cannot be written.
    """
    from lsts_jax import program_cache

    current = jax.config.jax_compilation_cache_dir
    if current:
        program_cache.set_directory(current.rstrip("/") + "-programs" if enabled else None)
        return current
    path = cache_dir_setting(enabled)
    program_cache.set_directory(None if path is None else path.rstrip("/") + "-programs")
    if path is None:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        program_cache.set_directory(None)
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path


def entries(path: str | None) -> int:
    """How many compiled programs the cache at ``path`` holds (0 for None or a missing directory)."""
    if not path or not os.path.isdir(path):
        return 0
    return sum(1 for name in os.listdir(path) if name.endswith("-cache"))
