"""``eabs bench [--quick] --out DIR``: benchmark of the closed loop.

Writes ``DIR/bench.json`` (every measurement, min/median/max over repeats) and
``DIR/bench.png`` (throughput against batch size and device count).  ``--quick`` finishes in
about two minutes; the full mode takes longer.  Measurements only: nothing is asserted.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from studies.commands import add_command


#: The summary lines ``eabs bench`` prints: (summary key, what it compares).
HEADLINES = (("robust_over_numpy", "the default runway-robust loop over its numpy peer"),
             ("speedup_vs_numpy", "the paper's loop over its numpy peer"),
             ("speedup_vs_scipy", "the paper's loop over scipy per run"),
             ("speedup_vs_diffrax", "the paper's loop over diffrax, the same RK4"),
             ("fraction_of_peak", "achieved of the float64 matmul peak, the paper's loop"),
             ("grad_over_forward", "gradient over forward time, no checkpointing"))


def register(subparsers) -> None:
    parser = add_command(
        subparsers, "bench", "benchmark against numpy, scipy, diffrax",
        "Throughput of the closed loop (closed-loop steps per second) against a vectorised\n"
        "numpy loop, scipy per run and diffrax with the same RK4, at batch sizes 1-4096; the\n"
        "fraction of float64 matmul peak, the cost of a gradient and device scaling (the\n"
        "paper's loop); the loop variants (digital, float32, the default runway-robust loop)\n"
        "and the robust loop against its own numpy peer.\n"
        "Writes DIR/bench.json (min/median/max over repeats) and DIR/bench.png. Measurements\n"
        "only: nothing is asserted. --quick takes about two minutes, the full mode longer.")
    parser.add_argument("--quick", action="store_true", help="small sizes (about 2 minutes)")
    parser.add_argument("--out", required=True, type=Path,
                        help="output directory (required; created if missing)")
    parser.add_argument("--sizes", default=None, help=argparse.SUPPRESS)  # JSON overrides (tests)
    parser.set_defaults(func=run)


def run(args) -> int:
    from studies.bench.core import run_bench

    import json

    overrides = json.loads(args.sizes) if args.sizes else None
    from studies.progress import stage, wrote

    with stage("benchmark (quick)" if args.quick else "benchmark"):
        result = run_bench(args.quick, args.out, overrides=overrides)
    s = result["summary"]
    print("speed-ups are ratios of closed-loop steps per second (min, median, max over "
          "repeats, at the largest batch timed)")
    for name, what in HEADLINES:
        v = s[name]
        if v:
            batch = s.get(f"{name}_batch")
            at = f", batch {batch}" if batch is not None else ""
            print(f"{name} ({what}{at}): min {v['min']:.4g}, median {v['median']:.4g}, "
                  f"max {v['max']:.4g}")
    wrote([args.out / "bench.json", args.out / "bench.png"])
    return 0
