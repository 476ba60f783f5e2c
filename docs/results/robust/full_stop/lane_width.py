"""Cost of the study's landings against the lane width (``README.md``, section "Speed").

``python docs/results/robust/full_stop/lane_width.py N WIDTH [WIDTH ...]`` builds the chunk
runner of ``studies/bench/cpu_study.toml`` with a chunk of ``N`` landings for each lane width,
compiles each, then flies the main stream's landings ``[OFFSET, OFFSET + N)`` once per width
in the order given (``--offset``, default 0) and prints the wall time of each; with two widths
it also names the columns whose values differ between them.  Run it under
``XLA_FLAGS=--xla_force_host_platform_device_count=2`` for the two-device layout, or as two
processes pinned one per core (``taskset -c 0 ... --offset 0`` and ``taskset -c 1 ...
--offset N``) for the two-process one.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from eabs_jax.batch import base_key  # noqa: E402
from eabs_jax.closed_loop import default_evaluation  # noqa: E402
from studies.montecarlo.driver import RunOptions, make_runner  # noqa: E402
from studies.montecarlo.study import load_study  # noqa: E402
from studies.montecarlo.study_gains import study_gains  # noqa: E402

ROOT = Path(__file__).resolve().parents[4]


def main(n: int, widths: list[int], offset: int) -> None:
    study = load_study(ROOT / "studies" / "bench" / "cpu_study.toml")
    gains = study_gains(study)
    key = base_key(study.seed)
    evaluation = default_evaluation(study.window, (np.inf, np.inf), study.eval_start)
    runners = {}
    for width in dict.fromkeys(widths):
        options = RunOptions(out=Path("."))
        runner = make_runner(dataclasses.replace(study, chunk_size=n, lane_width=width), gains,
                             options)
        start = time.perf_counter()
        runner.compile(key, evaluation)
        print(f"lane width {width}: chunk {runner.chunk_size} on {len(jax.devices())} "
              f"device(s), compiled in {time.perf_counter() - start:.1f} s", flush=True)
        runners[width] = runner
    metrics = {}
    for width in widths:
        start = time.perf_counter()
        metrics.setdefault(width, runners[width].run(key, np.arange(offset, offset + n),
                                                     evaluation).metrics)
        print(f"lane width {width}: {n} landings from {offset} in "
              f"{time.perf_counter() - start:.1f} s", flush=True)
    if len(metrics) == 2:
        a, b = metrics.values()
        for name in a._fields:
            x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                print(f"  {name} differs: largest difference {np.nanmax(np.abs(x - y)):.3g}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("n", type=int)
    parser.add_argument("widths", type=int, nargs="+")
    parser.add_argument("--offset", type=int, default=0)
    args = parser.parse_args()
    main(args.n, args.widths, args.offset)
