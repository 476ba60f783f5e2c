"""Batches of recorded runs and the optax loop over thresholds, window and LMI scalars.

The thresholds and t* are optimised in log space (``log [J1_th, J2_th, t*]``), t* projected
into ``[2 dt, window_max]`` after every step (:func:`project_window`).  Gradients flow
through ``simulate_jit`` (reverse mode through its ``lax.scan``); J depends on t* through the
interpolating ring buffer.

Optionally the LMI scalars of an observer synthesis (log eps, log disk radius) are tuned too,
through a :class:`ScalarSynthesis` (gains recomputed from the SDP solution in JAX, so the
chain rule reaches the simulation).  An Adam step on them that makes the synthesis infeasible
or its certificate fail is rejected and halved (``max_shrink`` times), never accepted.

Optionally a false-alarm guard constrains the thresholds: ``floors(window, gains)`` gives the
per-channel floor (e.g. the largest fault-free peak of a calibration set at that t* x a guard
factor), and every iterate, the starting one included, is projected onto ``J_th >= floor``
in log space (:func:`project_thresholds`) after each Adam step, with the floor of the NEW t*.

The returned iterate is the one with the lowest EXACT objective on the training batch (the
surrogate is only the means of getting a gradient); the held-out set is never looked at.
"""
from __future__ import annotations

from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax

from eabs_jax.closed_loop import LoopConfig, Scenario, make_scenario, simulate_jit
from eabs_jax.evaluation import Evaluation
from eabs_jax.faults import fault_span, make_fault
from eabs_jax.tuning.losses import (LossWeights, SurrogateConfig, annealed, exact_terms,
                                    study_loss, surrogate_terms)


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
    """``objective(tp, gains=gains, cfg=cfg) -> (loss, (surrogate terms, exact terms))`` on a
    fixed batch; ``gains`` and the float fields of ``cfg`` may be traced (no recompilation
    when the temperature is annealed or the gains change)."""
    horizon = n_steps * dt
    onsets, ends = spans(scenarios, horizon)
    v0 = float(params.v0) if hasattr(params, "v0") else 72.0

    def objective(tp: TuneParams, gains=gains, cfg=cfg):
        ev = evaluation_of(tp, start, window_max)
        tr = batch_traces(params, gains, scenarios, keys, ev, dt, n_steps, config)
        soft = surrogate_terms(tr, ev, onsets, ends, dt, params.R, v0, cfg)
        hard = exact_terms(tr, ev, onsets, ends, dt, params.R, v0)
        return study_loss(soft, weights), (soft, hard)

    objective.weights = weights
    objective.surrogate = cfg
    objective.gains = gains
    objective.window_bounds = (2.0 * dt, float(window_max))
    return objective


def project_window(tp: TuneParams, bounds) -> TuneParams:
    """``tp`` with ``log t*`` projected into ``[log lo, log hi]`` (the ring buffer holds at
    most ``hi``; below ``2 dt`` the window has no sample): an explicit projection, recorded in
    the history, instead of a silent cap inside the evaluation.  ``lo == hi`` pins t*."""
    lo, hi = (float(b) for b in bounds)
    if not 0 < lo <= hi:
        raise ValueError(f"window bounds must satisfy 0 < lo <= hi, got {bounds}")
    return tp._replace(log_window=jnp.clip(tp.log_window, np.log(lo), np.log(hi)))


class ScalarSynthesis(Protocol):
    """What the tuner needs from a synthesis in its (log) LMI scalars ``theta``."""

    names: tuple                      # the tuned scalars, e.g. ("eps", "radius")

    def gains(self, theta):           # differentiable GainSet (call outside jit)
        ...

    def check(self, theta) -> str | None:   # None: feasible and certified; else why not
        ...


class TuneResult(NamedTuple):
    """Selected iterate (lowest exact training objective), its LMI scalars (log) or None, the
    per-iteration history and the index of the selected row."""

    params: TuneParams
    theta: np.ndarray | None
    history: list
    selected: int


def _finite(tree) -> bool:
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(tree))


def _shrunk_step(synthesis: ScalarSynthesis, theta, step, max_shrink: int, log):
    """``theta + step / 2^k`` for the smallest ``k <= max_shrink`` that passes
    ``synthesis.check``; ``theta`` unchanged if none does.  Returns (theta, rejections)."""
    rejections = []
    for k in range(max_shrink + 1):
        cand = theta + step / 2**k
        why = synthesis.check(cand)
        if why is None:
            return cand, rejections
        rejections.append({"scale": 0.5**k, "reason": why})
        if log:
            log(f"    LMI step x{0.5**k:g} rejected: {why}")
    return theta, rejections


def project_thresholds(tp: TuneParams, floor) -> TuneParams:
    """``tp`` with ``log J_th`` raised to at least ``log floor`` (per channel): the projection
    of the false-alarm guard onto ``J_th >= floor``."""
    floor = np.asarray(floor, float)
    if floor.shape != (2,) or not np.all(np.isfinite(floor)) or not np.all(floor > 0):
        raise ValueError(f"threshold floor must be 2 finite positive numbers, got {floor}")
    return tp._replace(log_thresholds=jnp.maximum(tp.log_thresholds, jnp.log(floor)))


