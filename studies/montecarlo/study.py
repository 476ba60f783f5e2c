"""A Monte-Carlo study definition from TOML, validated before any simulation starts.

See ``studies/examples/study.toml`` for every key with its meaning.  ``load_study(path)``
returns a frozen :class:`Study`; every error is a ``ValueError`` naming the key.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

from eabs_jax.batch import (FAULT_NAMES, PRESET_NAMES, REPORTED_TRUE, RUNWAY_NAMES,
                            ChannelSpace, Dist, SampleSpace, fixed)
from eabs_jax.batch.distributions import possible_values, support
from eabs_jax.batch.sampling import COEFFICIENTS, MAX_RUNS
from eabs_jax.closed_loop import (DEFAULT_LOOP, LOOP_DESIGNS, THRESHOLD_MODES, LoopConfig,
                                  LoopDesign, design_polytope, loop_design)
from eabs_jax.evaluation import window_capacity
from eabs_jax.faults import ACTUATOR_ONLY, SENSOR_ONLY
from eabs_jax.params import PARAMETER_TABLE, Params, make_params
from studies.montecarlo.dists import check_keys, dist_to_json, parse_dist, require_within
from studies.toml_files import read_toml
from studies.validation import (DT_MAX, DT_MIN, MAX_STUDY_RUNS, buffer_fits, integer, number,
                                path_value, step_and_horizon)

#: Physical bounds of sampled values (beyond them a run is meaningless, not just extreme).
MASS_MAX = 1e6                 # kg
FAULT_MAGNITUDE_MAX = 1e4      # rad/s (sensor) or A (actuator)
SCALE_MAX = 1e3                # noise / disturbance / coefficient scale factors
FREQUENCY_MAX = 1e4            # Hz
#: Magic-formula coefficient ranges (Pacejka: B, C, D > 0; E <= 1).
COEFFICIENT_RANGE = {"B": (0.0, 100.0), "C": (0.0, 10.0), "D": (0.0, 3.0), "E": (-100.0, 1.0)}
#: A ``[params]`` override may differ from its default by at most this factor.
OVERRIDE_FACTOR = 1e3

SECTIONS = ("study", "loop", "gains", "params", "sample", "runway", "faults", "thresholds")
STUDY_KEYS = ("name", "loop", "seed", "n", "t_final", "dt", "window", "eval_start", "memory_mb",
              "chunk_size", "lane_width", "reference_bandwidth")
LOOP_KEYS = ("factorization", "scheme", "ftc", "load_transfer", "reference", "window", "friction",
             "guard", "guard_margin", "guard_slip", "guard_release", "guard_hold",
             "guard_deceleration", "guard_release_force", "observer_contact", "slip_search",
             "slip_search_dither",
             "wheel_speed_bound", "ftc_sensor", "brake_feedforward", "sensor_fallback",
             "friction_bandwidth", "scale_rate", "scale_slip", "scale_friction",
             "scale_bandwidth",
             "learn_gate", "target_scale", "scale_tracking", "fallback_target_scale",
             "sensor_suspect", "sensor_suspect_low_speed", "fallback_low_speed_scale",
             "fallback_force_margin", "learn_elasticity",
             "controller", "plant_substeps",
             "precision")
SAMPLE_KEYS = ("mass", "v0", "target", "noise_scale", "disturbance_scale")
CHANNEL_KEYS = ("kind", "onset", "duration", "magnitude", "frequency", "edge")
THRESHOLD_KEYS = ("mode", "margin", "false_alarm_rate", "calibration_runs", "calibrate_on",
                  "passes", "values", "file")
#: What the calibration runs draw: fault-free runs, or the study's own faults, each channel's
#: threshold from the runs where that channel is healthy (the other channel may be faulty).
CALIBRATE_ON = ("fault_free", "healthy_channel")


@dataclasses.dataclass(frozen=True)
class ThresholdSpec:
    """Given ``values`` [J1_th, J2_th], a ``file`` (thresholds.json), or a calibration mode.

    ``passes``: the first calibration flies its landings with infinite thresholds; each further
    pass flies them again with the thresholds of the pass before, so that what an alarm
    switches on in the loop (the robust loop's degraded mode after a J1 alarm) is in the peaks.
    ``mode``, ``margin`` and ``false_alarm_rate`` are one value for both channels or a pair
    (J1, J2): a heavy-tailed J1 and a J2 whose fault-free peaks sit in a narrow noise band
    want different rules.
    """

    mode: str | tuple[str, str] = "sup"
    margin: float | tuple[float, float] = 1.5
    false_alarm_rate: float | tuple[float, float] = 0.01
    calibration_runs: int = 64
    calibrate_on: str = "fault_free"
    passes: int = 1
    values: tuple[float, float] | None = None
    file: str | None = None

    def channel(self, index: int) -> tuple[str, float, float]:
        """``(mode, margin, false_alarm_rate)`` of channel ``index`` (0: J1, 1: J2)."""
        pick = lambda value: value[index] if isinstance(value, tuple) else value
        return pick(self.mode), pick(self.margin), pick(self.false_alarm_rate)


@dataclasses.dataclass(frozen=True)
class GainsSpec:
    """Gains file(s) per reported preset, or in-process synthesis (``design``)."""

    files: tuple[tuple[str, str], ...] = ()    # ((preset, path), ...)
    design: str | None = None
    fa_update: str = "paper"
    polytope: tuple = ()   # ((field, (low, high)), ...): the box the designed gains hold over


@dataclasses.dataclass(frozen=True)
class Study:
    name: str
    seed: int
    n: int
    t_final: float
    dt: float
    window: float
    eval_start: float
    memory_mb: float
    chunk_size: int | None
    lane_width: int
    reference_bandwidth: float
    loop: LoopConfig
    gains: GainsSpec
    overrides: tuple[tuple[str, float], ...]
    space: SampleSpace
    thresholds: ThresholdSpec
    source: dict  # the parsed TOML (for meta.json)

    @property
    def n_steps(self) -> int:
        return int(round(self.t_final / self.dt))

    @property
    def reported_presets(self) -> tuple[str, ...]:
        """Reported presets a run can use (each needs gains)."""
        if self.space.reported != REPORTED_TRUE:
            return (PRESET_NAMES[self.space.reported],)
        codes = {int(v) for v in possible_values(self.space.runway)}
        names = {RUNWAY_NAMES[c] if RUNWAY_NAMES[c] in PRESET_NAMES else "dry" for c in codes}
        return tuple(p for p in PRESET_NAMES if p in names)

    def base_params(self, preset: str = "dry") -> Params:
        """Design parameters for a reported preset: true = reported = preset, fixed overrides."""
        return make_params(preset, **dict(self.overrides))

    def identity(self) -> dict:
        """Everything that determines the rows (the resume / thresholds key)."""
        ident = {k: getattr(self, k) for k in ("seed", "n", "t_final", "dt", "window",
                                               "eval_start", "lane_width",
                                               "reference_bandwidth")}
        ident["loop"] = self.loop._asdict()
        ident["overrides"] = dict(self.overrides)
        ident["space"] = _space_json(self.space)
        return ident

    def fingerprint(self, exclude: tuple[str, ...] = ()) -> str:
        ident = {k: v for k, v in self.identity().items() if k not in exclude}
        return hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()


def load_study(path, n: int | None = None) -> Study:
    """Read and validate a study TOML file (``n`` overrides ``[study] n``)."""
    path = Path(path)
    return parse_study(read_toml(path, "study"), base_dir=path.parent, n=n)


def parse_study(raw: dict, base_dir=Path("."), n: int | None = None) -> Study:
    """Validate a parsed TOML dict (see :func:`load_study`)."""
    check_keys(raw, SECTIONS, "study file")
    for section in SECTIONS:
        if section in raw and not isinstance(raw[section], dict):
            raise ValueError(f"[{section}] must be a table")
    st = raw.get("study", {})
    check_keys(st, STUDY_KEYS, "[study]")
    num = lambda key, default: _num(st, key, default, "[study]")
    if not isinstance(st.get("name", "study"), str):
        raise ValueError(f"[study].name must be a string, got {st['name']!r}")
    named = st.get("loop", DEFAULT_LOOP)
    if not isinstance(named, str) or named not in LOOP_DESIGNS:
        raise ValueError(f"[study].loop must be one of {tuple(LOOP_DESIGNS)}, got {named!r}")
    design = loop_design(named)
    seed = _int(st.get("seed", 0), "[study].seed", 0, 2**31 - 1)
    n_runs = _int(n if n is not None else st.get("n", 100), "[study].n / --n", 1,
                  min(MAX_RUNS - 1, MAX_STUDY_RUNS))
    t_final, dt = num("t_final", 5.0), num("dt", 1e-3)
    window, eval_start = num("window", 0.5), num("eval_start", design.eval_start)
    for key, value in (("t_final", t_final), ("dt", dt), ("window", window)):
        if not value > 0:
            raise ValueError(f"[study].{key} must be > 0, got {value}")
    if dt > t_final:
        raise ValueError(f"[study].dt={dt} is longer than t_final={t_final}")
    number(dt, "[study].dt", DT_MIN, DT_MAX)
    step_and_horizon(dt, t_final, "[study].dt", "[study].t_final")
    number(window, "[study].window (t*)", 0.0, t_final, low_open=True)
    if not 0 <= eval_start < t_final:
        raise ValueError(f"[study].eval_start must be in [0, t_final), got {eval_start}")
    memory_mb = number(num("memory_mb", 512.0), "[study].memory_mb", 0.0, 2**20, low_open=True)
    chunk = st.get("chunk_size")
    chunk = None if chunk is None else _int(chunk, "[study].chunk_size", 1, 10**7)
    lane = _int(st.get("lane_width", 128), "[study].lane_width", 1, 4096)
    bandwidth = number(num("reference_bandwidth", 30.0), "[study].reference_bandwidth (rad/s)",
                       0.0, 1e4, low_open=True)
    buffer_fits(2 * (window / dt + 2) * lane, memory_mb,
                f"[study].window = {window:g} s at dt = {dt:g} s ({lane} lanes, per run)")
    loop = _loop(raw.get("loop", {}), window, dt, design)
    params_table = raw.get("params", {})
    if design.mu_U and isinstance(params_table, dict) and "mu_U" not in params_table:
        params_table = {**params_table, "mu_U": design.mu_U}
    overrides = _overrides(params_table)
    space = _space(raw, t_final, dict(overrides))
    gains = _gains(raw.get("gains"), base_dir)
    if gains.design is not None and "polytope" not in raw.get("gains", {}) and design.mass_box:
        # the named loop's mass box widened to hold every sampled mass
        box = design_polytope(named, *support(space.mass))
        gains = dataclasses.replace(gains, polytope=tuple(box.items()))
    study = Study(str(st.get("name", "study")), seed, n_runs, t_final, dt, window, eval_start,
                  memory_mb, chunk, lane, bandwidth, loop, gains, overrides, space,
                  _thresholds(raw.get("thresholds", {}), base_dir), raw)
    for preset in study.reported_presets:
        study.base_params(preset)  # validates the overrides against each reported preset
    check_polytope_covers(study)
    return study


def _num(table, key, default, where):
    return number(table.get(key, default), f"{where}.{key}")


def _int(value, where, low, high):
    return integer(value, where, low, high)


def _loop(table, window, dt, design: LoopDesign) -> LoopConfig:
    """``[loop]``: options over the named loop's (``[study].loop``)."""
    check_keys(table, LOOP_KEYS, "[loop]")
    for key in ("ftc", "load_transfer", "guard", "brake_feedforward", "sensor_fallback",
                "slip_search", "observer_contact"):
        if key in table and not isinstance(table[key], bool):
            raise ValueError(f"[loop].{key} must be true or false")
    for key in ("guard_margin", "friction_bandwidth", "scale_rate", "learn_gate", "target_scale",
                "fallback_target_scale"):
        if key in table and (isinstance(table[key], bool)
                             or not isinstance(table[key], (int, float))
                             or not math.isfinite(table[key]) or table[key] <= 0):
            raise ValueError(f"[loop].{key} must be a positive finite number, got {table[key]!r}")
    for key in ("scale_tracking", "wheel_speed_bound", "guard_hold", "scale_bandwidth",
                "guard_deceleration", "guard_release_force", "slip_search_dither",
                "sensor_suspect", "sensor_suspect_low_speed", "fallback_low_speed_scale",
                "fallback_force_margin", "learn_elasticity"):
        value = table.get(key, 0.0)
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or not math.isfinite(value) or value < 0):
            raise ValueError(f"[loop].{key} must be a finite number >= 0, got {value!r}")
    if "plant_substeps" in table:
        _int(table["plant_substeps"], "[loop].plant_substeps", 1, 100)
    for key in ("controller", "precision", "scale_friction"):
        if key in table and not isinstance(table[key], str):
            raise ValueError(f"[loop].{key} must be a string, got {table[key]!r}")
    capacity = window_capacity(window, dt)
    return LoopConfig(**{**design.loop, **table}, window_capacity=capacity,
                      record_every=0).validated()


