"""Per-run samples and metrics as flat named columns (one row per run).

Every sampled parameter and every :class:`RunMetrics` field becomes a column; derived
columns add the isolation outcome: ``truth`` and ``isolation`` in none/sensor/actuator/both
(which channels carry a fault; which J fired after the evaluation start), per-channel
``*_detected`` (an alarm at/after that channel's own onset) and ``status_name``.
"""
from __future__ import annotations

import numpy as np

from eabs_jax.batch.sampling import FAULT_NAMES, PRESET_NAMES, RUNWAY_NAMES, RunSample
from eabs_jax.closed_loop.metrics import STATUS_NAMES, RunMetrics

ISOLATION_CLASSES = ("none", "sensor", "actuator", "both")
FAULT_FIELDS = ("kind", "onset", "duration", "magnitude", "frequency", "edge")


def isolation_class(sensor, actuator) -> np.ndarray:
    """Vectorised class name from two boolean arrays."""
    code = np.asarray(sensor, bool).astype(int) + 2 * np.asarray(actuator, bool).astype(int)
    return np.asarray(ISOLATION_CLASSES, dtype=object)[code]


def to_columns(samples: RunSample, metrics: RunMetrics) -> dict[str, np.ndarray]:
    """Flat columns (numpy arrays, strings as object arrays) for one batch of runs."""
    names = lambda table, codes: np.asarray(table, dtype=object)[np.asarray(codes, int)]
    cols: dict[str, np.ndarray] = {
        "run_index": np.asarray(samples.run_index, np.int64),
        "runway": names(RUNWAY_NAMES, samples.runway),
        "reported": names(PRESET_NAMES, samples.reported),
    }
    for field in samples.curve._fields:
        cols[f"runway_{field}"] = np.asarray(getattr(samples.curve, field), float)
    for field in ("mass", "v0", "target", "noise_scale", "disturbance_scale"):
        cols[field] = np.asarray(getattr(samples, field), float)
    for channel in ("sensor", "actuator"):
        profile = getattr(samples, channel)
        cols[f"{channel}_kind"] = names(FAULT_NAMES, profile.kind)
        for field in FAULT_FIELDS[1:]:
            cols[f"{channel}_{field}"] = np.asarray(getattr(profile, field), float)
    for field in RunMetrics._fields:
        value = np.asarray(getattr(metrics, field))
        cols[field] = value.astype(bool) if value.dtype == bool else (
            value.astype(np.int32) if field == "status" else value.astype(float))
    sensor_fault = np.asarray(samples.sensor.kind) != 0
    actuator_fault = np.asarray(samples.actuator.kind) != 0
    cols["status_name"] = np.asarray([STATUS_NAMES[int(s)] for s in cols["status"]], dtype=object)
    cols["truth"] = isolation_class(sensor_fault, actuator_fault)
    cols["isolation"] = isolation_class(cols["sensor_alarm"], cols["actuator_alarm"])
    cols["isolation_correct"] = cols["truth"] == cols["isolation"]
    cols["sensor_detected"] = np.isfinite(cols["sensor_detect_delay"])
    cols["actuator_detected"] = np.isfinite(cols["actuator_detect_delay"])
    return cols
