"""Tyre-road curves: magic formula (4), Burckhardt, presets, secant stiffness."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eabs_jax.tyre import (BURCKHARDT_PRESETS, RUNWAY_PRESETS, as_tyre_curve, burckhardt,
                           friction_coefficient, magic_formula, magic_formula_slope_at_zero,
                           peak_slip, secant_stiffness)

SLIPS = jnp.linspace(-1.0, 1.0, 201)


@pytest.mark.parametrize("name", sorted(RUNWAY_PRESETS))
def test_magic_formula_shape(name):
    curve = RUNWAY_PRESETS[name]
    mu = magic_formula(SLIPS, curve)
    assert float(magic_formula(0.0, curve)) == 0.0
    np.testing.assert_allclose(mu, -magic_formula(-SLIPS, curve), atol=1e-15)  # odd
    assert float(jnp.max(jnp.abs(mu))) <= curve.D + 1e-12
    lam = peak_slip(curve)
    assert 0.0 < lam < 1.0
    assert float(magic_formula(lam, curve)) == pytest.approx(curve.D, rel=1e-4)
    slope = jax.grad(lambda s: magic_formula(s, curve))(0.0)
    assert float(slope) == pytest.approx(float(magic_formula_slope_at_zero(curve)), rel=1e-12)


def test_magic_formula_by_hand():
    B, C, D, E = RUNWAY_PRESETS["ice"]
    lam = 1.0
    by_hand = D * math.sin(C * math.atan(B * lam - E * (B * lam - math.atan(B * lam))))
    assert float(magic_formula(lam, RUNWAY_PRESETS["ice"])) == pytest.approx(by_hand, rel=1e-14)
    assert by_hand == pytest.approx(0.0962, abs=1e-4)  # sliding friction ~0.96 D on ice


def test_secant_stiffness_limit_and_gradient():
    curve = RUNWAY_PRESETS["dry"]
    bcd = float(magic_formula_slope_at_zero(curve))
    assert float(secant_stiffness(0.0, curve)) == bcd
    assert float(secant_stiffness(1e-4, curve)) == pytest.approx(bcd, rel=1e-3)
    assert float(secant_stiffness(0.5, curve)) == pytest.approx(
        float(magic_formula(0.5, curve)) / 0.5, rel=1e-14)
    g = jax.grad(lambda s: secant_stiffness(s, curve))(0.0)
    assert np.isfinite(float(g))


def test_burckhardt_and_dispatch():
    c1, c2, c3 = BURCKHARDT_PRESETS["burckhardt_dry"]
    curve = as_tyre_curve("burckhardt_dry")
    lam = 0.2
    expected = c1 * (1 - math.exp(-c2 * lam)) - c3 * lam
    assert float(burckhardt(lam, curve)) == pytest.approx(expected, rel=1e-14)
    assert float(friction_coefficient(lam, curve)) == pytest.approx(expected, rel=1e-14)
    assert float(friction_coefficient(-lam, curve)) == pytest.approx(-expected, rel=1e-14)
    mf = as_tyre_curve("wet")
    assert float(friction_coefficient(lam, mf)) == pytest.approx(
        float(magic_formula(lam, RUNWAY_PRESETS["wet"])), rel=1e-14)


def test_as_tyre_curve_errors_and_passthrough():
    with pytest.raises(ValueError, match="unknown runway"):
        as_tyre_curve("gravel")
    curve = as_tyre_curve("dry")
    assert as_tyre_curve(curve) is curve
    assert as_tyre_curve(RUNWAY_PRESETS["snow"]).D == 0.3
