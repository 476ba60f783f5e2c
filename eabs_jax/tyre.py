"""Tyre-road friction curves: the magic formula (4), the Burckhardt curve, runway presets.

``TyreCurve`` holds the coefficients of both curves plus a ``kind`` flag (0 = magic formula,
1 = Burckhardt) as array leaves, so a batch of runways of either kind can be ``vmap``-ed.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class MagicFormula(NamedTuple):
    """Pacejka magic-formula coefficients of eq. (4)."""

    B: float
    C: float
    D: float
    E: float


class TyreCurve(NamedTuple):
    """Either curve as one pytree: ``kind`` 0 = magic formula (B..E), 1 = Burckhardt (c1..c3)."""

    kind: float
    B: float
    C: float
    D: float
    E: float
    c1: float
    c2: float
    c3: float


RUNWAY_PRESETS: dict[str, MagicFormula] = {
    "dry": MagicFormula(10.0, 1.9, 1.0, 0.97),
    "wet": MagicFormula(12.0, 2.3, 0.82, 1.0),
    "snow": MagicFormula(5.0, 2.0, 0.3, 1.0),
    "ice": MagicFormula(4.0, 2.0, 0.1, 1.0),
}
#: Burckhardt dry asphalt (c1, c2, c3): a truth curve the observers do not know.
BURCKHARDT_PRESETS: dict[str, tuple[float, float, float]] = {
    "burckhardt_dry": (1.2801, 23.99, 0.52),
}


def magic_formula(slip, curve):
    """Friction coefficient, eq. (4): ``D sin(C atan(B l - E (B l - atan(B l))))``."""
    b_slip = curve.B * slip
    pi_mu = b_slip - curve.E * (b_slip - jnp.arctan(b_slip))
    return curve.D * jnp.sin(curve.C * jnp.arctan(pi_mu))


def burckhardt(slip, curve):
    """Burckhardt curve ``c1 (1 - exp(-c2 l)) - c3 l`` (odd-extended for negative slip)."""
    mag = jnp.abs(slip)
    return jnp.sign(slip) * (curve.c1 * (1.0 - jnp.exp(-curve.c2 * mag)) - curve.c3 * mag)


def friction_coefficient(slip, curve: TyreCurve):
    """mu_m(lambda) of the true runway, whichever curve ``curve.kind`` selects."""
    return jnp.where(curve.kind > 0.5, burckhardt(slip, curve), magic_formula(slip, curve))


def magic_formula_slope_at_zero(curve):
    """d mu / d lambda at lambda = 0 for the magic formula: ``B C D``."""
    return curve.B * curve.C * curve.D


def secant_stiffness(slip, curve, slip_floor: float = 1e-6):
    """kappa = mu(lambda) / lambda of a magic formula (the `slip` factorisation's premise).

    At |lambda| < slip_floor the limit B C D is used; the double ``where`` keeps the
    gradient finite there.
    """
    small = jnp.abs(slip) < slip_floor
    safe = jnp.where(small, 1.0, slip)
    return jnp.where(small, magic_formula_slope_at_zero(curve), magic_formula(safe, curve) / safe)


def as_tyre_curve(runway) -> TyreCurve:
    """A preset name, ``MagicFormula`` or ``TyreCurve`` as a ``TyreCurve``."""
    if isinstance(runway, TyreCurve):
        return runway
    if isinstance(runway, MagicFormula):
        return TyreCurve(0.0, *(float(c) for c in runway), 0.0, 0.0, 0.0)
    if isinstance(runway, str):
        if runway in RUNWAY_PRESETS:
            return as_tyre_curve(RUNWAY_PRESETS[runway])
        if runway in BURCKHARDT_PRESETS:
            return TyreCurve(1.0, 0.0, 0.0, 0.0, 0.0, *BURCKHARDT_PRESETS[runway])
    known = sorted(RUNWAY_PRESETS) + sorted(BURCKHARDT_PRESETS)
    raise ValueError(f"unknown runway {runway!r}; choose one of {known}")


def peak_slip(curve: MagicFormula, n_grid: int = 4001) -> float:
    """Slip at which the magic formula peaks (grid search on [0, 1]; used for lambda*)."""
    grid = jnp.linspace(0.0, 1.0, n_grid)
    return float(grid[jnp.argmax(magic_formula(grid, curve))])
