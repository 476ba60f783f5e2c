"""Device-scaling worker: ``python -m studies.bench.devices`` in a subprocess whose XLA_FLAGS
force N host devices; splits the batch over all local devices as the batch engine does (one
single-device program per device, ``eabs_jax.batch.devices.DeviceMap``) and prints one JSON
line."""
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
    from eabs_jax.batch import DeviceMap, local_mesh
    from studies.bench.core import Setup, in_lanes

    s = Setup(gains_file=a.gains)
    n_dev = jax.local_device_count()
    if a.batch % n_dev:
        raise SystemExit(f"batch {a.batch} is not a multiple of {n_dev} devices")
    keys = s.keys(a.batch)
    fn = DeviceMap(in_lanes(jax.vmap(s.one_run(a.steps)), a.lane or None), local_mesh(),
                   a.batch)
    compile_s = fn.compile(keys)
    jax.block_until_ready(fn(keys))
    rates = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(keys))
        rates.append(a.batch * a.steps / (time.perf_counter() - t0))
    print(json.dumps({"devices": n_dev, "steps_per_s": rates, "compile_s": compile_s,
                      "platform": jax.default_backend()}))


if __name__ == "__main__":
    main()
