"""Batch engine for Monte-Carlo studies: sampling, chunked vmapped runs over devices, columns.

* :mod:`eabs_jax.batch.distributions`: ``Dist`` (fixed / uniform / normal / choice), ``draw``.
* :mod:`eabs_jax.batch.sampling`: ``SampleSpace`` -> ``sample_run(space, key0, index)``, a
  pure function of (seed, global run index); ``run_params`` / ``run_gains`` /
  ``run_scenario`` make one run of it.
* :mod:`eabs_jax.batch.devices`: ``DeviceMap`` (one single-device program on every device of
  a 1-D mesh, the batch split by ``NamedSharding``), ``local_mesh``.
* :mod:`eabs_jax.batch.program_cache`: ``ProgramCache`` (traced chunk programs exported to
  disk with ``jax.export``, keyed by their closure, shapes, code and versions).
* :mod:`eabs_jax.batch.runner`: ``ChunkRunner`` (fixed chunk size, padded last chunk, lanes
  of vmap on every local device), ``chunk_size_for`` (memory budget).
* :mod:`eabs_jax.batch.columns`: ``to_columns`` (samples + metrics + isolation outcome).
"""
from eabs_jax.batch.columns import ISOLATION_CLASSES, isolation_class, to_columns
from eabs_jax.batch.devices import DeviceMap, gather, local_mesh
from eabs_jax.batch.distributions import (DIST_KINDS, Dist, check_dist, choice, draw, fixed,
                                          normal, support, uniform)
from eabs_jax.batch.program_cache import ProgramCache
from eabs_jax.batch.runner import (ChunkResult, ChunkRunner, bytes_per_run, chunk_size_for,
                                   chunks, stack_gains)
from eabs_jax.batch.sampling import (CALIBRATION_STREAM, FAULT_NAMES, PRESET_NAMES,
                                     REPORTED_TRUE, RUNWAY_NAMES, ChannelSpace, RunSample,
                                     SampleSpace, base_key, no_faults, rows_equal, run_gains,
                                     run_params, run_scenario, sample_run, tag)

__all__ = ["CALIBRATION_STREAM", "ChannelSpace", "ChunkResult", "ChunkRunner", "DIST_KINDS",
           "DeviceMap", "Dist", "FAULT_NAMES", "ISOLATION_CLASSES", "PRESET_NAMES", "ProgramCache",
           "REPORTED_TRUE", "RUNWAY_NAMES", "RunSample", "SampleSpace", "base_key",
           "bytes_per_run", "check_dist", "choice", "chunk_size_for", "chunks", "draw", "fixed",
           "gather", "isolation_class", "local_mesh", "no_faults", "normal", "rows_equal",
           "run_gains", "run_params", "run_scenario", "sample_run", "stack_gains", "support",
           "tag", "to_columns", "uniform"]
