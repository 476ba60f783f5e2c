"""The closed loop of :func:`eabs_jax.closed_loop.simulate.simulate_jit`, rebuilt with the step
function, ``lax.scan`` unroll and reverse-mode checkpointing as parameters (bench only).

``rollout(..., step=loop_step)`` is the same computation as ``simulate_jit`` (the tests pin
it); ``step=loop_step_reference`` is the pre-optimisation path.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from eabs_jax.closed_loop.metrics import accumulators_init, finalize
from eabs_jax.closed_loop.simulate import (fault_spans, initial_loop_state, make_body, make_loop,
                                           scan_steps, window_block)
from eabs_jax.closed_loop.step import loop_step

CHECKPOINTS = ("none", "step", "segment")


def rollout(params, gains, scenario, key, evaluation, dt, n_steps: int, config, step=loop_step,
            unroll: int = 1, checkpoint: str = "none", segment: int = 100):
    """(final LoopState, RunMetrics) of one run; ``vmap`` over ``key`` for a batch.

    ``checkpoint``: ``none`` (reverse mode stores every step's residuals), ``step``
    (``jax.checkpoint`` on the scan body: only the carry is stored per step) or ``segment``
    (scan of ``n_steps/segment`` checkpointed segments: the carry is stored per segment).
    """
    loop = make_loop(params, gains, scenario, evaluation, dt, config)
    spans = fault_spans(scenario, n_steps * loop.dt)
    body = make_body(loop, key, spans, step)
    init = (initial_loop_state(params, gains, loop.model, config.window_capacity),
            accumulators_init())
    ks = jnp.arange(n_steps)
    if checkpoint == "none":
        carry, _ = scan_steps(body, init, ks, loop, window_block(n_steps), unroll)
    elif checkpoint == "step":
        carry, _ = scan_steps(jax.checkpoint(body), init, ks, loop, window_block(n_steps), unroll)
    elif checkpoint == "segment":
        if n_steps % segment:
            raise ValueError(f"n_steps={n_steps} is not a multiple of segment={segment}")

        @jax.checkpoint
        def seg(c, kk):
            return scan_steps(body, c, kk, loop, window_block(segment), unroll)[0], None

        carry, _ = jax.lax.scan(seg, init, ks.reshape(-1, segment))
    else:
        raise ValueError(f"unknown checkpoint {checkpoint!r}; choose one of {CHECKPOINTS}")
    final, acc = carry
    return final, finalize(acc, final.x[0] > params.v_L, spans, loop.dt)