def _overrides(table) -> tuple:
    check_keys(table, PARAMETER_TABLE, "[params]")
    for key in ("m", "v0", "w0"):
        if key in table:
            raise ValueError(f"[params].{key}: sample it under [sample] ("
                             f"{'mass' if key == 'm' else 'v0'}); w0 = v0 / R (free rolling)")
    return tuple(sorted((k, _override(k, v)) for k, v in table.items()))


def _override(key, value) -> float:
    """A finite number within :data:`OVERRIDE_FACTOR` of the parameter's default."""
    default = abs(PARAMETER_TABLE[key][0])
    bound = OVERRIDE_FACTOR * default if default > 0 else 1e6
    return number(value, f"[params].{key}", -bound, bound)


def _space(raw, t_final, overrides) -> SampleSpace:
    sample = raw.get("sample", {})
    check_keys(sample, SAMPLE_KEYS, "[sample]")
    dist = lambda key, default: parse_dist(sample.get(key, default), f"[sample].{key}")
    mass = dist("mass", PARAMETER_TABLE["m"][0])
    require_within(mass, "[sample].mass (kg)", 0.0, MASS_MAX, low_open=True)
    v0 = dist("v0", PARAMETER_TABLE["v0"][0])
    v_L = overrides.get("v_L", PARAMETER_TABLE["v_L"][0])
    v_U = overrides.get("v_U", PARAMETER_TABLE["v_U"][0])
    require_within(v0, "[sample].v0 (premise box (v_L, v_U])", v_L, v_U, low_open=True)
    target = None if sample.get("target", "auto") == "auto" else dist("target", 0.1)
    if target is not None:
        require_within(target, "[sample].target (slip lambda*)", 0.0, 1.0, low_open=True,
                       high_open=True)
    scales = {k: dist(k, 1.0) for k in ("noise_scale", "disturbance_scale")}
    for key, value in scales.items():
        require_within(value, f"[sample].{key}", 0.0, SCALE_MAX)
    runway, reported, coefficients = _runway(raw.get("runway", {}))
    faults = raw.get("faults", {})
    check_keys(faults, ("sensor", "actuator"), "[faults]")
    return SampleSpace(mass, v0, runway, reported, coefficients, target, scales["noise_scale"],
                       scales["disturbance_scale"], _channel(faults.get("sensor"), "sensor",
                                                             t_final),
                       _channel(faults.get("actuator"), "actuator", t_final))


