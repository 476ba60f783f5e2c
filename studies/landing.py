"""One closed-loop landing for ``eabs simulate``: fault specifications, the run, its metrics.

The loop is the one of docs/method.md sections 3-4 (Observers 1-2, residual evaluation (17),
the fault-tolerant controller (27)-(28)); thresholds are calibrated as in section 6 (sup of
J over fault-free runs with other noise seeds, times a margin) unless given.
"""
from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path

import numpy as np

from eabs_jax.closed_loop.designs import LOOP_DESIGNS, design_polytope

#: Short names accepted in ``--sensor-fault`` / ``--actuator-fault``.
KIND_ALIASES = {"loe": "loss_of_effectiveness", "osc": "oscillation", "sin": "oscillation"}
#: Magnitude used when a specification gives none: (sensor rad/s, actuator A).
DEFAULT_MAGNITUDE = {"bias": (8.0, -8.0), "pulse": (8.0, -8.0), "drift": (2.0, -2.0),
                     "oscillation": (8.0, 8.0), "loss_of_effectiveness": (0.0, 0.5),
                     "stuck": (0.0, 0.0), "none": (0.0, 0.0)}
FAULT_SPEC_HELP = ("KIND[:MAGNITUDE]@ONSET[-END], e.g. stuck@6, bias:8@3-5, loe:0.3@8, "
                   "oscillation:8@3 (kinds: none, bias, drift, oscillation, pulse, stuck "
                   "(sensor), loss_of_effectiveness or loe (actuator); magnitude in rad/s "
                   "(sensor), A (actuator), rad/s or A per s for drift, a fraction for loe; "
                   "END in s, default: to the end)")
_SPEC = re.compile(r"^\s*(?P<kind>[a-z_]+)\s*(?::\s*(?P<mag>[^@]+?))?\s*"
                   r"(?:@\s*(?P<onset>[^-\s][^-]*?)\s*(?:-\s*(?P<end>.+?))?)?\s*$")


def parse_fault_spec(text: str, channel: str, horizon: float, frequency: float = 0.5):
    """``KIND[:MAGNITUDE]@ONSET[-END]`` -> validated ``FaultProfile`` (``ValueError`` naming
    the option on bad input)."""
    from eabs_jax.faults import make_fault

    option = f"--{channel}-fault"
    match = _SPEC.match(text.lower())
    if match is None:
        raise ValueError(f"{option} {text!r}: expected {FAULT_SPEC_HELP.split(', e.g.')[0]}")
    kind = KIND_ALIASES.get(match["kind"], match["kind"])
    if kind == "none":
        return make_fault("none", channel=channel)
    if match["onset"] is None:
        raise ValueError(f"{option} {text!r}: give the onset time, e.g. {match['kind']}@3")
    try:
        onset = float(match["onset"])
        end = math.inf if match["end"] is None else float(match["end"])
        magnitude = (DEFAULT_MAGNITUDE.get(kind, (0.0, 0.0))[channel == "actuator"]
                     if match["mag"] is None else float(match["mag"]))
    except ValueError:
        raise ValueError(f"{option} {text!r}: onset, end and magnitude must be numbers") from None
    if not end > onset:
        raise ValueError(f"{option} {text!r}: the end {end} s must be after the onset {onset} s")
    try:
        return make_fault(kind, onset=onset, duration=end - onset, magnitude=magnitude,
                          frequency=frequency if kind == "oscillation" else 0.0,
                          channel=channel, horizon=horizon)
    except ValueError as err:
        raise ValueError(f"{option} {text!r}: {err}") from None


SCENARIO_KEYS = {"kind", "onset", "duration", "magnitude", "frequency", "edge"}


def load_scenario_faults(path: Path, horizon: float) -> dict:
    """A small scenario TOML: ``[sensor]`` and/or ``[actuator]`` tables with the keys of
    ``eabs_jax.faults.make_fault`` (kind, onset, duration, magnitude, frequency, edge)."""
    from eabs_jax.faults import make_fault

    path = Path(path)
    if not path.exists():
        raise ValueError(f"--scenario: file {path} does not exist")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"--scenario {path}: not valid TOML ({err})") from None
    unknown = sorted(set(raw) - {"sensor", "actuator"})
    if unknown:
        raise ValueError(f"--scenario {path}: unknown table(s) {unknown}; use [sensor], [actuator]")
    faults = {}
    for channel, table in raw.items():
        if not isinstance(table, dict):
            raise ValueError(f"--scenario {path}: [{channel}] must be a table")
        bad = sorted(set(table) - SCENARIO_KEYS)
        if bad:
            raise ValueError(f"--scenario {path}: [{channel}] unknown key(s) {bad}; known: "
                             f"{sorted(SCENARIO_KEYS)}")
        kind = KIND_ALIASES.get(table.get("kind", "none"), table.get("kind", "none"))
        try:
            faults[channel] = make_fault(kind, **{k: float(v) for k, v in table.items()
                                                  if k != "kind"},
                                         channel=channel, horizon=horizon)
        except (TypeError, ValueError) as err:
            raise ValueError(f"--scenario {path}: [{channel}]: {err}") from None
    return faults


