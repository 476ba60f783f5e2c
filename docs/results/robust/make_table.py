"""Tables of the robustness study (``README.md`` beside this file).

``python docs/results/robust/make_table.py OUT_DIR [OUT_DIR ...]`` reads each ``eabs
montecarlo`` output folder (``summary.json`` and the run table) and prints, per design: the
overall rates with their binomial 95 % intervals, per-runway-family lock-up and anti-skid
efficiency, per-channel false alarms and detection per fault kind with the smallest fault
size above which at least 95 % of the faults are detected (rad/s, rad/s per s, A, A/s, or the
lost fraction).  With ``--paired`` the first and the last folder are compared run by run as
the FTC and the no-FTC loop on the same samples.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def _rate(entry) -> str:
    return (f"{entry['rate']:.4f} ({entry['k']}/{entry['n']}; "
            f"{entry['ci'][0]:.4f}-{entry['ci'][1]:.4f})")


def _fraction(values) -> str:
    values = np.asarray(values, bool)
    return f"{values.mean():.4f} ({values.sum()}/{values.size})"


def smallest_detected_size(magnitude, detected, level: float = 0.95) -> float:
    """Smallest |magnitude| m such that the faults of size >= m are detected in at least
    ``level`` of the runs (NaN when no such m)."""
    size, hit = np.abs(np.asarray(magnitude, float)), np.asarray(detected, bool)
    order = np.argsort(size)[::-1]
    rate = np.cumsum(hit[order]) / np.arange(1, size.size + 1)  # runs with size >= size[i]
    ok = np.nonzero(rate >= level)[0]
    return float(size[order][ok[-1]]) if ok.size else float("nan")


def design_tables(out: Path) -> str:
    summary = json.loads((out / "summary.json").read_text())
    table = pq.read_table(sorted((out / "parts").rglob("*.parquet"))).to_pandas()
    j1, j2 = summary["thresholds"]
    lines = [f"### {out.name}", "",
             f"J1_th / J2_th {j1:.3g} / {j2:.3g}; false alarms (fault-free runs) "
             f"{_rate(summary['false_alarm_rate'])}; missed detections "
             f"{_rate(summary['missed_detection_rate'])}; isolation accuracy "
             f"{_rate(summary['isolation']['accuracy'])}; lock-up {_rate(summary['lockup_rate'])}",
             "", "| runway family | runs | lock-up (95 % interval) | efficiency median | p5 |",
             "|---|---|---|---|---|"]
    for runway, rows in table.groupby("runway"):
        eff = rows.anti_skid_efficiency
        lines.append(f"| {runway} | {len(rows)} | {_rate(summary['by_runway'][runway]['lockup_rate'])}"
                     f" | {np.median(eff):.3f} | {np.quantile(eff, 0.05):.3f} |")
    lines += ["", "| channel | false alarms (runs without a fault on it) | detected, per fault kind |",
              "|---|---|---|"]
    for channel in ("sensor", "actuator"):
        healthy = table[table[f"{channel}_kind"] == "none"]
        faulty = table[table[f"{channel}_kind"] != "none"]
        kinds = ", ".join(
            f"{kind} {_fraction(rows[f'{channel}_detected'])}"
            + ("" if kind == "stuck" else " (95 % from "
               f"{smallest_detected_size(rows[f'{channel}_magnitude'], rows[f'{channel}_detected']):.3g})")
            for kind, rows in faulty.groupby(f"{channel}_kind"))
        lines.append(f"| {channel} | {_fraction(healthy[f'{channel}_false_alarm'])} | {kinds} |")
    return "\n".join(lines)


def _runs(out: Path):
    return pq.read_table(sorted((out / "parts").rglob("*.parquet"))).to_pandas() \
        .set_index("run_index").sort_index()


def paired_ftc(ftc: Path, no_ftc: Path) -> str:
    """FTC against no FTC on the same samples (faulty runs): lock-ups that only the FTC loop
    has, and the anti-skid efficiency difference (the friction used over the braking phase; it
    stands in for the stopping distance where the horizon ends before the landings stop), and
    where both loops stop within the horizon, their stopping distances.  The FTC folder may
    hold more runs than the no-FTC one: the comparison is on the no-FTC folder's runs."""
    a, b = _runs(ftc), _runs(no_ftc)
    assert b.index.isin(a.index).all(), "not the same samples"
    a = a.loc[b.index]
    assert np.allclose(a.mass, b.mass), "not the same samples"
    faulty = (a.sensor_kind != "none") | (a.actuator_kind != "none")
    lock_a, lock_b = a.lockup.astype(bool), b.lockup.astype(bool)
    worse = (a.anti_skid_efficiency < b.anti_skid_efficiency - 0.01)[faulty]
    return "\n".join([
        f"### FTC ({ftc.name}) against no FTC ({no_ftc.name}), same samples", "",
        f"lock-up: FTC {int(lock_a.sum())}, no FTC {int(lock_b.sum())}, FTC only "
        f"{int((lock_a & ~lock_b).sum())}, no FTC only {int((lock_b & ~lock_a).sum())}; "
        f"faulty runs where the FTC loop uses more than 1 % less friction: "
        f"{_fraction(worse)}; median efficiency difference FTC - no FTC on faulty runs "
        f"{np.median((a.anti_skid_efficiency - b.anti_skid_efficiency)[faulty]):+.4f}; "
        f"isolation accuracy FTC {a.isolation_correct.mean():.4f}, no FTC "
        f"{b.isolation_correct.mean():.4f}"] + _paired_distances(a, b, faulty))


def _paired_distances(a, b, faulty) -> list[str]:
    """Stopping distances of the faulty runs that both loops stop within the horizon."""
    both = faulty & a.stopping_distance.notna() & b.stopping_distance.notna()
    if not both.any():
        return []
    ratio = (a.stopping_distance / b.stopping_distance)[both]
    only = [int((faulty & a.stopping_distance.notna() & b.stopping_distance.isna()).sum()),
            int((faulty & a.stopping_distance.isna() & b.stopping_distance.notna()).sum())]
    return ["", f"stopping distance, faulty runs that both loops stop within the horizon "
            f"({int(both.sum())}; FTC only stops {only[0]}, no FTC only {only[1]}): FTC more "
            f"than 1 % longer in {_fraction(ratio > 1.01)}; FTC / no FTC median "
            f"{np.median(ratio):.4f}, 95th percentile {np.quantile(ratio, 0.95):.4f}, 99th "
            f"{np.quantile(ratio, 0.99):.4f}"]


if __name__ == "__main__":
    outs = [Path(arg) for arg in sys.argv[1:] if arg != "--paired"]
    print("\n\n".join(design_tables(out) for out in outs))
    if "--paired" in sys.argv:
        print("\n" + paired_ftc(outs[0], outs[-1]))