def _runway(table):
    keys = ("true", "reported") + COEFFICIENTS + tuple(f"{c}_scale" for c in COEFFICIENTS)
    check_keys(table, keys, "[runway]")
    runway = parse_dist(table.get("true", "dry"), "[runway].true", RUNWAY_NAMES)
    reported = table.get("reported", "true_preset")
    if reported == "true_preset":
        code = REPORTED_TRUE
    elif reported in PRESET_NAMES:
        code = PRESET_NAMES.index(reported)
    else:
        raise ValueError(f"[runway].reported must be 'true_preset' or one of {PRESET_NAMES}, "
                         f"got {reported!r}")
    coefficients = []
    for c in COEFFICIENTS:
        if c in table and f"{c}_scale" in table:
            raise ValueError(f"[runway]: give {c} or {c}_scale, not both")
        mode = "value" if c in table else "scale"
        value = parse_dist(table.get(c if mode == "value" else f"{c}_scale", 1.0),
                           f"[runway].{c if mode == 'value' else c + '_scale'}")
        where = f"[runway].{c}{'' if mode == 'value' else '_scale'}"
        if mode == "scale":
            require_within(value, where, 0.0, SCALE_MAX, low_open=c != "E")
        else:
            low, high = COEFFICIENT_RANGE.get(c, (-SCALE_MAX, SCALE_MAX))
            require_within(value, where, low, high, low_open=c in ("B", "C", "D"))
        coefficients.append((mode, value))
    return runway, code, tuple(coefficients)


