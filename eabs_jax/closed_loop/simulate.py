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
from eabs_jax.closed_loop.designs import DEFAULT_LOOP, design_loop, loop_design
from eabs_jax.closed_loop.metrics import RunMetrics, accumulate, accumulators_init, finalize
from eabs_jax.closed_loop.step import Loop, LoopState, StepSignals, loop_step
from eabs_jax.control import reference_filter_init
from eabs_jax.estimation import friction_estimate_init, momentum_init, slip_search_init
from eabs_jax.evaluation import (BlockWindow, Evaluation, WindowState, alarms, window_capacity,
                                 window_init, window_lag)
from eabs_jax.faults import fault_span
from eabs_jax.gains import GainSet
from eabs_jax.integrate import check_step
from eabs_jax.observers import observer1_init, observer2_init
from eabs_jax.params import Params
from eabs_jax.plant import initial_state
from eabs_jax.ts import measurement, ts_model
from eabs_jax.tyre import friction_coefficient, magic_formula


class SimResult(NamedTuple):
    """Result of one closed-loop run."""

    metrics: RunMetrics
    trace: StepSignals | None  # every ``record_every``-th step's signals, or None
    final: LoopState


def nominal_peak_slip(p: Params):
    """Peak slip of the nominal magic formula (grid on [0, 1], jit-friendly)."""
    grid = jnp.linspace(0.0, 1.0, 2001)
    return grid[jnp.argmax(magic_formula(grid, p.nominal))]


def runway_peak_friction(p: Params):
    """Peak friction of the true runway curve (either family; grid on [0, 1])."""
    return jnp.max(friction_coefficient(jnp.linspace(0.0, 1.0, 2001), p.runway))


def initial_loop_state(p: Params, gains: GainSet, model, capacity: int) -> LoopState:
    x0 = initial_state(p)
    y0 = measurement(x0, 0.0, jnp.zeros(4), model)
    n_fs = model.G.shape[1]
    return LoopState(x0, observer1_init(y0, gains, n_fs), observer2_init(y0, gains, n_fs),
                     jnp.zeros(model.H.shape[1]), reference_filter_init(), x0[1],
                     window_init(capacity), friction_estimate_init(y0[0]), jnp.zeros(2),
                     momentum_init(y0[1], y0[0], p), jnp.zeros(()), jnp.zeros(()), y0[1],
                     y0[1], slip_search_init(y0[2]))


def make_loop(params: Params, gains: GainSet, scenario: Scenario, evaluation: Evaluation, dt,
              config: LoopConfig) -> Loop:
    """Everything a run holds fixed (the T-S model, the nominal peak slip, ...)."""
    model = ts_model(params, config.factorization)
    return Loop(params, gains, model, scenario, evaluation, config, jnp.asarray(dt, float),
                nominal_peak_slip(params), runway_peak_friction(params))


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


#: Longest block of steps between two reads/writes of the ring buffer (see scan_steps).
MAX_WINDOW_BLOCK = 64


def window_block(n_steps: int, max_block: int = MAX_WINDOW_BLOCK) -> int:
    """Block length for :func:`scan_steps`: the largest divisor of ``n_steps`` up to
    ``max_block`` (static, so the scan needs no remainder)."""
    return max(d for d in range(1, min(n_steps, max_block) + 1) if n_steps % d == 0)


