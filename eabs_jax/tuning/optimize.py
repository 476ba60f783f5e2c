"""Batches of recorded runs and the optax loop over thresholds and window (issue 6).

The thresholds and t* are optimised in log space (``theta = log [J1_th, J2_th, t*]``), t*
projected into ``[2 dt, (capacity - 2) dt]``.  Gradients flow through ``simulate_jit`` (reverse
mode through its ``lax.scan``); J depends on t* through the interpolating ring buffer.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from eabs_jax.closed_loop import LoopConfig, Scenario, make_scenario, simulate_jit
from eabs_jax.evaluation import Evaluation
from eabs_jax.faults import fault_span, make_fault
from eabs_jax.tuning.losses import (LossWeights, SurrogateConfig, exact_terms, study_loss,
                                    surrogate_terms)


class TuneParams(NamedTuple):
    """Log-space tuning variables of the evaluation."""

    log_thresholds: jnp.ndarray   # (2,)
    log_window: jnp.ndarray       # ()


def sample_scenarios(seed: int, n: int, horizon: float, onset=(1.2, 1.8),
                     fs_range=(3.0, 8.0), fa_range=(3.0, 8.0), noise_scale: float = 1.0):
    """``n`` scenarios cycling fault-free / sensor / actuator / both (seeded numpy draws).

    Sensor: wheel-speed bias of random sign and size ``fs_range`` rad/s; actuator: current
    deficit pulse of ``fa_range`` A lasting to the horizon; onsets uniform in ``onset``.
    """
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        kind = i % 4
        fs = fa = None
        if kind in (1, 3):
            fs = make_fault("bias", onset=float(rng.uniform(*onset)),
                            magnitude=float(rng.choice([-1, 1]) * rng.uniform(*fs_range)),
                            channel="sensor", horizon=horizon)
        if kind in (2, 3):
            fa = make_fault("pulse", onset=float(rng.uniform(*onset)),
                            magnitude=-float(rng.uniform(*fa_range)), channel="actuator",
                            horizon=horizon)
        out.append(make_scenario(sensor=fs, actuator=fa, noise_scale=noise_scale))
    return out


def stack_scenarios(scenarios: list[Scenario]) -> Scenario:
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(x, float if not isinstance(x, int)
                                                          else jnp.int32) for x in a]),
                        *scenarios)


def spans(scenarios: Scenario, horizon: float):
    """Onsets and ends (N, 2) per channel [sensor, actuator]."""
    s = jax.vmap(lambda p: fault_span(p, horizon))(scenarios.sensor)
    a = jax.vmap(lambda p: fault_span(p, horizon))(scenarios.actuator)
    return jnp.stack([s[0], a[0]], -1), jnp.stack([s[1], a[1]], -1)


def batch_traces(params, gains, scenarios: Scenario, keys, evaluation: Evaluation, dt,
                 n_steps: int, config: LoopConfig):
    """Recorded traces (every step) of a batch of runs (vmap over scenarios and keys)."""
    cfg = config._replace(record_every=1)
    run = lambda sc, k: simulate_jit(params, gains, sc, k, evaluation, dt, n_steps, cfg).trace
    return jax.vmap(run)(scenarios, keys)


def evaluation_of(tp: TuneParams, start, window_max) -> Evaluation:
    return Evaluation(jnp.minimum(jnp.exp(tp.log_window), window_max), jnp.exp(tp.log_thresholds),
                      jnp.asarray(start, float))


def make_objective(params, gains, scenarios, keys, dt, n_steps, config, start, window_max,
                   weights: LossWeights, cfg: SurrogateConfig):
    """``objective(tp) -> (loss, (surrogate terms, exact terms))`` on a fixed batch."""
    horizon = n_steps * dt
    onsets, ends = spans(scenarios, horizon)
    v0 = float(params.v0) if hasattr(params, "v0") else 72.0

    def objective(tp: TuneParams, gains=gains):
        ev = evaluation_of(tp, start, window_max)
        tr = batch_traces(params, gains, scenarios, keys, ev, dt, n_steps, config)
        soft = surrogate_terms(tr, ev, onsets, ends, dt, params.R, v0, cfg)
        hard = exact_terms(tr, ev, onsets, ends, dt, params.R, v0)
        return study_loss(soft, weights), (soft, hard)

    return objective


def tune_evaluation(objective, tp0: TuneParams, steps: int = 20, learning_rate: float = 0.05,
                    log=print):
    """Adam on the log thresholds / log window; returns (best params, history)."""
    opt = optax.adam(learning_rate)
    state = opt.init(tp0)
    vg = jax.jit(jax.value_and_grad(objective, has_aux=True))
    tp, history, best = tp0, [], (np.inf, tp0)
    for it in range(steps):
        (loss, (soft, hard)), g = vg(tp)
        loss = float(loss)
        if not np.isfinite(loss) or not all(np.all(np.isfinite(np.asarray(x)))
                                            for x in jax.tree.leaves(g)):
            raise ValueError(f"tuning iteration {it}: non-finite loss or gradient")
        row = {"iter": it, "loss": loss,
               "thresholds": np.exp(np.asarray(tp.log_thresholds)).tolist(),
               "window": float(np.exp(tp.log_window)),
               "surrogate": {k: float(v) for k, v in soft._asdict().items()},
               "exact": {k: float(v) for k, v in hard._asdict().items()}}
        history.append(row)
        if log:
            su, ex = row["surrogate"], row["exact"]
            log(f"iter {it:3d} loss {loss:.5f} th [{row['thresholds'][0]:.4g}, "
                f"{row['thresholds'][1]:.4g}] t* {row['window']:.3f} | surrogate FA "
                f"{su['false_alarm']:.3f} ISO {su['isolation']:.3f} MD {su['missed']:.3f} "
                f"delay {su['delay']:.3f}s | exact FA {ex['false_alarm']:.3f} ISO "
                f"{ex['isolation']:.3f} MD {ex['missed']:.3f} delay {ex['delay']:.3f}s")
        if loss < best[0]:
            best = (loss, tp)
        updates, state = opt.update(g, state, tp)
        tp = optax.apply_updates(tp, updates)
    return best[1], history