def _channel(table, channel, t_final) -> ChannelSpace:
    where = f"[faults.{channel}]"
    table = table or {"kind": "none"}
    check_keys(table, CHANNEL_KEYS, where)
    kind = parse_dist(table.get("kind", "none"), f"{where}.kind", FAULT_NAMES)
    kinds = {FAULT_NAMES[int(v)] for v in possible_values(kind)}
    forbidden = ACTUATOR_ONLY if channel == "sensor" else SENSOR_ONLY
    if kinds & set(forbidden):
        raise ValueError(f"{where}.kind: {sorted(kinds & set(forbidden))} do not apply to the "
                         f"{channel} channel")
    onset = parse_dist(table.get("onset", 0.0), f"{where}.onset")
    if kinds - {"none"}:
        require_within(onset, f"{where}.onset (before t_final)", 0.0, t_final, high_open=True)
    duration = parse_dist(table.get("duration", math.inf), f"{where}.duration")
    require_within(duration, f"{where}.duration", 0.0, low_open=True)
    magnitude = _magnitudes(table.get("magnitude", 0.0), f"{where}.magnitude", kinds)
    frequency = parse_dist(table.get("frequency", 0.0), f"{where}.frequency")
    edge = parse_dist(table.get("edge", 0.0), f"{where}.edge")
    for key, value in (("frequency", frequency), ("edge", edge)):
        require_within(value, f"{where}.{key}", 0.0, FREQUENCY_MAX if key == "frequency"
                       else t_final)
    return ChannelSpace(kind, onset, duration, magnitude, frequency, edge)


