"""Open-loop braking with a constant (or scheduled) motor current."""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from eabs_jax.integrate import STEPPERS, OpenLoopTrace, check_step
from eabs_jax.params import Params, validate_params
from eabs_jax.plant import initial_state, plant_rhs, project_state, saturate_current


@partial(jax.jit, static_argnames=("n_steps", "load_transfer", "method"))
def _simulate_open_loop(p, current, dt, n_steps, load_transfer, method):
    step = STEPPERS[method]
    u = saturate_current(current, p)

    def body(carry, k):
        x = carry
        t = k * dt
        rhs = lambda tt, xx: plant_rhs(tt, xx, u, p, 0.0, load_transfer)
        x_next = project_state(step(rhs, t, x, dt))
        active = x[0] > p.v_L
        x_next = jnp.where(active, x_next, x)   # freeze once stopped (anti-skid cut-off)
        return x_next, (t + dt, x_next, active)

    _, (t, x, active) = jax.lax.scan(body, initial_state(p), jnp.arange(n_steps))
    return OpenLoopTrace(t, x, active)


def simulate_open_loop(p: Params, current, dt: float = 1e-3, n_steps: int = 20000,
                       load_transfer: bool = False, method: str = "rk4") -> OpenLoopTrace:
    """Brake from ``x(0)`` with a constant motor current (A), until ``v <= v_L``.

    The scan has a fixed length; once ``v <= v_L`` the state is frozen (masked).

    Raises:
      ValueError: naming the field, for a non-positive ``dt``/``n_steps``, an unknown method,
        a non-finite current or invalid parameters (checked when they are concrete values,
        i.e. not under ``jit``/``vmap``/``grad`` tracing).
    """
    check_step(dt, n_steps)
    if not _traced(p):
        validate_params(p)
    if not _traced(current) and not bool(jnp.all(jnp.isfinite(jnp.asarray(current, float)))):
        raise ValueError(f"current must be finite, got {current}")
    if method not in STEPPERS:
        raise ValueError(f"unknown method {method!r}; choose one of {sorted(STEPPERS)}")
    return _simulate_open_loop(p, jnp.asarray(current, float), jnp.asarray(dt, float),
                               int(n_steps), bool(load_transfer), method)


def _traced(tree) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


def stopping_metrics(trace: OpenLoopTrace, dt: float):
    """Stopping time (s) and distance (m) until ``v <= v_L`` (NaN if never reached)."""
    v = trace.x[:, 0]
    active = trace.active
    steps = jnp.sum(active)
    distance = jnp.sum(jnp.where(active, v, 0.0)) * dt
    stopped = ~active[-1]
    return (jnp.where(stopped, steps * dt, jnp.nan), jnp.where(stopped, distance, jnp.nan))


def interpolated_stopping_metrics(trace: OpenLoopTrace, dt: float, v0, v_L):
    """Stopping time (s) and distance (m) with the ``v = v_L`` crossing interpolated in the step.

    :func:`stopping_metrics` counts whole steps, so it is piecewise constant in the inputs and its
    autodiff gradient misses the boundary term ``v_L dT/du``.  Here full steps contribute the
    trapezoid ``dt (v_k + v_{k+1}) / 2`` and the crossing step the fraction
    ``f = (v_k - v_L) / (v_k - v_{k+1})`` of it (linear in time), so time and distance are
    continuous in the inputs and ``jax.grad`` gives their derivative.  ``v0`` is the initial
    speed (the trace excludes it).  NaN if ``v_L`` is never reached.
    """
    v_end = trace.x[:, 0]
    v_start = jnp.concatenate([jnp.reshape(jnp.asarray(v0, v_end.dtype), (1,)), v_end[:-1]])
    crossing = trace.active & (v_end <= v_L)
    full = trace.active & ~crossing
    drop = jnp.where(crossing, v_start - v_end, 1.0)
    frac = jnp.where(crossing, (v_start - v_L) / drop, 0.0)
    time = (jnp.sum(full) + jnp.sum(frac)) * dt
    distance = (jnp.sum(jnp.where(full, 0.5 * (v_start + v_end), 0.0))
                + jnp.sum(jnp.where(crossing, frac * 0.5 * (v_start + v_L), 0.0))) * dt
    stopped = jnp.any(crossing)
    return jnp.where(stopped, time, jnp.nan), jnp.where(stopped, distance, jnp.nan)