def scan_steps(body, init, ks, loop: Loop, block: int, unroll: int = 1):
    """``lax.scan(body, init, ks)`` with the ring window advanced in blocks of ``block`` steps.

    XLA copies a loop-carried buffer that is read and updated in place in one iteration (the
    whole ``(2, capacity)`` window, twice per step; ``eabs bench`` measures it).  Here the
    outer scan reads, per block, the buffer samples its steps need (``k - n`` and the slot of
    ``k``), the inner scan runs ``body`` on a :class:`BlockWindow` (a ``(2, block)`` buffer),
    and the block's samples are written back once.  Same values as the per-step scan, bit
    for bit (``tests/test_closed_loop.py``).  ``body(carry, k)`` with ``carry = (LoopState,
    accumulators)``; the stacked outputs are those of ``lax.scan`` over ``ks``.  ``unroll``
    goes to the scan over steps.
    """
    n_steps = ks.shape[0]
    window = init[0].window
    if block <= 1 or not isinstance(window, WindowState) or loop.config.window != "ring":
        return jax.lax.scan(body, init, ks, unroll=unroll)
    if n_steps % block:
        raise ValueError(f"{n_steps} steps are not a multiple of the block length {block}")
    capacity = window.buffer.shape[1]
    lag, _ = window_lag(loop.evaluation.window, loop.dt)
    positions = jnp.arange(block)

    def inner(carry, xs):
        (state, acc), (k, i, oldest, previous) = carry, xs
        win = state.window._replace(oldest=oldest, previous=previous, index=i)
        return body((state._replace(window=win), acc), k)

    def outer(carry, kb):
        state, acc = carry
        buffer = state.window.buffer
        oldest = jnp.take(buffer, (kb - lag) % capacity, axis=1)   # (2, block)
        previous = jnp.take(buffer, kb % capacity, axis=1)
        # the block starts as the slots it overwrites, so a slot an inactive step does not
        # write keeps its old sample, as in the per-step buffer
        win = BlockWindow(previous, state.window.running, oldest[:, 0], previous[:, 0],
                          jnp.asarray(0))
        (state, acc), out = jax.lax.scan(inner, (state._replace(window=win), acc),
                                         (kb, positions, oldest.T, previous.T), unroll=unroll)
        buffer = buffer.at[:, kb % capacity].set(state.window.block)
        return (state._replace(window=WindowState(buffer, state.window.running)), acc), out

    carry, out = jax.lax.scan(outer, init, ks.reshape(-1, block))
    out = jax.tree_util.tree_map(lambda a: a.reshape((n_steps,) + a.shape[2:]), out)
    return carry, out


def segment_length(n_steps: int, requested: int = 0) -> int:
    """Steps per checkpointed segment: ``requested`` (must divide ``n_steps``), or by default
    the divisor of ``n_steps`` nearest ``sqrt(n_steps)`` (memory ~ 2 sqrt(n) carries)."""
    if requested:
        if n_steps % requested:
            raise ValueError(f"checkpoint_segment={requested} does not divide n_steps={n_steps}")
        return requested
    return min((d for d in range(1, n_steps + 1) if n_steps % d == 0),
               key=lambda d: abs(d - n_steps ** 0.5))


def run_loop(params: Params, gains: GainSet, scenario: Scenario, key, evaluation: Evaluation,
             dt, n_steps: int, config: LoopConfig, step=loop_step) -> SimResult:
    """The closed loop as a traceable function (what :func:`simulate_jit` compiles).

    ``config.checkpoint``: ``"none"`` (reverse mode stores every step's residuals), ``"step"``
    (``jax.checkpoint`` on the scan body: the carry is stored per step) or ``"segment"``
    (a scan of checkpointed segments of :func:`segment_length` steps: the carry is stored per
    segment).  ``config.unroll`` goes to the scan over steps.  ``step`` is the one-step
    function (:func:`eabs_jax.closed_loop.step.loop_step`; the benchmark's diffrax peer passes
    it with another integrator).
    """
    if config.precision == "float32":
        return _in_float32(run_loop, params, gains, scenario, key, evaluation, dt, n_steps,
                           config, step)
    loop = make_loop(params, gains, scenario, evaluation, dt, config)
    spans = fault_spans(scenario, n_steps * loop.dt)
    body = make_body(loop, key, spans, step, record=config.record_every > 0)
    mode = config.checkpoint_mode
    if mode == "step":
        body = jax.checkpoint(body)
    init = (initial_loop_state(params, gains, loop.model, config.window_capacity),
            accumulators_init())
    ks = jnp.arange(n_steps)
    if mode == "segment":
        seg = segment_length(n_steps, config.checkpoint_segment)

        @jax.checkpoint
        def run_segment(carry, kk):
            return scan_steps(body, carry, kk, loop, window_block(seg), config.unroll)

        (final, acc), trace = jax.lax.scan(run_segment, init, ks.reshape(-1, seg))
        if trace is not None:
            trace = jax.tree_util.tree_map(lambda a: a.reshape((n_steps,) + a.shape[2:]), trace)
    else:
        (final, acc), trace = scan_steps(body, init, ks, loop, window_block(n_steps),
                                         config.unroll)
    if trace is not None:
        trace = jax.tree_util.tree_map(lambda a: a[::config.record_every], trace)
    return SimResult(finalize(acc, final.x[0] > params.v_L, spans, loop.dt), trace, final)


