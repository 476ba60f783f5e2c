"""Gains of a study: one ``GainSet`` per reported preset, checked against its design params.

A gains file made for another parameter set (or factorisation) is refused by
``synthesis.load_gains(path, params=..., factorization=...)`` before any simulation.
The stack has one row per preset in ``PRESET_NAMES`` order (rows of presets the study never
reports repeat the first loaded set) and is gathered per run inside the vmapped loop.
"""
from __future__ import annotations

import hashlib
from typing import NamedTuple

import jax
import numpy as np

from eabs_jax.batch import PRESET_NAMES, stack_gains
from eabs_jax.closed_loop import check_gains
from eabs_jax.gains import GainSet
from eabs_jax.ts import ts_model
from studies.validation import step_against_gains


class StudyGains(NamedTuple):
    stack: GainSet          # leading axis 4 (PRESET_NAMES)
    by_preset: dict         # preset -> GainSet actually used
    hash: str               # sha256 over the used sets' contents
    sources: dict           # preset -> file path or "design:<theorem>"


def gains_hash(gains: GainSet) -> str:
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(gains):
        digest.update(np.asarray(leaf, np.float64).tobytes())
    return digest.hexdigest()


def load_gains_file(path, params, factorization, field: str = "[gains]"):
    """``synthesis.load_gains`` behind the file checks of :func:`studies.validation.load_gains`
    (refuses corrupt files and files for other params / factorisations, naming the file)."""
    from studies.validation import load_gains

    gains, _meta = load_gains(path, field, params=params, factorization=factorization)
    return gains


def design(params, factorization, theorem, fa_update, polytope=()):
    """Synthesised (or cached, ``studies.gains_cache``) gains of one preset, certified over
    the ``polytope`` box (``((field, (low, high)), ...)``) when one is given."""
    from studies.gains_cache import cached_design

    return cached_design(params, factorization, theorem, fa_update,
                         polytope=dict(polytope) if polytope else None)[0]


def study_gains(study) -> StudyGains:
    """Load (or synthesise) and check the gains of every preset the study reports."""
    fact = study.loop.factorization
    files = dict(study.gains.files)
    by_preset, sources = {}, {}
    for preset in study.reported_presets:
        params = study.base_params(preset)
        if study.gains.design is not None:
            gains = design(params, fact, study.gains.design, study.gains.fa_update,
                           study.gains.polytope)
            sources[preset] = f"design:{study.gains.design}:{study.gains.fa_update}" + "".join(
                f":{name}={low:g}-{high:g}" for name, (low, high) in study.gains.polytope)
        else:
            if preset not in files:
                raise ValueError(f"[gains].files has no entry for reported preset {preset!r}")
            gains = load_gains_file(files[preset], params, fact, f"[gains].files.{preset}")
            sources[preset] = files[preset]
        model = ts_model(params, fact)
        check_gains(gains, model)
        step_against_gains(study.dt, gains, model, f"[study].dt (gains of preset {preset})")
        by_preset[preset] = gains
    first = by_preset[study.reported_presets[0]]
    stack = stack_gains([by_preset.get(p, first) for p in PRESET_NAMES])
    digest = hashlib.sha256("".join(gains_hash(by_preset[p]) for p in sorted(by_preset)).encode())
    return StudyGains(stack, by_preset, digest.hexdigest(), sources)
