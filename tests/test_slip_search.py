"""The peak-slip search (``eabs_jax.estimation.slip_search``).

Oracle: a wheel driven along a known curve with a dithered slip and a slow slip trend, its
clamp force from the wheel equation (3) with the tyre force of that curve; the search's
elasticity estimate is compared with the curve's analytic elasticity ``d ln mu / d ln lambda``
(a finite difference of the curve, not the library's estimate).  Closed loop: on a wet runway
whose true peak slip is 33 % beyond the reported one, and on snow reported as wet, the search
moves the slip towards the true peak.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eabs_jax.closed_loop import LoopConfig
from eabs_jax.estimation import (curve_elasticity, elasticity_estimate, slip_search_init,
                                 slip_search_update)
from eabs_jax.estimation.slip_search import DITHER_FREQUENCY, searched_slip
from eabs_jax.params import make_params
from eabs_jax.plant import gear_loads
from eabs_jax.tyre import RUNWAY_PRESETS, magic_formula, peak_slip

DT, OMEGA_C, V = 1e-3, 50.0, 60.0


TARGET_ELASTICITY = 0.1


def _driven_wheel(curve, slip0, amplitude, trend, adapting, seconds=3.0):
    """Filters and search along ``lambda(t) = slip0 (1 + trend t) (1 + a sin(2 pi f t))`` at a
    constant ground speed, the clamp force from eq. (3) with ``mu = MF(lambda)``."""
    p = make_params()
    main = gear_loads(V, 0.0, p)[0]
    n = int(seconds / DT)
    t = jnp.arange(n + 1) * DT
    slip = slip0 * (1.0 + trend * t) * (1.0 + amplitude
                                        * jnp.sin(2 * jnp.pi * DITHER_FREQUENCY * t))
    w = (1.0 - slip) * V / p.R
    dw = jnp.gradient(w, DT)
    Pa = (magic_formula(slip, curve) * main / p.n1 * p.R - p.J_w * dw - p.B_w * w) / p.k_b

    def step(carry, k):
        search, lowpass = carry
        derivative = OMEGA_C * (w[k] - lowpass)
        search = slip_search_update(search, t[k], lowpass, derivative, Pa[k], V, slip[k],
                                    TARGET_ELASTICITY, jnp.asarray(adapting), jnp.asarray(False),
                                    DT, OMEGA_C, p)
        return (search, lowpass + DT * derivative), elasticity_estimate(search)

    (search, _), estimates = jax.lax.scan(step, (slip_search_init(Pa[0]), w[0]), jnp.arange(n))
    return search, np.asarray(estimates)


def _elasticity(curve, slip, h=1e-6):
    return float(np.log(magic_formula(slip * (1 + h), curve) / magic_formula(slip * (1 - h), curve))
                 / np.log((1 + h) / (1 - h)))


@pytest.mark.parametrize("preset,fraction", [("wet", 0.5), ("wet", 0.8), ("dry", 0.6),
                                             ("snow", 0.9)])
def test_elasticity_estimate_matches_the_curve_under_dither(preset, fraction):
    """Within 0.02 of the analytic elasticity from 2 s on (4 averaging times)."""
    curve = RUNWAY_PRESETS[preset]
    slip0 = fraction * float(peak_slip(curve))
    _, estimates = _driven_wheel(curve, slip0, amplitude=0.1, trend=0.0, adapting=False)
    late = np.arange(estimates.size) * DT >= 2.0
    assert np.abs(estimates[late] - _elasticity(curve, slip0)).max() < 0.02, preset


def test_search_moves_the_target_towards_the_target_elasticity():
    """Adapting: below the slip of ``e_0`` the target ratio rises, above it falls; without
    excitation (no dither, no trend) it does not move."""
    curve = RUNWAY_PRESETS["wet"]
    peak = float(peak_slip(curve))
    low, _ = _driven_wheel(curve, 0.5 * peak, 0.1, 0.0, adapting=True, seconds=1.5)
    high, _ = _driven_wheel(curve, 0.98 * peak, 0.1, 0.0, adapting=True, seconds=1.5)
    still, _ = _driven_wheel(curve, 0.5 * peak, 0.0, 0.0, adapting=True, seconds=1.5)
    assert _elasticity(curve, 0.5 * peak) > TARGET_ELASTICITY > _elasticity(curve, 0.98 * peak)
    # e_0 of the loop: the reported curve's elasticity at its target, here checked against
    # the finite difference of the curve
    np.testing.assert_allclose(curve_elasticity(0.8 * peak, curve),
                               _elasticity(curve, 0.8 * peak), rtol=1e-6)
    assert float(low.log_ratio) > 0.1
    assert float(high.log_ratio) < -0.02
    assert float(still.log_ratio) == 0.0
    # the searched target: lambda*_0 exp(rho) with the dither on top, at most 0.01 in slip
    # (t = 0.125 s is the dither's crest)
    for slip0, dither in ((0.05, 0.1), (0.3, 0.1)):
        target = slip0 * np.exp(float(low.log_ratio))
        np.testing.assert_allclose(searched_slip(low, slip0, 0.125, dither),
                                   target + min(dither * target, 0.01), rtol=1e-12)


def test_search_moves_the_slip_towards_the_true_peak_in_the_closed_loop():
    """The robust loop reported wet, fault-free, 5 s: on a wet curve with B 25 % low (true peak
    slip 0.118 against the reported 0.088) the search raises lambda* and the friction used; on
    one with B 30 % high (true peak 0.068, below the fixed target 0.071) it lowers lambda*; on
    snow reported as wet (true peak 0.31) it raises lambda* as far as the brake-application
    phase allows and recovers most of the efficiency the fixed target loses."""
    from eabs_jax.closed_loop import ROBUST_LOOP, default_evaluation, make_scenario, simulate
    from eabs_jax.tyre import MagicFormula
    from studies.landing import ROBUST_THRESHOLDS, robust_gains

    gains = robust_gains("wet")
    wet = RUNWAY_PRESETS["wet"]
    scenario = make_scenario(target=0.8 * float(peak_slip(wet)))
    evaluation = default_evaluation(thresholds=ROBUST_THRESHOLDS, start=2.0)

    def run(curve, search):
        config = LoopConfig(**ROBUST_LOOP)._replace(slip_search=search,
                                                    slip_search_dither=0.1 if search else 0.0)
        params = make_params(curve, "wet", mu_U=1.3)
        result = simulate(params, gains, scenario, jax.random.PRNGKey(0), evaluation,
                          dt=1e-3, t_final=5.0, config=config)
        assert not bool(result.metrics.lockup)
        return float(result.metrics.anti_skid_efficiency), float(
            np.exp(result.final.search.log_ratio))

    flat = MagicFormula(0.75 * wet.B, wet.C, wet.D, wet.E)
    steep = MagicFormula(1.3 * wet.B, wet.C, wet.D, wet.E)
    fixed_flat, _ = run(flat, False)
    fixed_snow, _ = run(RUNWAY_PRESETS["snow"], False)
    (eff_flat, ratio_flat), (eff_steep, ratio_steep), (eff_snow, ratio_snow) = (
        run(curve, True) for curve in (flat, steep, RUNWAY_PRESETS["snow"]))
    assert ratio_flat > 1.2 and eff_flat > fixed_flat + 0.04, (ratio_flat, eff_flat, fixed_flat)
    assert ratio_steep < 0.95 and eff_steep > 0.97, (ratio_steep, eff_steep)
    assert ratio_snow > 1.6 and eff_snow > fixed_snow + 0.1, (ratio_snow, eff_snow, fixed_snow)
