"""Traced chunk programs on disk, so that a later process running the same study skips tracing.

Tracing and lowering the closed loop is Python work (seconds for a study's chunk program) that
XLA's persistent compilation cache cannot hold: it caches the compiled executable of a lowered
program, so every invocation still traces the loop to find out which program it is.
``jax.export`` serialises the lowered program itself (StableHLO with its argument and result
structure); :class:`ProgramCache` keeps it under a key of everything the program depends on,
and a later process deserialises it and hands it to XLA instead of tracing.

The key (:meth:`ProgramCache.key`) covers: the caller's ``closure`` (every value the traced
function closes over, fingerprinted by :func:`fingerprint`), the argument shapes, dtypes and
pytree structure, the source of every module of this package (the traced code), the jax and
jaxlib versions, the x64 flag and the platform.  A changed configuration or a changed line of
code is another key, so a stale program is never loaded.  An unreadable or corrupt file counts
as absent (the program is traced and written again).  Writes are atomic (a temporary file,
then ``os.replace``), so concurrent processes never read half a program.

Both the first and every later process run the deserialised program (``exported.call``), so
the results do not depend on whether the program was traced in this process or loaded; it
equals the directly traced program's bit for bit (``tests/test_batch.py``).
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import json
import os
import tempfile
from functools import lru_cache
from pathlib import Path

import jax
import numpy as np

#: Format of the files (part of the key: a new format never reads an old file).
FORMAT = 1


@lru_cache(maxsize=None)
def package_source_hash() -> str:
    """SHA-256 over the path and text of every ``.py`` file of the ``eabs_jax`` package."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def fingerprint(*values) -> str:
    """SHA-256 of pytrees of arrays and Python scalars (structure, dtypes, shapes, bytes; other
    leaves by ``repr``)."""
    digest = hashlib.sha256()
    for value in values:
        leaves, treedef = jax.tree_util.tree_flatten(value)
        digest.update(str(treedef).encode())
        for leaf in leaves:
            if isinstance(leaf, (np.ndarray, jax.Array, np.generic)):
                array = np.asarray(leaf)
                digest.update(f"{array.dtype.str}{array.shape}".encode())
                digest.update(np.ascontiguousarray(array).tobytes())
            else:
                digest.update(f"{type(leaf).__name__}:{leaf!r}".encode())
    return digest.hexdigest()


def _namedtuple_types(treedef, found: set) -> set:
    """The NamedTuple node types of a pytree structure (they need a serialisation name)."""
    node = treedef.node_data()
    if node is not None and isinstance(node[0], type) and issubclass(node[0], tuple) \
            and hasattr(node[0], "_fields"):
        found.add(node[0])
    for child in treedef.children():
        _namedtuple_types(child, found)
    return found


_REGISTERED: dict = {}


def _register(name: str, cls=None) -> None:
    """Register NamedTuple ``cls`` (or the class that ``name`` = ``module:qualname`` names) for
    ``jax.export`` serialisation under ``name`` (once per process)."""
    if name in _REGISTERED:
        return
    if cls is None:
        module, _, qualname = name.partition(":")
        cls = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
    try:
        jax.export.register_namedtuple_serialization(cls, serialized_name=name)
    except ValueError:       # registered under this name by another path of this process
        pass
    _REGISTERED[name] = cls


class ProgramCache:
    """A folder of exported programs (``<key>.bin`` and ``<key>.json``)."""

    def __init__(self, directory):
        self.directory = Path(directory)

    def key(self, closure: str, args) -> str:
        """The key of the program of a function whose closure fingerprints to ``closure``,
        traced at the shapes and dtypes of ``args``."""
        avals = jax.tree_util.tree_map(lambda x: (np.dtype(x.dtype).str, tuple(x.shape)), args)
        backend = jax.devices()[0]
        return fingerprint(FORMAT, closure, str(jax.tree_util.tree_structure(args)), avals,
                           package_source_hash(), jax.__version__,
                           importlib.metadata.version("jaxlib"), str(jax.config.jax_enable_x64),
                           backend.platform, getattr(backend, "device_kind", ""))

    def load(self, key: str):
        """The ``jax.export.Exported`` stored under ``key``, or None (absent or unreadable)."""
        blob, meta = self.directory / f"{key}.bin", self.directory / f"{key}.json"
        try:
            for name in json.loads(meta.read_text())["namedtuples"]:
                _register(name)
            return jax.export.deserialize(bytearray(blob.read_bytes()))
        except Exception:    # absent, partial or from another environment: trace again
            return None

    def save(self, key: str, exported) -> str | None:
        """Store ``exported`` under ``key`` (atomically); returns None, or why nothing was
        stored (e.g. the ``flatbuffers`` package missing), in which case the caller simply
        runs the program it traced."""
        try:
            names = []
            for cls in _namedtuple_types(exported.in_tree, set()) | _namedtuple_types(
                    exported.out_tree, set()):
                name = f"{cls.__module__}:{cls.__qualname__}"
                _register(name, cls)
                names.append(name)
            blob = exported.serialize()
        except (ImportError, ValueError) as error:
            return f"not serialisable: {error}"
        self.directory.mkdir(parents=True, exist_ok=True)
        meta = json.dumps({"format": FORMAT, "namedtuples": sorted(names),
                           "jax": jax.__version__})
        for suffix, data in ((".bin", bytes(blob)), (".json", meta.encode())):
            fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=f".{key}", suffix=suffix)
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
            os.replace(tmp, self.directory / f"{key}{suffix}")
        return None
