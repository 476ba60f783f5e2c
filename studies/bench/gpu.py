"""Throughput of the loop variants against batch size up to 1e6 runs, for a GPU:
``python -m studies.bench.gpu --out DIR [--batches 4096,...] [--steps N] [--variants ...]
[--numpy-batches 1,4096]``.

The loops of :func:`studies.bench.core.loop_variants` (paper and runway-robust, continuous and
digital) over batches of PRNG keys, each batch wider than ``--lane`` run as ``lax.map`` over
lanes of that width (device memory stays that of one lane).  Writes ``DIR/gpu_bench.json``:
devices, steps/s per variant and batch (each repeat), compile seconds and the paired ratios.
Measurements only; ``studies/bench/gpu.sh`` runs it with the 1e5-landing study.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

DEFAULT_BATCHES = (4096, 65536, 1048576)
DEFAULT_VARIANTS = ("continuous", "robust", "robust_digital")


def measure(batches, steps: int, lane: int, repeats: int, variants=DEFAULT_VARIANTS,
            log=print, numpy_batches=(), numpy_steps: int = 50) -> dict:
    """:func:`studies.bench.core.bench_variants` at GPU sizes, with the devices it ran on;
    the numpy peer of the robust loop at ``numpy_batches`` (none by default: on a CPU it is
    the peer of ``robust_over_numpy``, at GPU sizes it would take hours)."""
    import jax

    from studies.bench.core import DT, Setup, bench_variants

    setup = Setup("design")
    cfg = dict(steps=steps, repeats=repeats, lane=lane, variant_batches=list(batches),
               variants=list(variants), numpy_batches=list(numpy_batches),
               numpy_steps=numpy_steps)
    return {"devices": [str(d) for d in jax.devices()], "jax": jax.__version__, "dt": DT,
            "gains": setup.gains_source, **bench_variants(setup, cfg, log)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--batches", default=",".join(map(str, DEFAULT_BATCHES)))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--lane", type=int, default=131072)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                        help="comma-separated names of studies.bench.core.loop_variants")
    parser.add_argument("--numpy-batches", default="",
                        help="comma-separated batches at which the numpy peer of the robust "
                             "loop is timed too (default: none)")
    parser.add_argument("--numpy-steps", type=int, default=50)
    args = parser.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    start = time.perf_counter()
    result = measure([int(b) for b in args.batches.split(",")], args.steps, args.lane,
                     args.repeats, args.variants.split(","),
                     numpy_batches=[int(b) for b in args.numpy_batches.split(",") if b],
                     numpy_steps=args.numpy_steps)
    result["wall_s"] = time.perf_counter() - start
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu_bench.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out / 'gpu_bench.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
