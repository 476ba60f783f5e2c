"""The named loop designs: the runway-robust design (the default) and the paper's.

A design is the loop's static options, the evaluation start, the friction premise box and the
mass box the gains are certified over; everything else (gains, thresholds, scenario) is given
per run.  ``"robust"`` is the loop of docs/method.md section 3a (the committed robustness study,
``studies/examples/robust.toml``), ``"paper"`` the paper's loop (observers, premises and
reference on the reported curve; ``LoopConfig()``).  :func:`eabs_jax.closed_loop.simulate`,
``synthesis.design_gains`` and the study files of ``eabs montecarlo`` / ``eabs verify`` default
to ``"robust"``; ``eabs reproduce`` flies ``"paper"`` (the paper's experiment).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from eabs_jax.closed_loop.config import ROBUST_LOOP, LoopConfig
from eabs_jax.params import Params, make_params


class LoopDesign(NamedTuple):
    """What a named design fixes."""

    loop: dict            # LoopConfig options over LoopConfig()'s (the paper's)
    eval_start: float     # s, evaluation start (the robust loop's curve scale learns at the
                          # full rate before it)
    mu_U: float           # friction premise box [mu_L, mu_U] (0: the reported D)
    mass_box: tuple | None  # (low, high) kg the gains are certified over (None: the one
                            # design mass, Theorems 1-4 as the paper states them)


#: Named loop designs.  ``mass_box`` is widened to hold the design mass (:func:`design_polytope`).
LOOP_DESIGNS = {"robust": LoopDesign(dict(ROBUST_LOOP), 2.0, 1.3, (4500.0, 6500.0)),
                "paper": LoopDesign({}, 1.0, 0.0, None)}
#: The design a run gets when none is named.
DEFAULT_LOOP = "robust"


def loop_design(name: str) -> LoopDesign:
    """The :class:`LoopDesign` called ``name`` (``ValueError`` naming the choices)."""
    if name not in LOOP_DESIGNS:
        raise ValueError(f"unknown loop {name!r}; choose one of {tuple(LOOP_DESIGNS)}")
    return LOOP_DESIGNS[name]


def design_loop(name: str = DEFAULT_LOOP, **options) -> LoopConfig:
    """``LoopConfig`` of the design ``name``, ``options`` (any LoopConfig field) over it."""
    return LoopConfig(**{**loop_design(name).loop, **options}).validated()


def design_params(name: str = DEFAULT_LOOP, runway="dry", nominal=None, **overrides) -> Params:
    """``make_params(runway, nominal, ...)`` with the design's friction premise box
    (``mu_U``; an ``mu_U`` in ``overrides`` wins)."""
    return make_params(runway, nominal, **{"mu_U": loop_design(name).mu_U, **overrides})


def design_polytope(name: str, *masses: float) -> dict | None:
    """The design's mass box widened to hold every one of ``masses`` (kg), as
    ``design_gains(..., polytope=...)`` takes it; None for a design certified at its one mass."""
    box = loop_design(name).mass_box
    if box is None:
        return None
    masses = [float(np.asarray(m)) for m in masses]
    return {"m": (min(box[0], *masses), max(box[1], *masses))}
