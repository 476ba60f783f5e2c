"""JAX's persistent compilation cache for the command line.

``eabs`` switches it on at start-up (:func:`enable_compilation_cache`), in
``~/.cache/eabs-jax/xla`` unless ``JAX_COMPILATION_CACHE_DIR`` or ``EABS_XLA_CACHE_DIR``
(``off`` switches it off) say otherwise: a second invocation of the same study loads its
compiled loop instead of compiling it again.  The cache returns the executable of an identical
program, so results are unchanged.

Beside it, :func:`program_cache` keeps the traced chunk programs of Monte-Carlo studies
(:mod:`eabs_jax.batch.program_cache`) in ``eabs-programs/`` of that folder, or in
``EABS_PROGRAM_CACHE_DIR`` (``off`` switches it off): with both, a second invocation neither
traces nor compiles its loop.
"""
from __future__ import annotations

import os
from pathlib import Path


def compilation_cache_dir() -> Path | None:
    """The persistent XLA compilation cache of the command line: ``JAX_COMPILATION_CACHE_DIR``
    when set, else ``EABS_XLA_CACHE_DIR`` (``off`` switches it off), else
    ``~/.cache/eabs-jax/xla``."""
    env = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if env:
        return Path(env)
    env = os.environ.get("EABS_XLA_CACHE_DIR")
    if env is not None:
        return None if _off(env) else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "eabs-jax" / "xla"


def _off(value: str) -> bool:
    return value.strip().lower() in ("off", "0", "none", "")


def program_cache():
    """The :class:`eabs_jax.batch.program_cache.ProgramCache` of the studies: in
    ``EABS_PROGRAM_CACHE_DIR`` when set (``off``: None), else in ``eabs-programs/`` of JAX's
    persistent compilation cache folder when one is set (``jax_compilation_cache_dir``), else
    None (every invocation traces)."""
    import jax

    from eabs_jax.batch.program_cache import ProgramCache

    env = os.environ.get("EABS_PROGRAM_CACHE_DIR")
    if env is not None:
        return None if _off(env) else ProgramCache(env)
    xla = jax.config.jax_compilation_cache_dir
    return ProgramCache(Path(xla) / "eabs-programs") if xla else None


#: Environment variables that name a cache folder of the command line.
CACHE_FOLDER_VARIABLES = ("EABS_CACHE_DIR", "EABS_XLA_CACHE_DIR", "EABS_PROGRAM_CACHE_DIR",
                          "JAX_COMPILATION_CACHE_DIR")


def check_cache_folders() -> None:
    """ValueError naming the variable when a cache folder variable names something that
    exists and is not a folder (checked before any command runs)."""
    for name in CACHE_FOLDER_VARIABLES:
        value = os.environ.get(name)
        if value and not _off(value) and Path(value).exists() and not Path(value).is_dir():
            raise ValueError(f"{name}={value!r} names a file, not a folder: point it at a "
                             f"folder (created if missing) or set {name}=off")


def enable_compilation_cache(min_compile_seconds: float = 1.0) -> Path | None:
    """Switch JAX's persistent compilation cache on at :func:`compilation_cache_dir` for the
    programs that take at least ``min_compile_seconds`` to compile; returns the folder."""
    import jax

    directory = compilation_cache_dir()
    if directory is not None:
        jax.config.update("jax_compilation_cache_dir", str(directory))
        if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
            jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_seconds)
    return directory
