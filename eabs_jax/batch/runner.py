"""Chunked, vmapped batch runner over all local devices: sample -> the closed loop of a lane
of runs (``run_batch``) -> per-run metrics.

A chunk's sample axis is split over a 1-D ``Mesh`` of ``jax.local_devices()`` by
``NamedSharding(mesh, P("runs"))`` (no pmap) and every device runs the same single-device
executable on its block (:class:`eabs_jax.batch.devices.DeviceMap`): the runs are independent,
so no collective is needed, and one program everywhere makes rows bitwise identical whatever
the number of devices.  The chunk size is fixed for a runner; the last chunk is padded
(repeating its last index) and the padding dropped explicitly on the host.  Memory does not
grow with the horizon (``record_every=0``; the residual window is a ring buffer in the carry).

A lane ends once all its runs have stopped (``v <= v_L``), so the runs of a chunk are put in
lanes in the order of a guess of their braking time (``v0`` over the true curve's peak
friction): runs that stop early share lanes that end early, and the lanes are dealt out to
the devices in turn (:func:`lane_slots`).  A run's metrics do not depend on its lane or on
when the lane ended (``tests/test_batch.py``).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from eabs_jax.batch.devices import DeviceMap, gather, local_mesh
from eabs_jax.batch.program_cache import fingerprint
from eabs_jax.batch.sampling import (RunSample, SampleSpace, rows_equal, run_gains, run_params,
                                     run_scenario, sample_run)
from eabs_jax.closed_loop.config import LoopConfig
from eabs_jax.closed_loop.metrics import RunMetrics
from eabs_jax.closed_loop.simulate import run_batch, runway_peak_friction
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


class ChunkRunner:
    """Runs chunks of global run indices; one compilation per device of the mesh.

    Each device runs its block of the chunk as ``lax.map`` over *lanes* of ``lane_width``
    runs, each lane a ``vmap``: XLA's CPU code for a batched op depends on the batch width
    (last-bit differences), so a fixed lane width makes every run's result bitwise independent
    of the chunk size, and one single-device program on every device makes it independent of
    the number of devices (1 included).

    Args:
      space: the sampling space; base: base ``Params`` (fixed overrides);
      gains: a ``GainSet`` with a leading axis of 4 (one per reported preset, in
        ``PRESET_NAMES`` order; unused rows may repeat another preset's gains).  When the four
        rows are equal (one gain set for every runway, as the robust design has), every run
        reads row 0 and the gain products are matrix products over the lane instead of one
        product per run (faster on the CPU; the values agree with the per-run gather to a few
        ulp, ``tests/test_batch.py``);
      config: static loop options (``record_every`` forced to 0); dt, n_steps: the horizon;
      chunk_size: runs per chunk (rounded up to a multiple of devices x lane width);
      mesh: a 1-D mesh (default: all local devices);
      programs: a :class:`eabs_jax.batch.program_cache.ProgramCache` (None: trace in every
        process), keyed by everything the chunk program closes over (the arguments above
        except the gains, which are an argument of the program).
    """

    def __init__(self, space: SampleSpace, base: Params, gains: GainSet, config: LoopConfig,
                 dt: float, n_steps: int, chunk_size: int, mesh: Mesh | None = None,
                 lane_width: int = 128, reference_bandwidth: float = 30.0, programs=None):
        self.mesh = mesh if mesh is not None else local_mesh()
        if lane_width < 1:
            raise ValueError(f"lane_width must be >= 1, got {lane_width}")
        unit = self.mesh.devices.size * lane_width
        self.lane_width = lane_width
        self.chunk_size = int(math.ceil(max(chunk_size, 1) / unit) * unit)
        self._slots = lane_slots(self.chunk_size, lane_width, self.mesh.devices.size)
        config = config._replace(record_every=0)
        self.shared_gains = shared = rows_equal(gains)

        def lane(key0, ix, live, fault_free, evaluation, gains_stack):
            def make_run(index):
                sample = sample_run(space, key0, index, fault_free)
                return (run_params(base, sample), run_gains(gains_stack, sample, shared),
                        run_scenario(sample, reference_bandwidth), sample.key)

            samples = jax.vmap(lambda i: sample_run(space, key0, i, fault_free))(ix)
            return samples, run_batch(make_run, ix, live, evaluation, dt, n_steps, config)

        def local(batched, key0, fault_free, evaluation, gains_stack):
            lanes = jax.tree_util.tree_map(lambda a: a.reshape(-1, lane_width), batched)
            out = jax.lax.map(lambda lv: lane(key0, *lv, fault_free, evaluation, gains_stack),
                              lanes)
            return jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), out)

        def braking_time_guess(key0, index, fault_free):
            sample = sample_run(space, key0, index, fault_free)
            return sample.v0 / runway_peak_friction(run_params(base, sample))

        self._guess = jax.jit(jax.vmap(braking_time_guess, (None, 0, None)))
        closure = None if programs is None else fingerprint(
            "ChunkRunner", space, base, config, float(dt), int(n_steps), lane_width,
            float(reference_bandwidth), shared)
        self._devices = DeviceMap(local, self.mesh, self.chunk_size, programs, closure)
        self._gains = gains
        self.programs = programs

    def _arguments(self, padded, live, key0, evaluation: Evaluation, fault_free: bool):
        # fixed dtypes (no weak types): every chunk matches the compiled signature
        evaluation = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), evaluation)
        return ((padded.astype(np.uint32), np.asarray(live, bool)), key0,
                np.asarray(fault_free, bool), evaluation, self._gains)

    def compile(self, key0, evaluation: Evaluation) -> dict:
        """Compile the chunk program now (the first :meth:`run` would); returns its timing,
        ``{"trace_s", "compile_s", "program"}`` (empty when it was already compiled;
        ``program``: "traced", "exported" or "loaded", see :class:`DeviceMap`).  Calibration and
        study runs share the program (``fault_free`` and the thresholds are arguments)."""
        size = self.chunk_size
        if self._devices.compile(*self._arguments(np.zeros(size, np.int64), np.ones(size, bool),
                                                  key0, evaluation, False)) == 0.0:
            return {}
        return dict(self._devices.timing)

    def lane_order(self, key0, indices: np.ndarray, fault_free: bool) -> np.ndarray:
        """The chunk's runs in lane order: ascending guess of the braking time (stable)."""
        padded = np.concatenate([indices, np.full(self.chunk_size - indices.size, indices[-1])])
        guess = np.asarray(self._guess(key0, padded.astype(np.uint32),
                                       np.asarray(fault_free, bool)))[:indices.size]
        return np.argsort(guess, kind="stable")

    def run(self, key0, indices, evaluation: Evaluation, fault_free: bool = False
            ) -> ChunkResult:
        """Run the global ``indices`` (at most ``chunk_size``); returns host arrays."""
        indices = np.asarray(indices, np.int64)
        n = indices.size
        if not 0 < n <= self.chunk_size:
            raise ValueError(f"a chunk holds 1..{self.chunk_size} runs, got {n}")
        order = self.lane_order(key0, indices, fault_free)
        slots = self._slots
        padded, live = np.empty(self.chunk_size, np.int64), np.empty(self.chunk_size, bool)
        padded[slots] = np.concatenate([indices[order],
                                        np.full(self.chunk_size - n, indices[-1])])
        live[slots] = np.arange(self.chunk_size) < n
        outputs = self._devices(*self._arguments(padded, live, key0, evaluation, fault_free))
        rows = np.empty(n, np.int64)
        rows[order] = slots[:n]         # row of each run: its slot in the chunk
        samples, metrics = jax.tree_util.tree_map(lambda a: a[rows], gather(outputs))
        return ChunkResult(indices, samples, metrics)


def lane_slots(chunk_size: int, lane_width: int, n_devices: int) -> np.ndarray:
    """Slot in the chunk of each position of the lane order: the ``j``-th lane of the order
    (the ``j``-th shortest braking times) goes to device ``j mod D`` as the ``(j div D)``-th
    lane of that device's block, so that every device gets its share of the lanes that end
    early (in order, the first devices would get all of them and wait for the last).  The
    identity on one device."""
    position = np.arange(chunk_size)
    lane, offset = np.divmod(position, lane_width)
    per_device = chunk_size // (n_devices * lane_width)
    device, lane_in_device = lane % n_devices, lane // n_devices
    return (device * per_device + lane_in_device) * lane_width + offset


def stack_gains(by_preset: list[GainSet]) -> GainSet:
    """Stack per-preset gain sets along a new leading axis (gathered per run in the loop)."""
    return jax.tree_util.tree_map(lambda *g: jnp.stack([jnp.asarray(x, float) for x in g]),
                                  *by_preset)


def chunks(indices: np.ndarray, chunk_size: int):
    """Split a sorted index array into consecutive runs of ``chunk_size`` (last one shorter)."""
    for start in range(0, len(indices), chunk_size):
        yield indices[start:start + chunk_size]
