"""Wheel speed from the aircraft's momentum: a reconstruction that reads no wheel-speed sensor.

The tyre force is internal to the aircraft-plus-wheels system.  Eliminating it between the
fuselage equation (1) and the wheel equation (2),
``m dv/dt = T_r - F_x - mu_n n2 N2 - mu_m n1 N1`` and
``J_w dw/dt = mu_m n1 N1 R / n1 - k_b Pa - B_w w + tau_d``, leaves the combination

    xi = w + c v,    c = m R / (n1 J_w),
    dxi/dt = (R / (n1 J_w)) (T_r - F_x - mu_n n2 N2) - (k_b Pa + B_w w - tau_d) / J_w,

whose right-hand side holds neither the friction nor the tyre curve.  Integrating it from the
ground speed and the clamp force gives ``w_tilde = xi_hat - c v_f`` (``v_f`` the friction
estimate's model-based ground-speed filter, :mod:`eabs_jax.estimation.friction`): a wheel speed
that a wheel-speed sensor fault cannot move and that needs no friction model.

Its errors: ``c (v_f - v)`` (``c`` is about 375 rad/s per m/s: the ground-speed noise through
the filter, and the filter's lag while the friction changes fast), and ``xi_hat - xi``, which
the unmodelled torque disturbance ``tau_d`` drives as a slow random walk and the damping
``B_w / J_w`` decays.  The start value ``xi`` needs the wheel speed once: while
``trusted`` (before the evaluation start, where the wheel-speed sensor is taken as healthy)
``xi_hat`` is pulled towards ``y_w + c v_f`` at ``trust_gain`` 1/s; afterwards it integrates
open-loop.  ``y_w - w_tilde``, low-passed, is a sensor-fault estimate that no friction model
enters: the residual of the ``momentum`` evaluation scheme.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from eabs_jax.params import Params
from eabs_jax.plant import aero_drag, clamp_force, gear_loads, residual_thrust

#: Rate (1/s) at which the momentum estimate is pulled to the measured wheel speed while the
#: sensor is trusted.
TRUST_GAIN = 5.0
#: Bandwidth (rad/s) of the low-pass on the sensor-fault estimate ``y_w - w_tilde``.
RESIDUAL_BANDWIDTH = 4.0


class MomentumEstimate(NamedTuple):
    """State of the momentum wheel-speed reconstruction."""

    xi: jnp.ndarray  # () estimated w + c v (rad/s), c = m R / (n1 J_w)
    fs: jnp.ndarray  # () sensor-fault estimate: y_w - w_tilde through a first-order low-pass


def momentum_ratio(p: Params):
    """``c = m R / (n1 J_w)``: wheel speed (rad/s) per m/s of ground speed in ``xi``."""
    return p.m * p.R / (p.n1 * p.J_w)


def momentum_init(y_w, y_v, p: Params) -> MomentumEstimate:
    """Start from the first wheel-speed and ground-speed samples."""
    return MomentumEstimate(jnp.asarray(y_w + momentum_ratio(p) * y_v, float), jnp.zeros(()))


def momentum_wheel_speed(state: MomentumEstimate, v_f, p: Params):
    """``w_tilde = xi_hat - c v_f`` (rad/s)."""
    return state.xi - momentum_ratio(p) * v_f


def momentum_rhs(state: MomentumEstimate, v_f, y_w, y_P, trusted, p: Params,
                 trust_gain=TRUST_GAIN, bandwidth=RESIDUAL_BANDWIDTH) -> MomentumEstimate:
    """``dxi_hat/dt`` (module docstring), pulled to ``y_w + c v_f`` while ``trusted``; the
    sensor-fault estimate ``fs' = bandwidth (y_w - w_tilde - fs)``."""
    v = jnp.maximum(v_f, p.v_L)
    _, nose = gear_loads(v, 0.0, p)
    w_tilde = momentum_wheel_speed(state, v_f, p)
    external = residual_thrust(v, p) - aero_drag(v, p) - p.mu_n * nose
    dxi = (p.R / (p.n1 * p.J_w)) * external - (p.k_b * clamp_force(y_P) + p.B_w * w_tilde) / p.J_w
    pull = jnp.where(trusted, trust_gain * (y_w + momentum_ratio(p) * v_f - state.xi), 0.0)
    dfs = bandwidth * (y_w - w_tilde - state.fs)
    return MomentumEstimate(dxi + pull, dfs)