def _cast(tree, dtype):
    """Floating leaves of ``tree`` as ``dtype``, 64-bit integers as 32-bit ones when ``dtype``
    is float32 (booleans, keys and Python ints unchanged)."""
    def cast(leaf):
        if isinstance(leaf, (bool, int, str)) or leaf is None:
            return leaf
        leaf = jnp.asarray(leaf) if isinstance(leaf, float) else leaf
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            return leaf.astype(dtype)
        if dtype == jnp.float32 and leaf.dtype == jnp.int64:
            return leaf.astype(jnp.int32)
        return leaf
    return jax.tree_util.tree_map(cast, tree)


def _in_float32(run, params, gains, scenario, key, evaluation, dt, n_steps, config, step):
    """``run`` traced with 64-bit types off (``LoopConfig.precision = "float32"``): inputs
    rounded to float32, the result's floating leaves returned as float64."""
    args = _cast((params, gains, scenario, evaluation, dt), jnp.float32)
    with jax.enable_x64(False):
        result = run(*args[:3], key, args[3], args[4], n_steps,
                     config._replace(precision="float64"), step)
    return _cast(result, jnp.float64)


@partial(jax.jit, static_argnames=("n_steps", "config"))
def simulate_jit(params: Params, gains: GainSet, scenario: Scenario, key, evaluation: Evaluation,
                 dt, n_steps: int, config: LoopConfig) -> SimResult:
    """Jitted closed loop (:func:`run_loop`); no input checks (use :func:`simulate`)."""
    return run_loop(params, gains, scenario, key, evaluation, dt, n_steps, config)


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
             config: LoopConfig | str = DEFAULT_LOOP, gains_meta: dict | None = None
             ) -> SimResult:
    """Simulate one closed-loop landing (validates inputs, then calls :func:`simulate_jit`).

    Args:
      params: plant parameters (``params.runway`` truth, ``params.nominal`` reported runway).
      gains: synthesised gains (``synthesis.design_gains`` or ``synthesis.load_gains``).
      scenario: faults, reference target and noise (``make_scenario`` / ``paper_scenarios``).
      key: ``jax.random`` key for disturbance and noise (default ``PRNGKey(0)``).
      evaluation: window t*, thresholds, evaluation start (default: ``default_evaluation()``
        with the named loop's evaluation start, or 1 s with a ``LoopConfig``).
      dt: fixed step (s); t_final: horizon (s), the run stops earlier at ``v <= v_L``.
      config: a loop name of :data:`eabs_jax.closed_loop.designs.LOOP_DESIGNS` (``"robust"``,
        the default: the runway-robust loop; ``"paper"``: the paper's loop), its ring buffer
        sized for the evaluation window, or static options (``LoopConfig``; ``LoopConfig()``
        is the paper's loop).
      gains_meta: metadata of a gains artifact; when given, it must match ``params`` and
        ``config.factorization``.
    """
    n_steps = int(round(t_final / dt)) if np.isfinite(t_final) else 0
    check_step(dt, n_steps)
    if isinstance(config, str):
        design = loop_design(config)
        if evaluation is None:
            evaluation = default_evaluation(start=design.eval_start)
        config = design_loop(config, window_capacity=max(
            LoopConfig().window_capacity, window_capacity(float(evaluation.window), dt)))
    config = config.validated()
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