def _guarded(tp: TuneParams, floors, gains, window_bounds=None):
    """(projected ``tp``, floor at its t*) or (``tp``, None) without a guard; t* is first
    projected into ``window_bounds`` when given."""
    if window_bounds is not None:
        tp = project_window(tp, window_bounds)
    if floors is None:
        return tp, None
    floor = np.asarray(floors(float(np.exp(tp.log_window)), gains), float)
    return project_thresholds(tp, floor), floor


def exact_objective(hard, weights: LossWeights) -> float:
    """The weighted sum of the EXACT terms (the criterion that selects the returned iterate)."""
    return float(study_loss(hard, weights))


def tune_evaluation(objective, tp0: TuneParams, steps: int = 20, learning_rate: float = 0.05,
                    log=print, synthesis: ScalarSynthesis | None = None, theta0=None,
                    max_shrink: int = 6, floors=None) -> TuneResult:
    """Adam on the log thresholds / log window (and the log LMI scalars of ``synthesis``).

    The surrogate temperature follows :func:`annealed`; the returned iterate minimises the exact
    objective on the training batch (ties: the earliest).  ``floors(window_s, gains) -> (2,)``
    (optional, the false-alarm guard): every iterate is projected onto ``J_th >= floor`` at its
    own t* and gains, before it is evaluated; the floor is recorded in the history.
    """
    cfg0 = objective.surrogate
    weights = objective.weights
    opt = optax.adam(learning_rate)
    if synthesis is None:
        vg = jax.jit(jax.value_and_grad(lambda v, c: objective(v[0], cfg=c), has_aux=True))
        variables = (tp0, jnp.zeros(0))
    else:
        inner = jax.jit(lambda tp, gains, c: objective(tp, gains=gains, cfg=c))
        vg = jax.value_and_grad(lambda v, c: inner(v[0], synthesis.gains(v[1]), c),
                                has_aux=True)
        theta0 = np.asarray(theta0, float)
        why = synthesis.check(theta0)
        if why is not None:
            raise ValueError(f"initial LMI scalars {np.exp(theta0).tolist()} infeasible: {why}")
        variables = (tp0, jnp.asarray(theta0))
    gains_of = (lambda v: getattr(objective, "gains", None)) if synthesis is None else (
        lambda v: synthesis.gains(v[1]))
    bounds = getattr(objective, "window_bounds", None)
    tp, floor = _guarded(variables[0], floors, gains_of(variables), bounds)
    variables = (tp, variables[1])
    state = opt.init(variables)
    history, iterates = [], []
    for it in range(steps):
        cfg = annealed(cfg0, it, steps)
        (loss, (soft, hard)), g = vg(variables, cfg)
        loss = float(loss)
        if not np.isfinite(loss) or not _finite(g):
            raise ValueError(f"tuning iteration {it}: non-finite loss or gradient")
        tp = variables[0]
        row = {"iter": it, "loss": loss, "temperature": float(cfg.temperature),
               "exact_loss": exact_objective(hard, weights),
               "thresholds": np.exp(np.asarray(tp.log_thresholds)).tolist(),
               "window": float(np.exp(tp.log_window)),
               "surrogate": {k: float(v) for k, v in soft._asdict().items()},
               "exact": {k: float(v) for k, v in hard._asdict().items()}}
        if floor is not None:
            row["floor"] = floor.tolist()
        if synthesis is not None:
            row["scalars"] = dict(zip(synthesis.names, np.exp(np.asarray(variables[1])).tolist()))
        history.append(row)
        if log:
            su, ex = row["surrogate"], row["exact"]
            lmi = "".join(f" {k} {v:.4g}" for k, v in row.get("scalars", {}).items())
            fl = "" if floor is None else f" floor [{floor[0]:.4g}, {floor[1]:.4g}]"
            log(f"iter {it:3d} loss {loss:.5f} (T {row['temperature']:.3g}) exact "
                f"{row['exact_loss']:.4f} th [{row['thresholds'][0]:.4g}, {row['thresholds'][1]:.4g}] t* "
                f"{row['window']:.3f}{fl}{lmi} | surrogate FA {su['false_alarm']:.3f} ISO "
                f"{su['isolation']:.3f} MD {su['missed']:.3f} delay {su['delay']:.3f}s | exact FA "
                f"{ex['false_alarm']:.3f} ISO {ex['isolation']:.3f} MD {ex['missed']:.3f} delay "
                f"{ex['delay']:.3f}s")
        iterates.append((tp, None if synthesis is None else np.asarray(variables[1])))
        if it == steps - 1:
            break
        updates, state = opt.update(g, state, variables)
        new_tp = optax.apply_updates(tp, updates[0])
        if synthesis is None:
            variables = (new_tp, variables[1])
        else:
            new_theta, rejected = _shrunk_step(synthesis, np.asarray(variables[1]),
                                               np.asarray(updates[1]), max_shrink, log)
            row["lmi_rejections"] = rejected
            variables = (new_tp, jnp.asarray(new_theta))
        tp, floor = _guarded(variables[0], floors, gains_of(variables), bounds)
        variables = (tp, variables[1])
    selected = min(range(len(history)), key=lambda k: (history[k]["exact_loss"], k))
    return TuneResult(*iterates[selected], history, selected)
