"""Gains artifact: one ``.npz`` (``allow_pickle=False``) with every gain, S, Q and the
certificate figures, plus JSON metadata, and a content hash checked on load."""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from eabs_jax.gains import GainSet
from eabs_jax.params import params_fingerprint

ARRAYS = ("S", "Q", "W1", "W2", "V2", "K")
FORMAT = "eabs-gains/1"


def _digest(arrays: dict, meta: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name], dtype=np.float64)
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()


def _versions() -> dict:
    import cvxpy
    import jax

    return {"jax": jax.__version__, "numpy": np.__version__, "cvxpy": cvxpy.__version__}


def save_gains(path, result, params, extra: dict | None = None) -> dict:
    """Write ``result`` (a ``DesignResult``) to ``path``; returns the metadata written.

    The file is written to a temporary name and renamed, so a crash never leaves a partial
    artifact; the caller has already had every theorem certified (``design_gains`` raises
    otherwise), and ``certificate_ok`` is re-asserted here.
    """
    parts = summarize_parts(result)
    if not all(p.get("certified", True) for p in parts.values()):
        raise ValueError("refusing to write gains whose certificate failed")
    gains = result.gains
    arrays = {name: np.asarray(getattr(gains, name), float) for name in ARRAYS}
    meta = {"format": FORMAT, "factorization": result.factorization, "design": result.design,
            "fa_update": result.fa_update, "rho": float(gains.rho),
            "params_hash": params_fingerprint(params),
            "params": {k: float(np.asarray(v)) for k, v in params._asdict().items()
                       if k not in ("runway", "nominal")},
            "runway": [float(np.asarray(c)) for c in params.runway],
            "nominal": [float(np.asarray(c)) for c in params.nominal],
            "parts": parts, "times_s": dict(result.times), "versions": _versions(),
            "polytope": {k: [float(lo), float(hi)] for k, (lo, hi) in
                         getattr(result, "polytope", {}).items()}}
    meta.update(extra or {})
    meta["content_hash"] = _digest(arrays, meta)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, meta=np.asarray(json.dumps(meta)), **arrays)
    os.replace(tmp, path)
    return meta


def load_gains(path, params=None, factorization: str | None = None) -> tuple[GainSet, dict]:
    """Read an artifact; refuse a tampered file and, when given, another parameter set or
    factorisation (``ValueError`` naming the mismatch)."""
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        arrays = {name: np.asarray(data[name]) for name in ARRAYS}
    stored = meta.pop("content_hash", None)
    if meta.get("format") != FORMAT or stored != _digest(arrays, meta):
        raise ValueError(f"gains file {path} failed its content-hash check (tampered or "
                         "not an eabs gains artifact)")
    meta["content_hash"] = stored
    if factorization is not None and meta["factorization"] != factorization:
        raise ValueError(f"gains file {path} is for the {meta['factorization']!r} factorisation, "
                         f"not {factorization!r}")
    if params is not None and meta["params_hash"] != params_fingerprint(params):
        raise ValueError(f"gains file {path} was synthesised for another parameter set "
                         "(params_hash mismatch)")
    gains = GainSet(*(jnp.asarray(arrays[n]) for n in ARRAYS), float(meta["rho"]))
    return gains, meta


def summarize_parts(result) -> dict:
    """JSON-able certificate figures of every theorem in a ``DesignResult``."""
    out = {}
    for name, part in result.parts.items():
        entry = {"time_s": float(result.times.get(name, float("nan")))}
        cert = getattr(part, "certificate", None)
        if cert is not None:
            entry.update(certified=bool(cert.passed), lmi_margin=float(cert.lmi_margin),
                         min_eig_P=float(cert.min_eig_P), eps=float(part.eps),
                         hinf_bound=cert.hinf_bound, hinf_peak=cert.hinf_peak,
                         status=part.info.status, region=part.region.describe())
            entry["spectra"] = [{"slowest": [float(np.real(v.slowest)), float(np.imag(v.slowest))],
                                 "fastest": [float(np.real(v.fastest)), float(np.imag(v.fastest))]}
                                for v in cert.vertices]
        elif hasattr(part, "lmi_max_eig"):      # controller (Theorem 3 step 1)
            entry.update(certified=bool(part.ok), lmi_margin=float(-part.lmi_max_eig),
                         gain_bound=float(part.gain_bound), status=part.info.status,
                         region=part.region.describe())
            entry["spectra"] = [_extremes(s) for s in part.spectra]
        elif hasattr(part, "scalars"):           # Theorem 4
            entry.update(certified=True, lmi_margin=float(part.lmi_margin), eps=float(part.eps),
                         scalars=part.scalars, grid=_jsonable(part.grid), status=part.status,
                         outcome=part.outcome, mode=part.scalars.get("mode"))
            entry["spectra"] = [_extremes(s) for s in part.spectra["observer"]]
        out[name] = entry
    return out


def _extremes(eigs) -> dict:
    eigs = np.asarray(eigs)
    slow, fast = eigs[np.argmax(eigs.real)], eigs[np.argmax(np.abs(eigs))]
    return {"slowest": [float(slow.real), float(slow.imag)],
            "fastest": [float(fast.real), float(fast.imag)]}


def _jsonable(rows):
    return json.loads(json.dumps(rows, default=float))
