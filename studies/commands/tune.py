"""``eabs tune``: tune the detection thresholds and window t* by gradient descent through the
differentiable closed loop (issue 6), from a TOML file (see studies/examples/tune.toml).

Writes ``DIR/tuned.json`` (thresholds, t*, history), ``DIR/loss_history.png``,
``DIR/heldout.json`` (exact metrics, initial vs tuned, on held-out seeds) and ``DIR/gains.npz``
(the certified gains used), and prints the before/after table.
"""
from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("tune", help="gradient tuning of thresholds and t*",
                                   description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True, type=Path, help="tuning TOML file")
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.set_defaults(func=run)


def run(args) -> int:
    from studies.tuning import load_config, run_tuning

    config = load_config(args.config)      # ValueError before any long work
    run_tuning(config, args.out)
    return 0
