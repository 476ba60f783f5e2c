"""Table of the runway-robust loop variants (``README.md`` beside this file).

``python docs/results/robust_options/make_table.py OUT_ROOT`` reads ``OUT_ROOT/out_<variant>/``
(the ``eabs montecarlo`` output of each ``<variant>.toml`` here: the same 400 samples) and
prints the Markdown table; each variant's ``summary.json`` is copied next to its TOML.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

HERE = Path(__file__).resolve().parent
VARIANTS = ("paper", "robust", "robust5", "robust6", "robust2", "robust3", "robust4",
            "healthy_channel_thresholds", "brake_prediction", "brake_prediction_full_target",
            "speed_bound_fallback", "quantile_thresholds", "sup_margin_125")


def _rate(entry) -> str:
    return f"{entry['rate']:.3f} ({entry['k']}/{entry['n']})"


def main(root: Path) -> None:
    rows = ["| variant | J1_th / J2_th | false alarms | missed detections | isolation accuracy | "
            "lock-up dry / wet / snow / ice | efficiency median (p5) |", "|---|---|---|---|---|---|---|"]
    for name in VARIANTS:
        out = root / f"out_{name}"
        if not (out / "summary.json").exists():
            continue
        summary = json.loads((out / "summary.json").read_text())
        shutil.copy(out / "summary.json", HERE / f"{name}.summary.json")
        table = pq.read_table(sorted((out / "parts").rglob("*.parquet"))).to_pandas()
        locks = " / ".join(_rate(summary["by_runway"][r]["lockup_rate"])
                           for r in ("dry", "wet", "snow", "ice"))
        eff = (f"{np.median(table.anti_skid_efficiency):.3f} "
               f"({np.quantile(table.anti_skid_efficiency, 0.05):.3f})"
               if "anti_skid_efficiency" in table else "-")
        title = (HERE / f"{name}.toml").read_text().split('name = "')[1].split('"')[0]
        rows.append(f"| {title} | {summary['thresholds'][0]:.3g} / {summary['thresholds'][1]:.3g} | "
                    f"{_rate(summary['false_alarm_rate'])} | "
                    f"{_rate(summary['missed_detection_rate'])} | "
                    f"{_rate(summary['isolation']['accuracy'])} | {locks} | {eff} |")
    print("\n".join(rows))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