def _magnitudes(value, where, kinds) -> tuple:
    """One Dist for all kinds, or a table ``{kind = dist, ...}`` (missing kinds: 0)."""
    per_kind = isinstance(value, dict) and "dist" not in value
    if per_kind:
        check_keys(value, FAULT_NAMES, where)
        dists = [parse_dist(value.get(k, 0.0), f"{where}.{k}") for k in FAULT_NAMES]
    else:
        dists = [parse_dist(value, where)] * len(FAULT_NAMES)
    for kind, dist in zip(FAULT_NAMES, dists) if per_kind else [(None, dists[0])]:
        require_within(dist, where if kind is None else f"{where}.{kind}", -FAULT_MAGNITUDE_MAX,
                       FAULT_MAGNITUDE_MAX)
    if "loss_of_effectiveness" in kinds:
        require_within(dists[FAULT_NAMES.index("loss_of_effectiveness")],
                       f"{where} (loss_of_effectiveness: fraction)", 0.0, 1.0)
    return tuple(dists)


def _gains(table, base_dir) -> GainsSpec:
    if table is None:
        raise ValueError("[gains] is required: file = 'gains.npz', files = {dry = ..}, or "
                         "design = 'theorem3'")
    check_keys(table, ("file", "files", "design", "fa_update", "polytope"), "[gains]")
    given = [k for k in ("file", "files", "design") if k in table]
    if len(given) != 1:
        raise ValueError(f"[gains]: give exactly one of file, files, design (got {given})")
    if "polytope" in table and "design" not in table:
        raise ValueError("[gains].polytope needs design = 'theorem2', 'theorem3' or "
                         "'theorem4': a gains file carries the box it was designed over")
    if "design" in table:
        for key in ("design", "fa_update"):
            if key in table and not isinstance(table[key], str):
                raise ValueError(f"[gains].{key} must be a string, got {table[key]!r}")
        polytope = _polytope(table.get("polytope"), str(table["design"]))
        return GainsSpec(design=str(table["design"]), fa_update=str(table.get("fa_update",
                                                                               "paper")),
                         polytope=polytope)
    if "file" in table:
        path_value(table["file"], "[gains].file")
    files = table.get("files") or {p: table["file"] for p in PRESET_NAMES}
    if not isinstance(files, dict):
        raise ValueError("[gains].files must be a table {preset = path}")
    check_keys(files, PRESET_NAMES, "[gains].files")
    for preset, value in files.items():
        path_value(value, f"[gains].files.{preset}")
    resolve = lambda p: str((Path(base_dir) / p).resolve()) if not Path(p).is_absolute() else p
    return GainsSpec(files=tuple(sorted((k, resolve(v)) for k, v in files.items())))