@dataclasses.dataclass(frozen=True)
class LandingOptions:
    """What one landing uses (the ``eabs simulate`` options)."""

    factorization: str = "paper"
    design: str = "theorem3"
    fa_update: str = "paper"
    scheme: str = "estimate"
    ftc: bool = True
    load_transfer: bool = False
    target: float = 0.1
    dt: float = 1e-3
    t_final: float = 14.0
    window: float = 0.5
    eval_start: float = 1.0
    margin: float = 1.5
    calibration_runs: int = 4
    seed: int = 0
    record_every: int = 5
    loop: str = "paper"


#: Loops of ``eabs simulate --loop``: the paper's (the observers on the reported curve) and the
#: runway-robust loop of the committed robustness study (``ROBUST_LOOP``).
LOOPS = ("paper", "robust")
_ROBUST = LOOP_DESIGNS["robust"]
#: [J1_th, J2_th] of the committed robustness study's robust design
#: (docs/results/robust/robust.summary.json): thresholds from fault-free behaviour on the whole
#: uncertain runway distribution, the default of ``--loop robust``.
ROBUST_THRESHOLDS = (2.808, 0.0532)
#: Friction premise box of the robust design, ``mu_m in [mu_L, ROBUST_MU_U]``.
ROBUST_MU_U = _ROBUST.mu_U
#: Mass box (kg) of the robust design: one gain set and one Lyapunov matrix per LMI certified
#: for every aircraft mass of the robustness study (``design_gains(..., polytope=...)``).
ROBUST_POLYTOPE = {"m": _ROBUST.mass_box}


def robust_polytope(mass: float) -> dict:
    """``ROBUST_POLYTOPE`` widened to hold ``mass`` (the same gains for every study mass)."""
    return design_polytope("robust", mass)


def robust_gains(preset: str = "dry", factorization: str = "paper"):
    """The robust design's gains for a reported preset (synthesised once, then cached):
    Theorem 3 over the friction box ``[mu_L, ROBUST_MU_U]`` and the mass box
    ``ROBUST_POLYTOPE``, as the robustness study designs them."""
    from eabs_jax.params import make_params
    from studies.gains_cache import cached_design

    return cached_design(make_params(preset, mu_U=ROBUST_MU_U), factorization, "theorem3",
                         polytope=dict(ROBUST_POLYTOPE))[0]


#: Evaluation start (s) of the robust loop: the curve scale learns at the full rate before it.
ROBUST_EVAL_START = _ROBUST.eval_start


def calibrated_thresholds(params, gains, options: LandingOptions, config) -> np.ndarray:
    """[J1_th, J2_th] = sup of J over ``calibration_runs`` fault-free runs x margin."""
    import jax

    from eabs_jax.closed_loop import (default_evaluation, fault_free_peaks, make_scenario,
                                      thresholds_from_peaks)

    n_steps = int(round(options.t_final / options.dt))
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(options.seed), 1),
                            options.calibration_runs)
    evaluation = default_evaluation(options.window, (np.inf, np.inf), options.eval_start)
    peaks = fault_free_peaks(params, gains, make_scenario(target=options.target), keys,
                             evaluation, options.dt, n_steps, config)
    return np.asarray(thresholds_from_peaks(peaks, "sup", options.margin), float)


def loop_config(options: LandingOptions):
    """The paper's loop with the chosen scheme, or ``ROBUST_LOOP`` (``options.loop``)."""
    from eabs_jax.closed_loop import design_loop

    scheme = {} if options.loop == "robust" else {"scheme": options.scheme}
    return design_loop(options.loop, factorization=options.factorization, ftc=options.ftc,
                       load_transfer=options.load_transfer,
                       window_capacity=int(options.window / options.dt) + 2,
                       record_every=options.record_every, **scheme)


def fly(params, gains, scenario, thresholds, options: LandingOptions):
    """One recorded closed-loop landing (``eabs_jax.closed_loop.simulate``)."""
    import jax

    from eabs_jax.closed_loop import default_evaluation, simulate

    evaluation = default_evaluation(options.window, tuple(float(t) for t in thresholds),
                                    options.eval_start)
    result = simulate(params, gains, scenario, jax.random.fold_in(
        jax.random.PRNGKey(options.seed), 0), evaluation, options.dt, options.t_final,
        loop_config(options))
    return result._replace(trace=jax.tree_util.tree_map(np.asarray, result.trace))


