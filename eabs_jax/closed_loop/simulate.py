"""The whole closed loop over ``lax.scan``: plant + observers + controller + evaluation.

``simulate(params, gains, scenario, key, ...)`` is the thin, validating public function;
``simulate_jit`` the jitted core (static: ``n_steps`` and the structure of ``config``; its
numeric levels traced, :func:`eabs_jax.closed_loop.config.split_levels`), ``vmap``- and
``grad``-compatible.  The run stops at ``v <= v_L`` by masking inside the fixed-length scan.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.closed_loop.config import (LoopConfig, LoopLevels, Scenario, loop_structure,
                                         split_levels)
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


def curve_peaks(params: Params):
    """``(nominal peak slip, true runway peak friction)``: what :func:`make_loop` reads off its
    two curve grids."""
    return nominal_peak_slip(params), runway_peak_friction(params)


def make_loop(params: Params, gains: GainSet, scenario: Scenario, evaluation: Evaluation, dt,
              config: LoopConfig, peaks=None, levels: LoopLevels | None = None) -> Loop:
    """Everything a run holds fixed (the T-S model, the nominal peak slip, ...); ``peaks``:
    :func:`curve_peaks` of ``params`` when already known; ``levels``: the numeric levels
    (traced), None for those of ``config`` (constants of the program)."""
    model = ts_model(params, config.factorization)
    peaks = curve_peaks(params) if peaks is None else peaks
    levels = split_levels(config)[1] if levels is None else levels
    return Loop(params, gains, model, scenario, evaluation, loop_structure(config), levels,
                jnp.asarray(dt, float), *peaks)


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


def block_advance(body, loop: Loop, unroll: int = 1):
    """``advance((state, acc), kb) -> ((state, acc), outputs)``: the steps ``kb`` (one block of
    consecutive step indices) of :func:`scan_steps` with the ring window read once before the
    block and written once after it."""
    lag, _ = window_lag(loop.evaluation.window, loop.dt)

    def inner(carry, xs):
        (state, acc), (k, i, oldest, previous) = carry, xs
        win = state.window._replace(oldest=oldest, previous=previous, index=i)
        return body((state._replace(window=win), acc), k)

    def advance(carry, kb):
        state, acc = carry
        buffer = state.window.buffer
        slots = buffer.shape[1]
        oldest = jnp.take(buffer, (kb - lag) % slots, axis=1)   # (2, block)
        previous = jnp.take(buffer, kb % slots, axis=1)
        # the block starts as the slots it overwrites, so a slot an inactive step does not
        # write keeps its old sample, as in the per-step buffer
        win = BlockWindow(previous, state.window.running, oldest[:, 0], previous[:, 0],
                          jnp.asarray(0))
        (state, acc), out = jax.lax.scan(inner, (state._replace(window=win), acc),
                                         (kb, jnp.arange(kb.shape[0]), oldest.T, previous.T),
                                         unroll=unroll)
        buffer = buffer.at[:, kb % slots].set(state.window.block)
        return (state._replace(window=WindowState(buffer, state.window.running)), acc), out

    return advance


def blocked(init, loop: Loop, block: int) -> bool:
    """Whether :func:`scan_steps` advances the ring window in blocks of ``block`` steps."""
    return block > 1 and isinstance(init[0].window, WindowState) and loop.config.window == "ring"


def scan_steps(body, init, ks, loop: Loop, block: int, unroll: int = 1):
    """``lax.scan(body, init, ks)`` with the ring window advanced in blocks of ``block`` steps.

    XLA copies a loop-carried buffer that is read and updated in place in one iteration (the
    whole ``(2, capacity)`` window, twice per step; ``eabs bench`` measures it).  Here the
    outer scan reads, per block, the buffer samples its steps need (``k - n`` and the slot of
    ``k``), the inner scan runs ``body`` on a :class:`BlockWindow` (a ``(2, block)`` buffer),
    and the block's samples are written back once (:func:`block_advance`).  Same values as the
    per-step scan, bit for bit (``tests/test_closed_loop.py``).  ``body(carry, k)`` with
    ``carry = (LoopState, accumulators)``; the stacked outputs are those of ``lax.scan`` over
    ``ks``.  ``unroll`` goes to the scan over steps.
    """
    n_steps = ks.shape[0]
    if not blocked(init, loop, block):
        return jax.lax.scan(body, init, ks, unroll=unroll)
    if n_steps % block:
        raise ValueError(f"{n_steps} steps are not a multiple of the block length {block}")
    carry, out = jax.lax.scan(block_advance(body, loop, unroll), init, ks.reshape(-1, block))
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


def prepare_run(params: Params, gains: GainSet, scenario: Scenario, key,
                evaluation: Evaluation, dt, n_steps: int, config: LoopConfig, step=loop_step,
                peaks=None, levels: LoopLevels | None = None):
    """``(loop, spans, body, init)`` of one run: what it holds fixed (``peaks``, ``levels``:
    see :func:`make_loop`), its fault spans, the scan body (:func:`make_body`) and the initial
    ``(LoopState, accumulators)``."""
    loop = make_loop(params, gains, scenario, evaluation, dt, config, peaks, levels)
    spans = fault_spans(scenario, n_steps * loop.dt)
    body = make_body(loop, key, spans, step, record=config.record_every > 0)
    init = (initial_loop_state(params, gains, loop.model, config.window_capacity),
            accumulators_init())
    return loop, spans, body, init


def finish_run(acc, final: LoopState, spans, loop: Loop) -> RunMetrics:
    """The run's metrics from its accumulators and final state (braking still at the end?)."""
    return finalize(acc, final.x[0] > loop.params.v_L, spans, loop.dt)


