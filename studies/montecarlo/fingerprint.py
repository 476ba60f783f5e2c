"""The fingerprint of a study: everything one of its rows depends on, field by field.

Fields: ``config`` (the study after defaults, without ``n`` and ``seed``), ``seed``,
``gains`` (content hash of the gain sets used), ``thresholds`` (their values and source, or
the calibration settings that determine them), ``params`` (the parameter table of every
reported preset), ``package`` (the installed eabs-jax version) and ``code`` (the git revision
of this source tree, with a digest of any uncommitted change to the library sources).  It is
written into ``study.json``, every manifest line, every Parquet part and ``meta.json``;
``--resume`` and ``--merge`` refuse any part whose fingerprint differs, naming the field.
"""
from __future__ import annotations

import hashlib
import json
import subprocess
from pathlib import Path

import numpy as np

FIELDS = ("config", "seed", "gains", "thresholds", "params", "package", "code")


def digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def git_revision() -> dict:
    """HEAD of the source tree this module lives in and whether it has local changes."""
    root = Path(__file__).resolve().parents[2]
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=10).stdout.strip() != ""
        return {"revision": rev or None, "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"revision": None, "dirty": None}


def package_version() -> str | None:
    try:
        from importlib.metadata import version

        return version("eabs-jax")
    except Exception:  # noqa: BLE001 - not installed
        return None


def read_thresholds_file(path, field: str = "[thresholds].file") -> list[float]:
    """``[J1_th, J2_th]`` of a thresholds.json (both finite and > 0)."""
    try:
        saved = json.loads(Path(path).read_text())
        values = [float(saved["J1_th"]), float(saved["J2_th"])]
    except (OSError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{field} {path}: unreadable thresholds ({type(err).__name__}: {err})"
                         ) from None
    if not all(np.isfinite(values)) or min(values) <= 0:
        raise ValueError(f"{field} {path}: thresholds must be finite and > 0, got {values}")
    return values


def thresholds_identity(spec) -> dict:
    """Values and source of the thresholds, or the calibration settings that fix them."""
    if spec.values is not None:
        return {"source": "config", "values": [float(v) for v in spec.values]}
    if spec.file is not None:
        return {"source": str(spec.file), "values": read_thresholds_file(spec.file)}
    return {"source": "calibrated", "mode": spec.mode, "margin": spec.margin,
            "false_alarm_rate": spec.false_alarm_rate,
            "calibration_runs": spec.calibration_runs,
            **({} if spec.calibrate_on == "fault_free" else {"calibrate_on": spec.calibrate_on}),
            **({} if spec.passes == 1 else {"passes": spec.passes})}


#: Source folders whose uncommitted changes are part of the ``code`` field.
CODE_DIRS = ("eabs_jax", "synthesis", "studies")


def code_identity() -> str | None:
    """The git revision, with ``+dirty.<digest>`` of the uncommitted changes to the library
    sources (tests, docs and notebooks do not change a row)."""
    root = Path(__file__).resolve().parents[2]
    revision = git_revision()["revision"]
    if revision is None:
        return None
    try:
        diff = subprocess.run(["git", "-C", str(root), "diff", "HEAD", "--no-ext-diff", "--",
                               *CODE_DIRS], capture_output=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return revision + "+unknown"
    return revision + (f"+dirty.{hashlib.sha256(diff).hexdigest()[:16]}" if diff else "")


def study_fingerprint(study, gains_hash: str) -> dict:
    """The fields of the module docstring (small strings / numbers, JSON-able)."""
    from eabs_jax.params import params_fingerprint

    params = {p: params_fingerprint(study.base_params(p)) for p in study.reported_presets}
    return {"config": digest({k: v for k, v in study.identity().items()
                              if k not in ("n", "seed")}),
            "seed": study.seed, "gains": gains_hash,
            "thresholds": digest(thresholds_identity(study.thresholds)),
            "params": digest(params), "package": package_version(),
            "code": code_identity()}


def differences(stored, current: dict) -> list[str]:
    """Fields where ``stored`` (from disk, any JSON) differs from ``current``."""
    if not isinstance(stored, dict):
        return ["fingerprint (missing or written by an older version)"]
    return [f for f in FIELDS if stored.get(f) != current.get(f)]


def short_value(value):
    """A fingerprint value for a message: a long digest cut to 12 characters, a suffix after
    ``+`` (the ``+dirty.<digest>`` of uncommitted changes, :func:`code_identity`) kept whole,
    so that two values that differ only there still read differently."""
    if not isinstance(value, str) or len(value) <= 16:
        return value
    head, plus, suffix = value.partition("+")
    return head[:12] + plus + suffix


def describe(fields: list[str], stored, current: dict) -> str:
    """``seed (stored 1, now 0), gains (...)`` for an error message."""
    stored = stored if isinstance(stored, dict) else {}
    return ", ".join(f if f not in current else
                     f"{f} (stored {short_value(stored.get(f))}, "
                     f"now {short_value(current.get(f))})"
                     for f in fields)


def config_differences(stored_identity, identity: dict) -> list[str]:
    """Top-level config keys that differ (to name them when ``config`` differs)."""
    if not isinstance(stored_identity, dict):
        return []
    keys = sorted(set(stored_identity) | set(identity))
    norm = lambda v: json.loads(json.dumps(v, sort_keys=True, default=str))
    return [k for k in keys if k not in ("n", "seed")
            and norm(stored_identity.get(k)) != norm(identity.get(k))]
