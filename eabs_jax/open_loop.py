"""Open-loop braking with a constant (or scheduled) motor current."""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from eabs_jax.integrate import STEPPERS, OpenLoopTrace, check_step
from eabs_jax.params import Params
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
    """
    check_step(dt, n_steps)
    if method not in STEPPERS:
        raise ValueError(f"unknown method {method!r}; choose one of {sorted(STEPPERS)}")
    return _simulate_open_loop(p, jnp.asarray(current, float), jnp.asarray(dt, float),
                               int(n_steps), bool(load_transfer), method)


def stopping_metrics(trace: OpenLoopTrace, dt: float):
    """Stopping time (s) and distance (m) until ``v <= v_L`` (NaN if never reached)."""
    v = trace.x[:, 0]
    active = trace.active
    steps = jnp.sum(active)
    distance = jnp.sum(jnp.where(active, v, 0.0)) * dt
    stopped = ~active[-1]
    return (jnp.where(stopped, steps * dt, jnp.nan), jnp.where(stopped, distance, jnp.nan))