def run_loop(params: Params, gains: GainSet, scenario: Scenario, key, evaluation: Evaluation,
             dt, n_steps: int, config: LoopConfig, step=loop_step,
             levels: LoopLevels | None = None) -> SimResult:
    """The closed loop as a traceable function (what :func:`simulate_jit` compiles).

    ``config.checkpoint``: ``"none"`` (reverse mode stores every step's residuals), ``"step"``
    (``jax.checkpoint`` on the scan body: the carry is stored per step) or ``"segment"``
    (a scan of checkpointed segments of :func:`segment_length` steps: the carry is stored per
    segment).  ``config.unroll`` goes to the scan over steps.  ``step`` is the one-step
    function (:func:`eabs_jax.closed_loop.step.loop_step`; the benchmark's diffrax peer passes
    it with another integrator).  ``levels``: the numeric levels as traced values (then
    ``config``'s own are ignored), None for ``config``'s as constants.
    """
    if config.precision == "float32":
        return _in_float32(run_loop, params, gains, scenario, key, evaluation, dt, n_steps,
                           config, step, levels)
    loop, spans, body, init = prepare_run(params, gains, scenario, key, evaluation, dt,
                                          n_steps, config, step, levels=levels)
    mode = config.checkpoint_mode
    if mode == "step":
        body = jax.checkpoint(body)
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
    return SimResult(finish_run(acc, final, spans, loop), trace, final)


#: Longest segment of steps between two checks of :func:`run_batch` for stopped runs.
MAX_SEGMENT = 500


