"""The whole closed loop over ``lax.scan``: plant + observers + controller + evaluation.

``simulate(params, gains, scenario, key, ...)`` is the thin, validating public function;
``simulate_jit`` the jitted core (static: ``n_steps``, ``config``), ``vmap``- and
``grad``-compatible.  The run stops at ``v <= v_L`` by masking inside the fixed-length scan.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.closed_loop.config import LoopConfig, Scenario
from eabs_jax.closed_loop.metrics import RunMetrics, accumulate, accumulators_init, finalize
from eabs_jax.closed_loop.step import Loop, LoopState, StepSignals, loop_step, measure
from eabs_jax.control import reference_filter_init
from eabs_jax.evaluation import Evaluation, alarms, window_capacity, window_init
from eabs_jax.faults import fault_span
from eabs_jax.gains import GainSet
from eabs_jax.integrate import check_step
from eabs_jax.observers import observer1_init, observer2_init
from eabs_jax.params import Params
from eabs_jax.plant import initial_state
from eabs_jax.ts import ts_model
from eabs_jax.tyre import magic_formula


class SimResult(NamedTuple):
    """Result of one closed-loop run."""

    metrics: RunMetrics
    trace: StepSignals | None  # every ``record_every``-th step's signals, or None
    final: LoopState


def nominal_peak_slip(p: Params):
    """Peak slip of the nominal magic formula (grid on [0, 1], jit-friendly)."""
    grid = jnp.linspace(0.0, 1.0, 2001)
    return grid[jnp.argmax(magic_formula(grid, p.nominal))]


def initial_loop_state(p: Params, gains: GainSet, model, capacity: int) -> LoopState:
    x0 = initial_state(p)
    y0 = measure(x0, 0.0, jnp.zeros(4), model)
    n_fs = model.G.shape[1]
    return LoopState(x0, observer1_init(y0, gains, n_fs), observer2_init(y0, gains, n_fs),
                     jnp.zeros(model.H.shape[1]), reference_filter_init(), x0[1],
                     window_init(capacity))


def make_loop(params: Params, gains: GainSet, scenario: Scenario, evaluation: Evaluation, dt,
              config: LoopConfig) -> Loop:
    """Everything a run holds fixed (the T-S model, the nominal peak slip, ...)."""
    model = ts_model(params, config.factorization)
    return Loop(params, gains, model, scenario, evaluation, config, jnp.asarray(dt, float),
                nominal_peak_slip(params))


def fault_spans(scenario: Scenario, horizon):
    """(start, end) of the sensor and the actuator fault, clipped to the horizon."""
    return fault_span(scenario.sensor, horizon), fault_span(scenario.actuator, horizon)


def make_body(loop: Loop, key, spans, step=loop_step, record: bool = False):
    """The scan body: one closed-loop step, the alarms and the metric accumulators."""
    def body(carry, k):
        state, acc = carry
        new_state, signals = step(state, k, key, loop)
        fired = alarms(signals.J, loop.evaluation, signals.t)
        acc = accumulate(acc, signals, fired, spans, loop.evaluation, loop.dt, loop.params.R)
        return (new_state, acc), (signals if record else None)

    return body


@partial(jax.jit, static_argnames=("n_steps", "config"))
def simulate_jit(params: Params, gains: GainSet, scenario: Scenario, key, evaluation: Evaluation,
                 dt, n_steps: int, config: LoopConfig) -> SimResult:
    """Jitted closed loop; no input checks (use :func:`simulate`)."""
    loop = make_loop(params, gains, scenario, evaluation, dt, config)
    model = loop.model
    spans = fault_spans(scenario, n_steps * loop.dt)
    body = make_body(loop, key, spans, record=config.record_every > 0)
    if config.checkpoint:
        body = jax.checkpoint(body)
    init = (initial_loop_state(params, gains, model, config.window_capacity), accumulators_init())
    (final, acc), trace = jax.lax.scan(body, init, jnp.arange(n_steps))
    if trace is not None:
        trace = jax.tree_util.tree_map(lambda a: a[::config.record_every], trace)
    return SimResult(finalize(acc, final.x[0] > params.v_L, spans, loop.dt), trace, final)


def default_evaluation(window: float = 0.5, thresholds=(np.inf, np.inf), start: float = 1.0
                       ) -> Evaluation:
    """Window t*, thresholds [J1_th, J2_th] (inf = never fire) and evaluation start (s)."""
    return Evaluation(jnp.asarray(window, float), jnp.asarray(thresholds, float),
                      jnp.asarray(start, float))


def check_gains(gains: GainSet, model) -> None:
    """Refuse gains whose shapes do not fit the model (before any long work)."""
    n_x, n_y = model.C.shape[1], model.C.shape[0]
    n_xb = n_x + model.G.shape[1]
    expected = {"S": (n_xb, n_y), "Q": (n_xb, n_y), "W1": (8, n_xb, n_y), "W2": (8, n_xb, n_y),
                "V2": (8, model.H.shape[1], n_y), "K": (8, model.B.shape[1], n_x)}
    for name, shape in expected.items():
        got = tuple(np.shape(getattr(gains, name)))
        if got != shape:
            raise ValueError(f"gains.{name} has shape {got}, expected {shape}")
        if not np.all(np.isfinite(np.asarray(getattr(gains, name)))):
            raise ValueError(f"gains.{name} contains NaN or inf")


def simulate(params: Params, gains: GainSet, scenario: Scenario, key=None,
             evaluation: Evaluation | None = None, dt: float = 1e-3, t_final: float = 14.0,
             config: LoopConfig = LoopConfig(), gains_meta: dict | None = None) -> SimResult:
    """Simulate one closed-loop landing (validates inputs, then calls :func:`simulate_jit`).

    Args:
      params: plant parameters (``params.runway`` truth, ``params.nominal`` reported runway).
      gains: synthesised gains (``synthesis.design_gains`` or ``synthesis.load_gains``).
      scenario: faults, reference target and noise (``make_scenario`` / ``paper_scenarios``).
      key: ``jax.random`` key for disturbance and noise (default ``PRNGKey(0)``).
      evaluation: window t*, thresholds, evaluation start (``default_evaluation()``).
      dt: fixed step (s); t_final: horizon (s), the run stops earlier at ``v <= v_L``.
      config: static options (factorisation, scheme, ftc, truth-plant options, recording).
      gains_meta: metadata of a gains artifact; when given, it must match ``params`` and
        ``config.factorization``.
    """
    config = config.validated()
    n_steps = int(round(t_final / dt)) if np.isfinite(t_final) else 0
    check_step(dt, n_steps)
    evaluation = evaluation if evaluation is not None else default_evaluation()
    window = float(evaluation.window)
    if not window > 0:
        raise ValueError(f"evaluation window t* must be > 0, got {window}")
    if config.window == "ring" and window_capacity(window, dt) > config.window_capacity:
        raise ValueError(f"window t*={window} s needs window_capacity >= "
                         f"{window_capacity(window, dt)} steps at dt={dt}; raise "
                         f"LoopConfig.window_capacity")
    if np.any(np.isnan(np.asarray(evaluation.thresholds))):
        raise ValueError("evaluation thresholds contain NaN")
    for channel in ("sensor", "actuator"):
        profile = getattr(scenario, channel)
        if int(profile.kind) != 0 and float(profile.onset) >= t_final:
            raise ValueError(f"{channel} fault onset {float(profile.onset)} s is at or after the "
                             f"horizon t_final={t_final} s")
        if not np.all(np.isfinite([profile.onset, profile.magnitude, profile.frequency])):
            raise ValueError(f"{channel} fault has a NaN or inf field: {profile}")
    if gains_meta is not None:
        from eabs_jax.params import params_fingerprint

        if gains_meta.get("factorization") != config.factorization:
            raise ValueError(f"gains were synthesised for the {gains_meta.get('factorization')!r} "
                             f"factorisation, the run uses {config.factorization!r}")
        if gains_meta.get("params_hash") not in (None, params_fingerprint(params)):
            raise ValueError("gains were synthesised for another parameter set "
                             "(params_hash mismatch)")
    check_gains(gains, ts_model(params, config.factorization))
    key = jax.random.PRNGKey(0) if key is None else key
    return simulate_jit(params, gains, scenario, key, evaluation, dt, n_steps, config)
