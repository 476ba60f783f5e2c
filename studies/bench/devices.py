"""Device-scaling worker: ``python -m studies.bench.devices`` in a subprocess whose XLA_FLAGS
force N host devices; shards the batch over all local devices and prints one JSON line."""
from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--batch", type=int, required=True)
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--gains", required=True, help="npz written by the parent bench")
    a = parser.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    from jax.sharding import NamedSharding, PartitionSpec

    from studies.bench.core import Setup

    s = Setup(gains_file=a.gains)
    n_dev = jax.local_device_count()
    import numpy as np

    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("b",))  # Auto axes: GSPMD splits the vmap
    keys = jax.device_put(s.keys(a.batch), NamedSharding(mesh, PartitionSpec("b")))
    fn = s.jax_fn(a.steps, public=True)
    t0 = time.perf_counter()
    compiled = fn.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(keys))
    rates = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(keys))
        rates.append(a.batch * a.steps / (time.perf_counter() - t0))
    print(json.dumps({"devices": n_dev, "steps_per_s": rates, "compile_s": compile_s,
                      "platform": jax.default_backend()}))


if __name__ == "__main__":
    main()