def segment_steps(n_steps: int) -> int:
    """:func:`run_batch`'s segment: the largest multiple of :func:`window_block` ``(n_steps)``
    up to :data:`MAX_SEGMENT` that divides ``n_steps`` (the blocks of the whole-horizon scan,
    so the same program inside)."""
    block = window_block(n_steps)
    return block * window_block(n_steps // block, max(MAX_SEGMENT // block, 1))


def stops_early(config: LoopConfig, n_steps: int) -> bool:
    """Whether :func:`run_batch` can end a batch before the horizon: float64, no trace, no
    checkpointing, and segments shorter than the horizon."""
    return (config.precision == "float64" and config.record_every == 0
            and config.checkpoint_mode == "none" and segment_steps(n_steps) < n_steps)


def run_batch(make_run, runs, live, evaluation: Evaluation, dt, n_steps: int,
              config: LoopConfig) -> RunMetrics:
    """Metrics of a batch of runs, ending once no live run brakes any more.

    ``make_run(run) -> (params, gains, scenario, key)`` builds one run from its row of
    ``runs`` (a pytree with a leading batch axis; ``live``: a boolean per row, False for
    padding).  Every run is :func:`run_loop`'s, scanned over segments of
    :func:`segment_steps` steps; once every live run has reached ``v <= v_L`` the segments
    left are skipped (``lax.cond``).  A stopped run's states and accumulators are held
    by the step's own masking, so its metrics are those of the whole horizon, bit for bit
    (``tests/test_batch.py``); rows without ``live`` hold nobody up, their metrics are those
    of wherever the batch ended.  Each segment builds its runs again from ``runs`` inside its
    ``vmap``, so what a run holds fixed and shares with the others stays unbatched, as in
    ``vmap(run_loop)``.  Where the batch cannot end early (:func:`stops_early`),
    ``vmap(run_loop)`` over the whole horizon.
    """
    def whole(run):
        params, gains, scenario, key = make_run(run)
        return run_loop(params, gains, scenario, key, evaluation, dt, n_steps, config).metrics

    if not stops_early(config, n_steps):
        return jax.vmap(whole)(runs)
    seg = segment_steps(n_steps)

    def prepared(run, peaks=None):
        return prepare_run(*make_run(run), evaluation, dt, n_steps, config, peaks=peaks)

    def start(run):
        loop, _, _, init = prepared(run)
        return init, (loop.peak_slip, loop.peak_friction)

    def advance(run, carry, peaks, k0):
        loop, _, body, _ = prepared(run, peaks)
        carry, _ = scan_steps(body, carry, k0 + jnp.arange(seg), loop, window_block(n_steps),
                              config.unroll)
        return carry, carry[0].x[0] > loop.params.v_L

    def finish(run, carry, peaks):
        loop, spans, _, _ = prepared(run, peaks)
        return finish_run(carry[1], carry[0], spans, loop)

    init, peaks = jax.vmap(start)(runs)

    def next_segment(state, k0):
        carry, active = state
        # a while_loop on the same condition ran the step at 0.6-0.75x this speed on XLA:CPU
        # (a loop of unknown trip count), so a scan of known length skips the segments left
        return jax.lax.cond(jnp.any(live & active),
                            lambda c: jax.vmap(advance, (0, 0, 0, None))(runs, c, peaks, k0),
                            lambda c: (c, active), carry), None

    (carry, _), _ = jax.lax.scan(next_segment, (init, jnp.ones(live.shape, bool)),
                                 jnp.arange(n_steps // seg) * seg)
    return jax.vmap(finish)(runs, carry, peaks)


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


def _in_float32(run, params, gains, scenario, key, evaluation, dt, n_steps, config, step,
                levels=None):
    """``run`` traced with 64-bit types off (``LoopConfig.precision = "float32"``): inputs
    rounded to float32, the result's floating leaves returned as float64."""
    args = _cast((params, gains, scenario, evaluation, dt, levels), jnp.float32)
    with jax.enable_x64(False):
        result = run(*args[:3], key, args[3], args[4], n_steps,
                     config._replace(precision="float64"), step, args[5])
    return _cast(result, jnp.float64)


def simulate_jit(params: Params, gains: GainSet, scenario: Scenario, key, evaluation: Evaluation,
                 dt, n_steps: int, config: LoopConfig) -> SimResult:
    """Jitted closed loop (:func:`run_loop`); no input checks (use :func:`simulate`).

    One compiled program per ``n_steps`` and structure of ``config``: its numeric levels
    (:data:`eabs_jax.closed_loop.config.LEVEL_FIELDS`) are traced arguments, so another guard
    level or target scale reuses it.  (In float32 the levels stay constants of the program,
    rounded once from their float64 values, as in the batch engine's programs.)"""
    if config.precision == "float32":
        return _simulate_levels(params, gains, scenario, key, evaluation, dt, None, n_steps,
                                config)
    structure, levels = split_levels(config)
    return _simulate_levels(params, gains, scenario, key, evaluation, dt, levels, n_steps,
                            structure)


@partial(jax.jit, static_argnames=("n_steps", "config"))
def _simulate_levels(params, gains, scenario, key, evaluation, dt, levels: LoopLevels | None,
                     n_steps: int, config: LoopConfig) -> SimResult:
    return run_loop(params, gains, scenario, key, evaluation, dt, n_steps, config,
                    levels=levels)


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
