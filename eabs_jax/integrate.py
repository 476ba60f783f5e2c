"""Fixed-step integrators over ``jax.lax.scan`` (jit-, vmap- and grad-friendly)."""
from __future__ import annotations

from typing import Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp

Method = Literal["rk4", "euler"]


def rk4_step(rhs: Callable, t, x, dt):
    """One classical Runge-Kutta step of ``dx/dt = rhs(t, x)`` (order 4).

    ``x`` is any pytree (an array, or the closed loop's joint plant / observer / filter
    state); ``rhs`` returns a pytree of the same structure.  Each leaf sees the same
    arithmetic as the array form, and no ravel / unravel happens per stage.
    """
    return _rk4_from(rhs, t, x, dt, rhs(t, x))


def euler_step(rhs: Callable, t, x, dt):
    """One explicit Euler step (order 1; a cheap reference), on any pytree ``x``."""
    return jax.tree_util.tree_map(lambda a, b: a + dt * b, x, rhs(t, x))


def sampled_data_step(rhs: Callable, t, s, dt, plant_substeps: int = 1):
    """One sample period of a sampled-data loop: continuous plant, discrete-time controller.

    ``s = (x, *c)``: ``x`` the plant state, ``c`` the computer's states (observers, filters,
    estimators).  The computer runs at the sample period: ``c_{k+1} = c_k + dt f_c(t_k, s_k)``
    (forward-Euler discretisation at the sample instant, the form a flight computer executes),
    its inputs sampled at ``t_k``.  The plant stays continuous: ``plant_substeps`` RK4 steps of
    ``dt / plant_substeps`` with the computer's states held at ``c_k`` (zero-order hold of its
    outputs).  Only the plant part of ``rhs`` is evaluated between samples.
    """
    x, rest = s[0], tuple(s[1:])
    k1 = rhs(t, s)
    plant = lambda tt, xx: rhs(tt, (xx,) + rest)[0]
    h = dt / plant_substeps
    for i in range(plant_substeps):
        ti = t + i * h
        x = _rk4_from(plant, ti, x, h, k1[0]) if i == 0 else rk4_step(plant, ti, x, h)
    tm = jax.tree_util.tree_map
    return (x,) + tm(lambda a, b: a + dt * b, rest, tuple(k1[1:]))


def _rk4_from(rhs: Callable, t, x, dt, k1):
    """:func:`rk4_step` with its first stage ``k1 = rhs(t, x)`` given."""
    tm = jax.tree_util.tree_map
    k2 = rhs(t + 0.5 * dt, tm(lambda a, b: a + 0.5 * dt * b, x, k1))
    k3 = rhs(t + 0.5 * dt, tm(lambda a, b: a + 0.5 * dt * b, x, k2))
    k4 = rhs(t + dt, tm(lambda a, b: a + dt * b, x, k3))
    return tm(lambda a, b1, b2, b3, b4: a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
              x, k1, k2, k3, k4)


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
