"""Chunked, vmapped, sharded batch runner: sample -> ``vmap(simulate_jit)`` -> per-run metrics.

The sample axis of a chunk is sharded over a 1-D ``Mesh`` of ``jax.local_devices()``
(``NamedSharding(mesh, P("runs"))``; no pmap).  The chunk size is fixed for a runner, so the
loop compiles once per (study, chunk size); the last chunk is padded (repeating its last
index) and the padding dropped explicitly on the host.  Memory does not grow with the horizon
(``record_every=0``; the residual window is a ring buffer in the carry).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from eabs_jax.batch.sampling import RunSample, SampleSpace, run_params, run_scenario, sample_run
from eabs_jax.closed_loop.config import LoopConfig
from eabs_jax.closed_loop.metrics import RunMetrics
from eabs_jax.closed_loop.simulate import simulate_jit
from eabs_jax.evaluation import Evaluation
from eabs_jax.gains import GainSet
from eabs_jax.params import Params

#: Words (float64) per run besides the window buffer: carry, accumulators, per-run params and
#: gains, RK4 stages and T-S matrices of one step, with XLA's temporaries (measured with
#: ``compiled.memory_analysis()`` on CPU, rounded up).
WORDS_PER_RUN = 6000


class ChunkResult(NamedTuple):
    """Host (numpy) results of one chunk, padding dropped."""

    indices: np.ndarray   # (n,) global run indices
    samples: RunSample    # numpy leaves, leading axis n
    metrics: RunMetrics   # numpy leaves, leading axis n


def bytes_per_run(config: LoopConfig) -> int:
    """Estimated device bytes per run of a chunk (carry + window buffer + step temporaries)."""
    return 8 * (WORDS_PER_RUN + 2 * 2 * config.window_capacity)


def chunk_size_for(memory_mb: float, config: LoopConfig, unit: int, n_runs: int,
                   max_chunk: int = 512) -> int:
    """Chunk size from a memory budget: the largest multiple of ``unit`` (devices x lane
    width) fitting ``memory_mb``, at least one unit, and no larger than ``n_runs`` needs."""
    if not memory_mb > 0:
        raise ValueError(f"memory budget must be > 0 MB, got {memory_mb}")
    fit = int(memory_mb * 2**20 // bytes_per_run(config))
    size = min(fit, max_chunk, int(math.ceil(n_runs / unit) * unit))
    return max(unit, (size // unit) * unit)


def local_mesh() -> Mesh:
    """1-D mesh ``("runs",)`` over this process's devices."""
    return Mesh(np.array(jax.local_devices()), ("runs",))


class ChunkRunner:
    """Runs chunks of global run indices; one compilation per instance.

    Each device runs its share of the chunk as ``lax.map`` over *lanes* of ``lane_width``
    runs, each lane a ``vmap``: XLA's CPU code for a batched op depends on the batch width
    (last-bit differences), so a fixed lane width makes every run's result bitwise independent
    of the chunk size and, for meshes of >= 2 devices, of their number (``shard_map`` over the
    ``runs`` axis: every device count compiles the same per-device SPMD program).  A 1-device
    mesh is the exception: ``shard_map`` inlines its body and XLA skips the SPMD partitioner,
    so the optimised program differs and float metrics can differ from a multi-device run in
    the last bit (samples and decisions do not); see ``studies/montecarlo/README.md``.

    Args:
      space: the sampling space; base: base ``Params`` (fixed overrides);
      gains: a ``GainSet`` with a leading axis of 4 (one per reported preset, in
        ``PRESET_NAMES`` order; unused rows may repeat another preset's gains);
      config: static loop options (``record_every`` forced to 0); dt, n_steps: the horizon;
      chunk_size: runs per chunk (rounded up to a multiple of devices x lane width).
    """

    def __init__(self, space: SampleSpace, base: Params, gains: GainSet, config: LoopConfig,
                 dt: float, n_steps: int, chunk_size: int, mesh: Mesh | None = None,
                 lane_width: int = 128, reference_bandwidth: float = 30.0):
        self.mesh = mesh if mesh is not None else local_mesh()
        if lane_width < 1:
            raise ValueError(f"lane_width must be >= 1, got {lane_width}")
        unit = self.mesh.devices.size * lane_width
        self.lane_width = lane_width
        self.chunk_size = int(math.ceil(max(chunk_size, 1) / unit) * unit)
        self.sharding = NamedSharding(self.mesh, P("runs"))
        self._replicated = NamedSharding(self.mesh, P())
        config = config._replace(record_every=0)

        def one(key0, index, fault_free, evaluation, gains_stack):
            sample = sample_run(space, key0, index, fault_free)
            gains_run = jax.tree_util.tree_map(lambda g: g[sample.reported], gains_stack)
            params = run_params(base, sample)
            result = simulate_jit(params, gains_run, run_scenario(sample, reference_bandwidth),
                                  sample.key, evaluation, dt, n_steps, config)
            return sample, result.metrics

        lane = jax.vmap(one, in_axes=(None, 0, None, None, None))

        def local(key0, indices, fault_free, evaluation, gains_stack):
            lanes = indices.reshape(-1, lane_width)
            out = jax.lax.map(lambda ix: lane(key0, ix, fault_free, evaluation, gains_stack),
                              lanes)
            return jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), out)

        sharded = jax.shard_map(local, mesh=self.mesh, in_specs=(P(), P("runs"), P(), P(), P()),
                                out_specs=P("runs"), check_vma=False)
        self._gains = jax.device_put(gains, self._replicated)
        self._fn = jax.jit(sharded)

    def run(self, key0, indices, evaluation: Evaluation, fault_free: bool = False
            ) -> ChunkResult:
        """Run the global ``indices`` (at most ``chunk_size``); returns host arrays."""
        indices = np.asarray(indices, np.int64)
        n = indices.size
        if not 0 < n <= self.chunk_size:
            raise ValueError(f"a chunk holds 1..{self.chunk_size} runs, got {n}")
        padded = np.concatenate([indices, np.full(self.chunk_size - n, indices[-1])])
        on_devices = jax.device_put(jnp.asarray(padded, jnp.uint32), self.sharding)
        put = lambda x: jax.device_put(x, self._replicated)
        samples, metrics = self._fn(put(key0), on_devices, put(jnp.asarray(fault_free)),
                                    jax.tree_util.tree_map(put, evaluation), self._gains)
        host = lambda tree: jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], tree)
        return ChunkResult(indices, host(samples), host(metrics))


def stack_gains(by_preset: list[GainSet]) -> GainSet:
    """Stack per-preset gain sets along a new leading axis (gathered per run in the loop)."""
    return jax.tree_util.tree_map(lambda *g: jnp.stack([jnp.asarray(x, float) for x in g]),
                                  *by_preset)


def chunks(indices: np.ndarray, chunk_size: int):
    """Split a sorted index array into consecutive runs of ``chunk_size`` (last one shorter)."""
    for start in range(0, len(indices), chunk_size):
        yield indices[start:start + chunk_size]
