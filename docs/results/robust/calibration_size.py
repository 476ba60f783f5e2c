"""How many calibration landings a threshold rule needs (``README.md`` beside this file).

``python docs/results/robust/calibration_size.py OUT_DIR [LANDINGS ...]`` reads an ``eabs
montecarlo`` output folder and takes the J1 peaks of its runs without a sensor fault (and the
J2 peaks of its runs without an actuator fault) as the population a calibration draws from.
For each calibration size (landings; default 400 1000 2000 4096) it draws, 4,000 times, as
many channel-healthy peaks as that many landings of the study's fault mix hold on average,
applies the study's ``[thresholds]`` rule of that channel (the ``1 - false_alarm_rate``
quantile or ``sup x margin``, ``eabs_jax.closed_loop.thresholds.thresholds_from_peaks``; for
a quantile rule also the sup of the draw, ``sup x 1``) and
prints the false-alarm rate each threshold gives on the whole population (mean, 90th and 95th
percentile over the draws) and the share of faulty runs whose peak stays below it.

The study's runs were flown at its own thresholds, and a run that alarmed flew the degraded
mode after its alarm; its peak is still at or above the study's threshold, so the rates are
exact for thresholds at or below it and an estimate above it.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from eabs_jax.closed_loop.thresholds import thresholds_from_peaks

DRAWS = 4000
CHANNELS = (("sensor", "peak_J1"), ("actuator", "peak_J2"))


def threshold_rule(thresholds: dict, channel: int) -> tuple[str, float, float]:
    """``(mode, margin, false_alarm_rate)`` of one channel from the ``thresholds`` entry of a
    ``meta.json`` (a calibrated study's)."""
    spec = thresholds["key"]

    def pick(value):
        return value[channel] if isinstance(value, list) else value

    return pick(spec["mode"]), pick(spec["margin"]), pick(spec["false_alarm_rate"])


def calibration_spread(healthy_peaks, faulty_peaks, draw_size: int, rule, rng) -> dict:
    """False-alarm rate on the population of thresholds calibrated on ``draw_size`` peaks
    drawn with replacement (mean and upper percentiles over the draws), and the mean share of
    faulty runs below the threshold."""
    healthy_peaks = np.sort(np.asarray(healthy_peaks, float))
    faulty_peaks = np.asarray(faulty_peaks, float)
    false_alarms, missed = np.empty(DRAWS), np.empty(DRAWS)
    for i in range(DRAWS):
        draw = rng.choice(healthy_peaks, draw_size, replace=True)
        threshold = thresholds_from_peaks(np.stack([draw, draw], axis=1), *rule)[0]
        false_alarms[i] = 1.0 - np.searchsorted(healthy_peaks, threshold) / healthy_peaks.size
        missed[i] = np.mean(faulty_peaks < threshold)
    return {"false_alarm_mean": false_alarms.mean(),
            "false_alarm_p90": np.quantile(false_alarms, 0.90),
            "false_alarm_p95": np.quantile(false_alarms, 0.95),
            "missed_mean": missed.mean()}


def main(argv: list[str]) -> None:
    out, sizes = Path(argv[0]), [int(n) for n in argv[1:]] or [400, 1000, 2000, 4096]
    thresholds = json.loads((out / "meta.json").read_text())["thresholds"]
    table = pq.read_table(out / "runs.parquet").to_pandas()
    rng = np.random.default_rng(0)
    print(f"{out}: {len(table)} runs, calibrated on {thresholds['calibration_runs']} landings: "
          f"J1_th {thresholds['J1_th']:.4g}, J2_th {thresholds['J2_th']:.4g}")
    print("| channel | rule | calibration landings | healthy peaks drawn | false alarms: mean | "
          "90th pct | 95th pct | missed (peak below) |")
    print("|---|---|---|---|---|---|---|---|")
    for channel, (name, column) in enumerate(CHANNELS):
        healthy = table[f"{name}_kind"] == "none"
        rule = threshold_rule(thresholds, channel)
        rules = [rule] + ([("sup", 1.0, rule[2])] if rule[0] == "quantile" else [])
        for rule, landings in ((r, n) for r in rules for n in sizes):
            described = (f"quantile {1 - rule[2]:g}" if rule[0] == "quantile"
                         else f"sup x {rule[1]:g}")
            draw_size = max(1, round(landings * healthy.mean()))
            row = calibration_spread(table.loc[healthy, column], table.loc[~healthy, column],
                                     draw_size, rule, rng)
            print(f"| {name} | {described} | {landings} | {draw_size} | "
                  f"{row['false_alarm_mean']:.4f} | {row['false_alarm_p90']:.4f} | "
                  f"{row['false_alarm_p95']:.4f} | {row['missed_mean']:.4f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
