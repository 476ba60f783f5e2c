"""One single-device program on every device of a 1-D mesh (the batch engine's data layout).

``DeviceMap(fn, mesh, size)`` runs ``fn(batched, *shared)`` with ``batched`` (leading axis
``size``) split into the blocks that ``NamedSharding(mesh, P(axis))`` assigns each device and
``shared`` copied to every device.  Every device runs the *same* compiled program on its
block, so a run's result does not depend on how many devices there are.  ``jax.shard_map``
would compile once, but its program for a 1-device mesh is inlined and optimised differently
from the per-device program of a larger mesh (other fusions, so other FMA contractions: last-bit
differences, ``studies/montecarlo/README.md``).  The price is one XLA compilation per device
(they run in threads; on GPUs JAX's persistent-cache key leaves the device assignment out,
so a cache directory should make the extra ones cache hits).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P


def local_mesh() -> Mesh:
    """1-D mesh ``("runs",)`` over this process's devices."""
    return Mesh(np.array(jax.local_devices()), ("runs",))


class DeviceMap:
    """``fn`` compiled for each device of ``mesh``; ``size`` rows per call, split by the mesh.

    Args:
      fn: ``fn(batched, *shared) -> pytree`` with leading axis ``len(batched)`` on every leaf.
      mesh: a 1-D ``Mesh``; size: the batch size of every call (a multiple of the devices).
      programs: a :class:`eabs_jax.batch.program_cache.ProgramCache`, or None; closure: the
        fingerprint of everything ``fn`` closes over (required with ``programs``).  With
        both, the traced program is exported to / loaded from ``programs`` and every device
        runs the exported program.
    """

    def __init__(self, fn, mesh: Mesh, size: int, programs=None, closure: str | None = None):
        if mesh.devices.ndim != 1:
            raise ValueError(f"the mesh must be 1-D, got shape {mesh.devices.shape}")
        if size % mesh.devices.size:
            raise ValueError(f"batch size {size} is not a multiple of {mesh.devices.size} "
                             "devices")
        self.size = size
        by_device = NamedSharding(mesh, P(mesh.axis_names[0])).devices_indices_map((size,))
        #: (slice of the batch, device), in batch order
        self.blocks = sorted(((slice(*index[0].indices(size)), device)
                              for device, index in by_device.items()), key=lambda b: b[0].start)
        if programs is not None and closure is None:
            raise ValueError("a program cache needs the closure's fingerprint")
        self._fn = jax.jit(fn)
        self._programs, self._closure = programs, closure
        self._compiled = None  # {device: jax.stages.Compiled}
        self._pool = None      # one host thread per device, made on the first call
        self.timing = {}       # set by compile()

    def _on(self, device, block, batched, shared):
        put = lambda tree: jax.tree_util.tree_map(lambda x: jax.device_put(x, device), tree)
        return (put(jax.tree_util.tree_map(lambda x: x[block], batched)),) + put(shared)

    def compile(self, batched, *shared) -> float:
        """Compile for every device (once; the first call does it); returns the seconds taken.
        The arguments fix the signature: later calls must have the same shapes and dtypes."""
        if self._compiled is not None:
            return 0.0
        start = time.perf_counter()
        fn, program = self._program(batched, shared)
        lowered = {device: fn.lower(*self._on(device, block, batched, shared))
                   for block, device in self.blocks}
        traced = time.perf_counter()
        with ThreadPoolExecutor(len(lowered)) as pool:
            self._compiled = dict(zip(lowered, pool.map(lambda low: low.compile(),
                                                        lowered.values())))
        done = time.perf_counter()
        #: seconds spent tracing and lowering, and in XLA's compiler (or its persistent cache)
        self.timing = {"trace_s": traced - start, "compile_s": done - traced,
                       "program": program}
        return done - start

    def _program(self, batched, shared):
        """``(jitted function, how it was obtained)``: ``fn`` itself ("traced") without a
        program cache; else the exported program, "loaded" from the cache or "exported" to it
        (traced here on the first device's block; "traced" when it could not be stored)."""
        if self._programs is None:
            return self._fn, "traced"
        block, device = self.blocks[0]
        args = self._on(device, block, batched, shared)
        key = self._programs.key(self._closure, args)
        exported = self._programs.load(key)
        how = "loaded"
        if exported is None:
            exported = jax.export.export(self._fn)(*args)
            how = "traced" if self._programs.save(key, exported) else "exported"
        return jax.jit(exported.call), how

    def __call__(self, batched, *shared) -> list:
        """Run every device's block; returns the per-device outputs in batch order (device
        arrays, ready).  One host thread per device waits on its device: on the CPU backend
        executions dispatched from one thread ran one after another (2 forced devices: 0.85e6
        steps/s dispatched from one thread, 1.7e6 from two; ``studies/montecarlo/README.md``)."""
        if len(jax.tree_util.tree_leaves(batched)[0]) != self.size:
            raise ValueError(f"expected a batch of {self.size} rows")
        self.compile(batched, *shared)

        def run(block, device):
            return jax.block_until_ready(
                self._compiled[device](*self._on(device, block, batched, shared)))

        if len(self.blocks) == 1:
            return [run(*self.blocks[0])]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(len(self.blocks), thread_name_prefix="eabs-device")
        return list(self._pool.map(lambda item: run(*item), self.blocks))


def gather(outputs: list, n: int | None = None):
    """Per-device outputs of :class:`DeviceMap` -> one numpy pytree (first ``n`` rows)."""
    return jax.tree_util.tree_map(
        lambda *blocks: np.concatenate([np.asarray(b) for b in blocks])[:n], *outputs)
