"""On-disk cache of synthesised gains, keyed by everything the synthesis reads.

A study or command that asks for ``design = "theorem3"`` (say) synthesises the gains once per
parameter set and reuses the certified artifact afterwards.  The key is a sha256 over the
parameter fingerprint (every leaf of ``Params``, runway curves included), the factorisation,
the design, the ``fa_update`` law, the synthesis options and the package version, so a change
of any of them synthesises afresh.  Entries are ordinary gains artifacts
(``synthesis.save_gains``), re-checked by ``synthesis.load_gains`` when read; an unreadable
entry is synthesised again.  The LMIs are those of docs/method.md section 5.

Directory: ``$EABS_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/eabs-jax/gains`` (by default
``~/.cache/eabs-jax/gains``).  ``EABS_CACHE_DIR=off`` disables the cache.
"""
from __future__ import annotations

import hashlib
import json
import os
import uuid
from pathlib import Path


def cache_dir() -> Path | None:
    """The gains cache directory (None when ``EABS_CACHE_DIR=off``)."""
    env = os.environ.get("EABS_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("off", "0", "none", "") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "eabs-jax" / "gains"


def cache_key(params, factorization: str, design: str, fa_update: str, **options) -> str:
    """Hex sha256 of the gains' content inputs (see the module docstring)."""
    from eabs_jax.params import params_fingerprint
    from studies.cli import package_version

    inputs = {"params": params_fingerprint(params), "factorization": factorization,
              "design": design, "fa_update": fa_update, "version": package_version(),
              "options": {k: options[k] for k in sorted(options) if options[k] is not None}}
    return hashlib.sha256(json.dumps(inputs, sort_keys=True, default=repr).encode()).hexdigest()


def cached_design(params, factorization: str = "paper", design: str = "theorem3",
                  fa_update: str = "paper", polytope: dict | str | None = "robust",
                  **options) -> tuple:
    """``(GainSet, metadata, source)``: from the cache when present, else synthesised with
    ``synthesis.design_gains`` (its arguments, the same defaults) and stored.  ``source`` is
    the cache file or ``"synthesised"``."""
    from eabs_jax.closed_loop import design_polytope
    from synthesis import load_gains, save_gains

    if isinstance(polytope, str):
        polytope = design_polytope(polytope, params.m)
    options = {**options, "polytope": polytope}   # None (no box) keys as no option

    directory = cache_dir()
    path = None
    if directory is not None:
        path = directory / f"{cache_key(params, factorization, design, fa_update, **options)}.npz"
        if path.exists():
            try:
                gains, meta = load_gains(path, params=params, factorization=factorization)
                return gains, meta, str(path)
            except Exception:  # noqa: BLE001 - unreadable, truncated or stale: synthesise again
                pass
    result = _designed(params, factorization, design, fa_update, options)
    meta = None
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # a name of this process's own, then an atomic rename: concurrent runs that
            # synthesise the same entry never see each other's partial file
            own = path.with_name(f"{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.npz")
            meta = save_gains(own, result, params)
            os.replace(own, path)
        except OSError:
            path = None   # read-only home: run without the cache
    return result.gains, meta, str(path) if path is not None else "synthesised"


#: Designs of this process by the synthesis model's content (:func:`model_key`): parameter sets
#: whose scaled vertex data are identical (the paper factorisation's presets under a common
#: friction box ``mu_U``) share one synthesis.
_DESIGNS: dict = {}


def model_key(params, factorization: str, design: str, fa_update: str, options: dict) -> str:
    """Hex sha256 of what ``synthesis.design_gains`` reads: the scaled (polytope) model's arrays
    and the design options."""
    import dataclasses

    import numpy as np

    from synthesis.scaling import polytope_model

    M = polytope_model(params, factorization, options.get("polytope"))
    digest = hashlib.sha256(json.dumps({"design": design, "fa_update": fa_update,
                                        "options": {k: options[k] for k in sorted(options)}},
                                       sort_keys=True, default=repr).encode())
    for f in dataclasses.fields(M):
        value = getattr(M, f.name)
        leaves = dataclasses.astuple(value) if dataclasses.is_dataclass(value) else (value,)
        for leaf in leaves:
            digest.update(f.name.encode())
            digest.update(np.ascontiguousarray(leaf).tobytes() if isinstance(
                leaf, np.ndarray) else repr(leaf).encode())
    return digest.hexdigest()


def _designed(params, factorization, design, fa_update, options):
    """``design_gains``, once per model content in this process."""
    from synthesis import design_gains

    key = model_key(params, factorization, design, fa_update, options)
    if key not in _DESIGNS:
        _DESIGNS[key] = design_gains(params, factorization, design=design, fa_update=fa_update,
                                     **options)
    return _DESIGNS[key]