def _polytope(table, design: str) -> tuple:
    """``[gains].polytope = { m = [low, high], c_b = [low, high] }`` (kg, N/m)."""
    if table is None:
        return ()
    from synthesis.scaling import POLYTOPE_FIELDS

    if not isinstance(table, dict):
        raise ValueError("[gains].polytope must be a table { m = [low, high], c_b = [low, high] }")
    check_keys(table, POLYTOPE_FIELDS, "[gains].polytope")
    if design not in ("theorem2", "theorem3", "theorem4"):
        raise ValueError(f"[gains].polytope: supported for design = 'theorem2', 'theorem3' or "
                         f"'theorem4', not {design!r}")
    out = []
    for name in POLYTOPE_FIELDS:
        if name not in table:
            continue
        where = f"[gains].polytope.{name}"
        pair = table[name]
        if not (isinstance(pair, list) and len(pair) == 2):
            raise ValueError(f"{where} must be [low, high], got {pair!r}")
        low, high = (number(v, where, 0.0, 1e12, low_open=True) for v in pair)
        if low > high:
            raise ValueError(f"{where}: low {low:g} is above high {high:g}")
        out.append((name, (low, high)))
    return tuple(out)


def check_polytope_covers(study) -> None:
    """The sampled mass must lie in the box the designed gains are certified over."""
    box = dict(study.gains.polytope)
    if "m" in box:
        require_within(study.space.mass, f"[sample].mass (inside [gains].polytope.m = "
                       f"[{box['m'][0]:g}, {box['m'][1]:g}])", *box["m"])


