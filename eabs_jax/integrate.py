"""Fixed-step integrators over ``jax.lax.scan`` (jit-, vmap- and grad-friendly)."""
from __future__ import annotations

from typing import Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp

Method = Literal["rk4", "euler"]


def rk4_step(rhs: Callable, t, x, dt):
    """One classical Runge-Kutta step of ``dx/dt = rhs(t, x)`` (order 4)."""
    k1 = rhs(t, x)
    k2 = rhs(t + 0.5 * dt, x + 0.5 * dt * k1)
    k3 = rhs(t + 0.5 * dt, x + 0.5 * dt * k2)
    k4 = rhs(t + dt, x + dt * k3)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def euler_step(rhs: Callable, t, x, dt):
    """One explicit Euler step (order 1; a cheap reference)."""
    return x + dt * rhs(t, x)


STEPPERS = {"rk4": rk4_step, "euler": euler_step}


def check_step(dt, n_steps) -> None:
    """Refuse a non-positive or non-finite step and a non-positive step count."""
    dt_value = float(dt)
    if not (dt_value > 0.0 and jnp.isfinite(dt_value)):
        raise ValueError(f"dt must be a positive finite step in seconds, got {dt}")
    if int(n_steps) <= 0:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps}")


class OpenLoopTrace(NamedTuple):
    """Trajectory of an open-loop run (one row per step, initial state excluded)."""

    t: jnp.ndarray  # (n_steps,) time at the end of each step (s)
    x: jnp.ndarray  # (n_steps, 4) state [v, w, Pa, wm]
    active: jnp.ndarray  # (n_steps,) True while v > v_L (braking still running)
