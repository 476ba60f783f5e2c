"""Margins of R1-R7 over batches of runs: one jitted, lane-vmapped function per study.

Each run is simulated twice with ``simulate_jit``: the sampled scenario with a full trace
(``record_every = 1``, consumed inside the function: only the 7 margins and the metrics leave
it) and its fault-free twin (metrics only).  Sampling reuses the Monte-Carlo engine's pure
``sample_run(space, key0, index)`` (:mod:`eabs_jax.batch.sampling`), so run ``i`` of a
verification is run ``i`` of the Monte-Carlo study with the same TOML and seed.

Memory: the trace of one run is ~60 float64 per step, so a lane of ``lane_width`` runs needs
``lane_width x n_steps x 480`` bytes (16 runs x 14 s at 1 kHz: ~110 MB).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.batch.sampling import RunSample, run_gains, run_params, run_scenario, sample_run
from eabs_jax.closed_loop.config import LoopConfig, Scenario
from eabs_jax.closed_loop.metrics import RunMetrics
from eabs_jax.closed_loop.simulate import simulate_jit
from eabs_jax.evaluation import Evaluation
from eabs_jax.gains import GainSet
from eabs_jax.params import Params
from eabs_jax.verify.requirements import Bounds, Margins, fault_free_twin, requirement_margins_jit


class RunOutcome(NamedTuple):
    margins: Margins
    metrics: RunMetrics       # of the faulty (sampled) run
    twin: RunMetrics          # of its fault-free twin


def run_outcome(params: Params, gains: GainSet, scenario: Scenario, key, evaluation: Evaluation,
                bounds: Bounds, dt, n_steps: int, config: LoopConfig, detection: str = "space",
                smooth: bool = False, need_main: bool = True, need_twin: bool = True
                ) -> RunOutcome:
    """Both runs and all margins of one sample (pure JAX: jit / vmap / grad)."""
    main = twin = None
    if need_main:
        main = simulate_jit(params, gains, scenario, key, evaluation, dt, n_steps,
                            config._replace(record_every=1))
    if need_twin:
        twin = simulate_jit(params, gains, fault_free_twin(scenario), key, evaluation, dt,
                            n_steps, config._replace(record_every=0)).metrics
    margins = requirement_margins_jit(params, scenario, evaluation,
                                      None if main is None else main.trace,
                                      None if main is None else main.metrics, twin, bounds, dt,
                                      factorization=config.factorization, detection=detection,
                                      smooth=smooth)
    nan_metrics = lambda m: jax.tree_util.tree_map(lambda a: jnp.full_like(a, jnp.nan)
                                                   if jnp.issubdtype(a.dtype, jnp.floating)
                                                   else a, m)
    main_m = main.metrics if main is not None else nan_metrics(twin)
    twin_m = twin if twin is not None else nan_metrics(main.metrics)
    return RunOutcome(margins, main_m, twin_m)


def sample_outcome(sample: RunSample, base: Params, gains_stack: GainSet, evaluation, bounds,
                   dt, n_steps, config, detection="space", smooth=False, need_main=True,
                   need_twin=True, reference_bandwidth: float = 30.0) -> RunOutcome:
    """:func:`run_outcome` for a Monte-Carlo ``RunSample`` (gains gathered by reported preset)."""
    return run_outcome(run_params(base, sample), run_gains(gains_stack, sample),
                       run_scenario(sample, reference_bandwidth),
                       sample.key, evaluation, bounds, dt, n_steps, config, detection, smooth,
                       need_main, need_twin)


class BatchResult(NamedTuple):
    indices: np.ndarray
    samples: RunSample        # host arrays
    outcome: RunOutcome       # host arrays


class MarginRunner:
    """Chunked margins of the study's runs ``indices`` (fixed lane width: one compilation)."""

    def __init__(self, space, base: Params, gains_stack: GainSet, config: LoopConfig, dt: float,
                 n_steps: int, detection: str = "space", lane_width: int = 8,
                 reference_bandwidth: float = 30.0):
        self.lane_width = int(lane_width)

        def one(key0, index, evaluation, bounds, gains):
            sample = sample_run(space, key0, index)
            return sample, sample_outcome(sample, base, gains, evaluation, bounds, dt, n_steps,
                                          config, detection, False, True, True,
                                          reference_bandwidth)

        lane = jax.vmap(one, in_axes=(None, 0, None, None, None))

        def chunk(key0, indices, evaluation, bounds, gains):
            out = jax.lax.map(lambda ix: lane(key0, ix, evaluation, bounds, gains),
                              indices.reshape(-1, self.lane_width))
            return jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), out)

        self._fn = jax.jit(chunk)
        self._gains = gains_stack

    def run(self, key0, indices, evaluation: Evaluation, bounds: Bounds, chunk: int = 64
            ) -> BatchResult:
        indices = np.asarray(indices, np.int64)
        chunk = max(self.lane_width, (chunk // self.lane_width) * self.lane_width)
        parts = []
        for start in range(0, indices.size, chunk):
            part = indices[start:start + chunk]
            n = part.size
            size = int(np.ceil(n / self.lane_width) * self.lane_width)
            padded = np.concatenate([part, np.full(size - n, part[-1])])
            out = self._fn(key0, jnp.asarray(padded, jnp.uint32), evaluation, bounds, self._gains)
            parts.append(jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], out))
        samples, outcome = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)
        return BatchResult(indices, samples, outcome)