def _thresholds(table, base_dir) -> ThresholdSpec:
    check_keys(table, THRESHOLD_KEYS, "[thresholds]")
    calibrate_on = table.get("calibrate_on", "fault_free")
    if calibrate_on not in CALIBRATE_ON:
        raise ValueError(f"[thresholds].calibrate_on must be one of {CALIBRATE_ON}, got "
                         f"{calibrate_on!r}")
    if "passes" in table and ("values" in table or "file" in table):
        raise ValueError("[thresholds].passes is the number of calibration passes: it needs "
                         "calibrated thresholds, not values or file")
    if "values" in table:
        values = table["values"]
        if not isinstance(values, list) or len(values) != 2:
            raise ValueError(f"[thresholds].values must be [J1_th, J2_th], got {values!r}")
        values = [number(v, f"[thresholds].values[{i}]", 0.0, low_open=True)
                  for i, v in enumerate(values)]
        return ThresholdSpec(values=(values[0], values[1]))
    if "file" in table:
        path = Path(path_value(table["file"], "[thresholds].file"))
        return ThresholdSpec(file=str(path if path.is_absolute() else Path(base_dir) / path))
    spec = ThresholdSpec(mode=_per_channel(table, "mode", "sup", _mode),
                         margin=_per_channel(table, "margin", 1.5, number),
                         false_alarm_rate=_per_channel(table, "false_alarm_rate", 0.01, number),
                         calibration_runs=_int(table.get("calibration_runs", 64),
                                               "[thresholds].calibration_runs", 1, 10**7),
                         calibrate_on=calibrate_on,
                         passes=_int(table.get("passes", 1), "[thresholds].passes", 1, 10))
    for channel in range(2):
        mode, margin, rate = spec.channel(channel)
        if mode == "sup" and not margin >= 1.0:
            raise ValueError(f"[thresholds].margin must be >= 1, got {margin}")
        if mode == "quantile" and not 0 < rate < 1:
            raise ValueError(f"[thresholds].false_alarm_rate must be in (0, 1), got {rate}")
    return spec


def _mode(value, field: str) -> str:
    if value not in THRESHOLD_MODES:
        raise ValueError(f"{field} must be one of {THRESHOLD_MODES}, got {value!r}")
    return value


def _per_channel(table, key: str, default, parse):
    """One value for both channels, or a pair ``[J1, J2]`` (a tuple in the spec)."""
    value = table.get(key, default)
    if isinstance(value, list):
        if len(value) != 2:
            raise ValueError(f"[thresholds].{key} must be one value or [J1, J2], got {value!r}")
        return tuple(parse(v, f"[thresholds].{key}[{i}]") for i, v in enumerate(value))
    return parse(value, f"[thresholds].{key}")


def _space_json(space: SampleSpace) -> dict:
    out = {"mass": dist_to_json(space.mass), "v0": dist_to_json(space.v0),
           "runway": dist_to_json(space.runway, RUNWAY_NAMES),
           "reported": "true_preset" if space.reported == REPORTED_TRUE
           else PRESET_NAMES[space.reported],
           "coefficients": {c: [m, dist_to_json(d)] for c, (m, d)
                            in zip(COEFFICIENTS, space.coefficients)},
           "target": "auto" if space.target is None else dist_to_json(space.target),
           "noise_scale": dist_to_json(space.noise_scale),
           "disturbance_scale": dist_to_json(space.disturbance_scale)}
    for channel in ("sensor", "actuator"):
        ch = getattr(space, channel)
        out[channel] = {"kind": dist_to_json(ch.kind, FAULT_NAMES),
                        **{k: dist_to_json(getattr(ch, k)) for k in ("onset", "duration",
                                                                     "frequency", "edge")},
                        "magnitude": {k: dist_to_json(d) for k, d in zip(FAULT_NAMES,
                                                                          ch.magnitude)}}
    return out


__all__ = ["GainsSpec", "Study", "ThresholdSpec", "load_study", "parse_study", "fixed", "Dist",
           "support"]
