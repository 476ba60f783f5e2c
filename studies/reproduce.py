"""Reproduction of the paper's experiment (section V, docs/method.md section 6): scenarios (a)-(c).

Thresholds come from fault-free runs of the same configuration with other noise seeds
(``sup x margin``), then each scenario runs with and without fault compensation.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import numpy as np

from eabs_jax.closed_loop import (STATUS_NAMES, default_evaluation, design_loop,
                                  design_polytope, fault_free_peaks, paper_scenarios, simulate,
                                  thresholds_from_peaks)
from eabs_jax.params import Params

SCENARIO_FAULTS = {"fault_free": (), "a_actuator": ("actuator",), "b_sensor": ("sensor",),
                   "c_both": ("sensor", "actuator")}


@dataclasses.dataclass(frozen=True)
class ReproduceOptions:
    """What a reproduction run uses (defaults: docs/method.md section 6)."""

    factorization: str = "paper"
    design: str = "theorem3"
    fa_update: str = "paper"
    schemes: tuple[str, ...] = ("estimate", "paper")
    dt: float = 1e-3
    t_final: float = 14.0
    window: float = 0.5
    eval_start: float = 1.0
    margin: float = 1.5
    calibration_runs: int = 8
    seed: int = 0
    target_slip: float = 0.1
    load_transfer: bool = False
    controller: str = "continuous"   # LoopConfig.controller ("digital": sampled-data loop)
    loop: str = "paper"   # named loop design (eabs_jax.closed_loop.LOOP_DESIGNS): the paper's
                          # experiment flies the paper's; "robust" is a variant row


def _float_or_none(value):
    value = float(value)
    return None if math.isnan(value) or math.isinf(value) else value


def summarize(metrics) -> dict:
    """The summary fields of one run (detection, estimation, slip, stop) from a ``RunMetrics``."""
    return {
        "sensor_alarm": bool(metrics.sensor_alarm),
        "actuator_alarm": bool(metrics.actuator_alarm),
        "sensor_detect_time": _float_or_none(metrics.sensor_detect_delay),
        "actuator_detect_time": _float_or_none(metrics.actuator_detect_delay),
        "sensor_false_alarm": bool(metrics.sensor_false_alarm),
        "actuator_false_alarm": bool(metrics.actuator_false_alarm),
        "fs_rms_error": _float_or_none(metrics.fs_rms_error),
        "fa_rms_error": _float_or_none(metrics.fa_rms_error),
        "peak_fs_hat": _float_or_none(metrics.peak_fs_hat),
        "peak_fa_hat": _float_or_none(metrics.peak_fa_hat),
        "peak_J1": _float_or_none(metrics.peak_J1),
        "peak_J2": _float_or_none(metrics.peak_J2),
        "max_slip_after_1s": _float_or_none(metrics.max_slip_after_1s),
        "lockup": bool(metrics.lockup),
        "stopping_distance": _float_or_none(metrics.stopping_distance),
        "stopping_time": _float_or_none(metrics.stopping_time),
        "premises_outside_fraction": float(metrics.premises_outside_fraction),
        "status": int(metrics.status),
        "status_name": STATUS_NAMES[int(metrics.status)],
    }


def run_reproduction(params: Params, gains, options: ReproduceOptions, record: int = 10,
                     gains_meta: dict | None = None) -> dict:
    """Run every scenario x scheme x (ftc on/off); returns summary dict and traces."""
    scenarios = paper_scenarios(options.t_final, target=options.target_slip)
    n_steps = int(round(options.t_final / options.dt))
    base_key = jax.random.PRNGKey(options.seed)
    calibration_keys = jax.random.split(jax.random.fold_in(base_key, 1), options.calibration_runs)
    run_key = jax.random.fold_in(base_key, 0)
    summary: dict = {"options": dataclasses.asdict(options), "thresholds": {}, "scenarios": {}}
    traces: dict = {}
    from studies.progress import Stage, stage

    runs = Stage("scenario runs", len(options.schemes) * len(scenarios) * 2, "run", True)
    for scheme in options.schemes:
        config = design_loop(options.loop, factorization=options.factorization, scheme=scheme,
                             load_transfer=options.load_transfer, controller=options.controller,
                             window_capacity=int(options.window / options.dt) + 2)
        evaluation = default_evaluation(options.window, (np.inf, np.inf), options.eval_start)
        with stage(f"threshold calibration, scheme {scheme} ({options.calibration_runs} "
                   "fault-free runs)"):
            peaks = fault_free_peaks(params, gains, scenarios["fault_free"], calibration_keys,
                                     evaluation, options.dt, n_steps, config)
        thresholds = thresholds_from_peaks(peaks, "sup", options.margin)
        evaluation = evaluation._replace(thresholds=np.asarray(thresholds))
        summary["thresholds"][scheme] = {"J1_th": float(thresholds[0]),
                                         "J2_th": float(thresholds[1]),
                                         "fault_free_peaks": peaks.tolist()}
        for name, scenario in scenarios.items():
            entry = {}
            for ftc in (True, False):
                result = simulate(params, gains, scenario, run_key, evaluation, options.dt,
                                  options.t_final, config._replace(ftc=ftc, record_every=record),
                                  gains_meta=gains_meta)
                entry["ftc" if ftc else "no_ftc"] = summarize(result.metrics)
                runs.update()
                traces[(scheme, name, ftc)] = jax.tree_util.tree_map(np.asarray, result.trace)
            summary["scenarios"].setdefault(name, {})[scheme] = entry
    runs.close()
    summary["checks"] = paper_claims(summary)
    return {"summary": summary, "traces": traces}


def paper_claims(summary: dict) -> dict:
    """The paper's isolation claims, checked on the ``ftc`` runs of each scheme."""
    checks = {}
    for scheme in summary["thresholds"]:
        ok = True
        for name, faults in SCENARIO_FAULTS.items():
            s = summary["scenarios"][name][scheme]["ftc"]
            ok &= s["sensor_alarm"] == ("sensor" in faults)
            ok &= s["actuator_alarm"] == ("actuator" in faults)
            for channel in faults:
                delay = s[f"{channel}_detect_time"]
                ok &= delay is not None and delay <= 0.5
        checks[scheme] = {"isolation_as_paper": bool(ok)}
    return checks


def gains_for(params: Params, options: ReproduceOptions) -> tuple:
    """Synthesise the gains this reproduction needs: (GainSet, metadata), certified over the
    named loop's mass box (none for the paper's)."""
    from studies.gains_cache import cached_design

    gains, meta, _source = cached_design(params, options.factorization, options.design,
                                         options.fa_update,
                                         polytope=design_polytope(options.loop, params.m))
    return gains, meta


GainsProvider = Callable[[Params, ReproduceOptions], tuple]