def _value(x):
    x = float(x)
    return None if math.isnan(x) or math.isinf(x) else x


def first_alarm(t, J, threshold: float, start: float = 1.0):
    """First time ``J >= threshold`` at or after ``start`` (None: never)."""
    hit = (np.asarray(J) >= threshold) & (np.asarray(t) >= start)
    return float(np.asarray(t)[hit.argmax()]) if hit.any() else None


def alarm_times(trace, thresholds, eval_start: float) -> list:
    """First time each J reaches its threshold after the evaluation start (None: never)."""
    return [first_alarm(trace.t, np.asarray(trace.J)[:, i], th, eval_start)
            for i, th in enumerate(thresholds)]


def landing_metrics(result, thresholds, options: LandingOptions) -> dict:
    """Named metrics with units in the key names (JSON of ``eabs simulate``)."""
    m = result.metrics
    first = alarm_times(result.trace, thresholds, options.eval_start)
    return {
        "stopping_distance_m": _value(m.stopping_distance),
        "stopping_time_s": _value(m.stopping_time),
        "max_slip_after_1s": _value(m.max_slip_after_1s),
        "lockup": bool(m.lockup),
        "J1_threshold": float(thresholds[0]), "J2_threshold": float(thresholds[1]),
        "peak_J1": _value(m.peak_J1), "peak_J2": _value(m.peak_J2),
        "sensor_alarm": bool(m.sensor_alarm), "actuator_alarm": bool(m.actuator_alarm),
        "sensor_alarm_time_s": first[0], "actuator_alarm_time_s": first[1],
        "sensor_detect_delay_s": _value(m.sensor_detect_delay),
        "actuator_detect_delay_s": _value(m.actuator_detect_delay),
        "sensor_false_alarm": bool(m.sensor_false_alarm),
        "actuator_false_alarm": bool(m.actuator_false_alarm),
        "fs_rel_rms_error": _value(m.fs_rms_error), "fa_rel_rms_error": _value(m.fa_rms_error),
        "peak_fs_hat_rad_s": _value(m.peak_fs_hat), "peak_fa_hat_A": _value(m.peak_fa_hat),
        "premises_outside_fraction": float(m.premises_outside_fraction),
        "friction_scale_final": float(result.final.friction.scale),
        "status": int(m.status),
    }


#: (key, label, unit, format) of the printed metrics table.
METRIC_ROWS = (
    ("stopping_distance_m", "stopping distance", "m", ".1f"),
    ("stopping_time_s", "stopping time", "s", ".2f"),
    ("max_slip_after_1s", "max slip after 1 s", "-", ".3f"),
    ("lockup", "wheel lock-up (w = 0 after 1 s)", "", ""),
    ("J1_threshold", "J1 threshold (sensor channel)", "rad/s s^1/2", ".3g"),
    ("J2_threshold", "J2 threshold (actuator channel)", "A s^1/2", ".3g"),
    ("peak_J1", "peak J1", "rad/s s^1/2", ".3g"),
    ("peak_J2", "peak J2", "A s^1/2", ".3g"),
    ("sensor_alarm_time_s", "first J1 alarm", "s", ".3f"),
    ("actuator_alarm_time_s", "first J2 alarm", "s", ".3f"),
    ("sensor_detect_delay_s", "sensor-fault detection delay", "s", ".3f"),
    ("actuator_detect_delay_s", "actuator-fault detection delay", "s", ".3f"),
    ("sensor_false_alarm", "J1 false alarm (before any sensor fault)", "", ""),
    ("actuator_false_alarm", "J2 false alarm (before any actuator fault)", "", ""),
    ("fs_rel_rms_error", "f_s estimate, relative RMS error", "-", ".3f"),
    ("fa_rel_rms_error", "f_a estimate, relative RMS error", "-", ".3f"),
    ("peak_fs_hat_rad_s", "peak |f_s estimate|", "rad/s", ".3g"),
    ("peak_fa_hat_A", "peak |f_a estimate|", "A", ".3g"),
    ("friction_scale_final", "learnt scale of the reported curve, at the end", "-", ".3f"),
)


def metrics_text(metrics: dict) -> str:
    """The metrics as an aligned table with units; ``-`` = not applicable / never."""
    lines = [f"{'metric':44s} {'value':>10s}  unit"]
    for key, label, unit, fmt in METRIC_ROWS:
        v = metrics[key]
        text = "-" if v is None else ("yes" if v is True else "no" if v is False
                                      else format(v, fmt))
        lines.append(f"{label:44s} {text:>10s}  {unit}")
    lines.append("key: '-' = not applicable (no such fault) or never reached; J is the "
                 "windowed residual norm of eq. (17)")
    return "\n".join(lines)
