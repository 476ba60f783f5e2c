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
    parser.add_argument("--lane", type=int, default=0, help="runs per vmap lane (0: one vmap)")
    a = parser.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from jax.sharding import NamedSharding, PartitionSpec as P

    from studies.bench.core import Setup, in_lanes

    s = Setup(gains_file=a.gains)
    n_dev = jax.local_device_count()
    if a.batch % n_dev:
        raise SystemExit(f"batch {a.batch} is not a multiple of {n_dev} devices")
    # as the batch engine does: shard_map over the devices, lanes of vmap on each device
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("b",))
    keys = jax.device_put(s.keys(a.batch), NamedSharding(mesh, P("b")))
    per_device = jax.vmap(s.one_run(a.steps))
    fn = jax.jit(jax.shard_map(in_lanes(per_device, a.lane or None), mesh=mesh, in_specs=P("b"),
                               out_specs=P("b"), check_vma=False))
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
