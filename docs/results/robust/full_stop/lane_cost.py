"""Cost of one lane against its number of live landings (``README.md`` beside this file).

``python docs/results/robust/full_stop/lane_cost.py [COUNTS ...]`` builds the chunk runner of
``studies/bench/cpu_study.toml`` with a chunk of one lane (4,096 landings), compiles it, and
flies the calibration stream's first ``n`` landings for each ``n`` of COUNTS (default 400,
4096, 400): the rest of the lane is padding.  Prints the wall time of each chunk, how many of
its live landings stopped, and the latest stopping time.
"""
from __future__ import annotations

import dataclasses
import sys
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


def main(counts) -> None:
    study = load_study(ROOT / "studies" / "bench" / "cpu_study.toml")
    study = dataclasses.replace(study, chunk_size=study.lane_width)
    runner = make_runner(study, study_gains(study), RunOptions(out=Path(".")))
    key = base_key(study.seed, calibration=True)
    evaluation = default_evaluation(study.window, (np.inf, np.inf), study.eval_start)
    t0 = time.perf_counter()
    runner.compile(key, evaluation)
    print(f"chunk {runner.chunk_size}, lane width {study.lane_width}: compiled in "
          f"{time.perf_counter() - t0:.1f} s")
    for n in counts:
        t0 = time.perf_counter()
        stop = np.asarray(runner.run(key, np.arange(n), evaluation).metrics.stopping_time)
        stopped = np.isfinite(stop)
        print(f"{n:5d} live: {time.perf_counter() - t0:6.1f} s, {stopped.sum()} stopped "
              f"(latest at {stop[stopped].max():.2f} s), {(~stopped).sum()} never stop")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [400, 4096, 400])
