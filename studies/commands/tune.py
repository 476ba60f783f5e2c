"""``eabs tune``: gradient tuning of thresholds and window t* (see ``DESCRIPTION``)."""
from __future__ import annotations

from pathlib import Path

from studies.commands import add_command

DESCRIPTION = """\
Tune the detection thresholds and the residual window t* (and optionally the LMI scalars of
Theorem 1 or 2) by gradient descent through the differentiable closed loop, from a TOML file
(studies/examples/tune.toml documents every key).

Writes DIR/tuned.json (thresholds, t*, history), DIR/loss_history.png, DIR/heldout.json
(exact metrics, initial against tuned, on held-out seeds) and DIR/gains.npz (the certified
gains used), and prints the before/after table.
"""


def register(subparsers) -> None:
    parser = add_command(subparsers, "tune", "gradient tuning of thresholds and t*", DESCRIPTION)
    parser.add_argument("--config", required=True, type=Path,
                        help="tuning TOML file (required)")
    parser.add_argument("--out", required=True, type=Path,
                        help="output directory (required; created if missing)")
    parser.set_defaults(func=run)


def run(args) -> int:
    from studies.tuning import load_config, run_tuning

    from studies.progress import status, wrote

    def log(text: str) -> None:
        """Print a line of the tuning log; the progress ticker repeats its first 90
        characters while the next step runs."""
        print(text, flush=True)
        status(text.strip().splitlines()[0][:90] if text.strip() else "tuning")

    config = load_config(args.config)      # ValueError before any long work
    run_tuning(config, args.out, log=log)
    wrote([args.out / n for n in ("tuned.json", "heldout.json", "loss_history.png", "gains.npz")
           if (args.out / n).exists()])
    return 0
