"""The closed loop of :func:`eabs_jax.closed_loop.simulate.simulate_jit`, rebuilt with the step
function, ``lax.scan`` unroll and reverse-mode checkpointing as parameters (bench only).

``rollout(..., step=loop_step)`` is the same computation as ``simulate_jit`` (the tests pin
it); ``step=loop_step_reference`` is the pre-optimisation path.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from eabs_jax.closed_loop.metrics import accumulate, accumulators_init, finalize
from eabs_jax.closed_loop.simulate import initial_loop_state, nominal_peak_slip
from eabs_jax.closed_loop.step import Loop, loop_step
from eabs_jax.evaluation import alarms
from eabs_jax.faults import fault_span
from eabs_jax.ts import ts_model

CHECKPOINTS = ("none", "step", "segment")


def make_loop(params, gains, scenario, evaluation, dt, config):
    model = ts_model(params, config.factorization)
    return Loop(params, gains, model, scenario, evaluation, config, jnp.asarray(dt, float),
                nominal_peak_slip(params))


def rollout(params, gains, scenario, key, evaluation, dt, n_steps: int, config, step=loop_step,
            unroll: int = 1, checkpoint: str = "none", segment: int = 100):
    """(final LoopState, RunMetrics) of one run; ``vmap`` over ``key`` for a batch.

    ``checkpoint``: ``none`` (reverse mode stores every step's residuals), ``step``
    (``jax.checkpoint`` on the scan body: only the carry is stored per step) or ``segment``
    (scan of ``n_steps/segment`` checkpointed segments: the carry is stored per segment).
    """
    loop = make_loop(params, gains, scenario, evaluation, dt, config)
    horizon = n_steps * loop.dt
    spans = (fault_span(scenario.sensor, horizon), fault_span(scenario.actuator, horizon))

    def body(carry, k):
        state, acc = carry
        new_state, signals = step(state, k, key, loop)
        fired = alarms(signals.J, evaluation, signals.t)
        acc = accumulate(acc, signals, fired, spans, evaluation, loop.dt, params.R)
        return (new_state, acc), None

    init = (initial_loop_state(params, gains, loop.model, config.window_capacity),
            accumulators_init())
    ks = jnp.arange(n_steps)
    if checkpoint == "none":
        carry, _ = jax.lax.scan(body, init, ks, unroll=unroll)
    elif checkpoint == "step":
        carry, _ = jax.lax.scan(jax.checkpoint(body), init, ks, unroll=unroll)
    elif checkpoint == "segment":
        if n_steps % segment:
            raise ValueError(f"n_steps={n_steps} is not a multiple of segment={segment}")

        @jax.checkpoint
        def seg(c, kk):
            return jax.lax.scan(body, c, kk, unroll=unroll)[0], None

        carry, _ = jax.lax.scan(seg, init, ks.reshape(-1, segment))
    else:
        raise ValueError(f"unknown checkpoint {checkpoint!r}; choose one of {CHECKPOINTS}")
    final, acc = carry
    return final, finalize(acc, final.x[0] > params.v_L, spans, loop.dt)
