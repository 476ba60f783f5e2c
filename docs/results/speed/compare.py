"""Paired comparison of two studies over the same samples (run index by run index):
``python docs/results/speed/compare.py CONTINUOUS_DIR DIGITAL_DIR`` prints a markdown table
of per-run alarm agreement, detection-delay and distance differences, and each study's rates."""
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def load(directory):
    table = pq.read_table(Path(directory) / "runs.parquet").to_pydict()
    summary = json.loads((Path(directory) / "summary.json").read_text())
    return {k: np.asarray(v) for k, v in table.items()}, dict(
        zip(("J1_th", "J2_th"), summary["thresholds"]))


def main(a_dir, b_dir):
    (a, th_a), (b, th_b) = load(a_dir), load(b_dir)
    assert np.array_equal(a["run_index"], b["run_index"]), "the studies cover other runs"
    for key in ("mass", "v0", "runway_D", "sensor_magnitude", "actuator_onset"):
        assert np.array_equal(a[key], b[key], equal_nan=True), f"samples differ in {key}"
    n = a["run_index"].size
    rows = [("runs", n, n, ""),
            ("thresholds J1 / J2", f"{th_a['J1_th']:.3g} / {th_a['J2_th']:.3g}",
             f"{th_b['J1_th']:.3g} / {th_b['J2_th']:.3g}", "")]
    for key in ("sensor_alarm", "actuator_alarm", "isolation_correct", "lockup"):
        same = np.mean(a[key].astype(bool) == b[key].astype(bool))
        rows.append((key, int(a[key].astype(bool).sum()), int(b[key].astype(bool).sum()),
                     f"same decision in {100 * same:.2f} % of runs"))
    for key in ("sensor_false_alarm", "actuator_false_alarm"):
        rows.append((key, int(a[key].astype(bool).sum()), int(b[key].astype(bool).sum()), ""))
    for key in ("sensor_detect_delay", "actuator_detect_delay"):
        both = np.isfinite(a[key]) & np.isfinite(b[key])
        diff = np.abs(a[key][both] - b[key][both])
        rows.append((f"{key} median (s)", f"{np.median(a[key][both]):.3f}",
                     f"{np.median(b[key][both]):.3f}",
                     f"abs. difference median {np.median(diff):.4f} s, 95th pct "
                     f"{np.quantile(diff, 0.95):.4f} s, max {np.max(diff):.4f} s over "
                     f"{both.sum()} runs"))
    for key in ("stopping_distance", "anti_skid_efficiency"):
        both = np.isfinite(a[key]) & np.isfinite(b[key])
        rel = np.abs(b[key][both] / a[key][both] - 1)
        rows.append((f"{key} median", f"{np.median(a[key][both]):.4g}",
                     f"{np.median(b[key][both]):.4g}",
                     f"relative abs. difference median {100 * np.median(rel):.3f} %, 99th pct "
                     f"{100 * np.quantile(rel, 0.99):.3f} %, max {100 * np.max(rel):.3f} % over "
                     f"{both.sum()} runs"))
    print(f"| quantity | {Path(a_dir).name} | {Path(b_dir).name} | paired |")
    print("|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(str(c) for c in row) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:3])
