"""Accuracy of the runway-robust loop's friction estimate after brake application.

``python docs/results/friction/friction_estimate.py [--horizon S]`` prints, per loop design and
true runway, the largest relative error of the estimated curve at the operating slip,
``|c MF_reported(lambda) - mu_true(lambda)| / mu_true(lambda)`` (``c`` the learnt scale,
``lambda`` the true slip), over the braking phase from 0.5 s and from 1.0 s after the brake is
applied (t = 0), fault-free, lambda* = 0.8 x the reported curve's peak slip, the largest over
noise seeds 0-2.  The runways: the
four magic-formula presets with the true peak D x 0.8, 1.0, 1.2 (reported: the preset), and
Burckhardt's dry asphalt with c1, c3 x 0.8, 1.0, 1.2 (reported: dry).  The designs: the robust
loop of ``studies/examples/robust.toml`` (``ROBUST_LOOP``) and variants of its friction
estimator (``DESIGNS``; the third is the robust loop's estimator before 2026-12-21).  README.md beside this file holds the measured table.
"""
from __future__ import annotations

import argparse
import time
from functools import lru_cache

import jax
import numpy as np

from eabs_jax.batch.sampling import peak_slip
from eabs_jax.closed_loop import (ROBUST_LOOP, LoopConfig, default_evaluation, make_scenario,
                                  simulate)
from eabs_jax.params import make_params
from eabs_jax.tyre import magic_formula
from studies.landing import ROBUST_THRESHOLDS   # J1_th sets the scale's learning gate

#: Options over ``ROBUST_LOOP`` per design.
PREDICTION = {"scale_friction": "estimate", "scale_bandwidth": 0.0}
DESIGNS = {
    "robust loop (scale from a ground-speed-only estimate, 4.5 rad/s)": {},
    "ground-speed-only estimate at 12 rad/s": {"scale_bandwidth": 0.0},
    "scale from the estimate with the brake-torque prediction (12 rad/s, 10/s)": PREDICTION,
    "the same, scale rate 3/s": {**PREDICTION, "scale_rate": 3.0},
    "no brake-torque prediction (12 rad/s)": {**PREDICTION, "brake_feedforward": False},
}
SEEDS = (0, 1, 2)
PRESETS = ("dry", "wet", "snow", "ice", "burckhardt_dry")
SCALES = (0.8, 1.0, 1.2)


@lru_cache(maxsize=None)
def _gains(reported: str):
    from synthesis import design_gains

    return design_gains(make_params(reported, mu_U=1.3), "paper", design="theorem3",
                        polytope=None).gains


def curve_errors(options: dict, preset: str, scale: float, horizon: float, seed: int = 0):
    """Largest relative error of the estimated curve at the true slip from 0.5 s and 1.0 s."""
    reported = "dry" if preset.startswith("burckhardt") else preset
    params = make_params(preset, nominal=reported, mu_U=1.3)
    curve = params.runway
    params = params._replace(runway=curve._replace(D=curve.D * scale, c1=curve.c1 * scale,
                                                   c3=curve.c3 * scale))
    config = LoopConfig(record_every=5, **{**ROBUST_LOOP, **options})
    run = simulate(params, _gains(reported),
                   make_scenario(target=0.8 * float(peak_slip(params.nominal))),
                   jax.random.PRNGKey(seed), default_evaluation(thresholds=ROBUST_THRESHOLDS,
                                                                start=2.0),
                   dt=1e-3, t_final=horizon, config=config)
    t, x = np.asarray(run.trace.t), np.asarray(run.trace.x)
    slip = 1.0 - x[:, 1] * params.R / np.maximum(x[:, 0], 1e-3)
    estimate = np.asarray(run.trace.friction_scale) * np.asarray(magic_formula(slip,
                                                                               params.nominal))
    mu_true = np.asarray(run.trace.mu_true)
    error = np.abs(estimate - mu_true) / np.maximum(mu_true, 1e-9)
    braking = np.asarray(run.trace.active)
    return tuple(float(error[braking & (t >= start)].max()) for start in (0.5, 1.0))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=float, default=2.0, help="s of braking simulated")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    start = time.time()
    cells = {}
    for column, options in enumerate(DESIGNS.values()):
        for preset in PRESETS:
            for scale in SCALES:
                errors = [curve_errors(options, preset, scale, args.horizon, seed)
                          for seed in SEEDS]
                from_05, from_10 = (max(e[i] for e in errors) for i in (0, 1))
                cells[preset, scale, column] = f"{100 * from_05:.1f} / {100 * from_10:.1f}"
    print("| true runway | " + " | ".join(DESIGNS) + " |")
    print("|---|" + "---|" * len(DESIGNS))
    for preset in PRESETS:
        for scale in SCALES:
            row = " | ".join(cells[preset, scale, c] for c in range(len(DESIGNS)))
            print(f"| {preset}, peak x {scale:g} | {row} |")
    print(f"\n(largest error in % from 0.5 s / from 1.0 s after brake application; "
          f"{time.time() - start:.0f} s)")


if __name__ == "__main__":
    main()
