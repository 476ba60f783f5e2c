"""Nonlinear EABS plant, eq. (1)-(10) with the readings of docs/method.md section 1.

State ``x = [v, w, Pa, wm]`` (m/s, rad/s, N, rad/s), input ``u`` = motor current (A).

Two physical constraints the paper leaves out are modelled explicitly:

* **Clamp force is a contact force.** The ``Pa`` state is the screw position in force units
  (``c_b x_e``, eq. (7)); it may go negative, which is an air gap between pad and disc.
  The force that brakes the wheel and loads the motor is ``max(Pa, 0)``
  (:func:`clamp_force`).
* **The brake is dissipative (Coulomb stick).** ``w >= 0``: the integrator projects ``w``
  back to 0 after each step (:func:`project_state`), and at ``w = 0`` the wheel stays locked
  while the brake torque exceeds the tyre torque, then spins up (:func:`wheel_acceleration`).
  A wrong brake command therefore locks the wheel (``lambda = 1``) instead of driving ``w``
  negative.
"""
from __future__ import annotations

import jax.numpy as jnp

from eabs_jax.params import Params, screw_gain
from eabs_jax.tyre import friction_coefficient

#: Speeds below this are only reached by frozen (stopped) runs; guards the 1/v of the slip.
_V_GUARD = 1e-3


def wheel_slip(v, w, R):
    """Longitudinal slip ``lambda = 1 - w R / v`` (below eq. (3))."""
    return 1.0 - w * R / jnp.maximum(v, _V_GUARD)


def residual_thrust(v, p: Params):
    """``T_r = T_i + k_v v``, eq. (1)."""
    return p.T_i + p.k_v * v


def aero_drag(v, p: Params):
    """``F_x = 0.5 rho C_x S_w v^2``, eq. (1)."""
    return 0.5 * p.rho * p.C_x * p.S_w * v**2


def aero_lift(v, p: Params):
    """``F_L = 0.5 rho C_z S_w v^2``, eq. (2)."""
    return 0.5 * p.rho * p.C_z * p.S_w * v**2


def gear_loads(v, mu_m, p: Params, load_transfer: bool = False):
    """Total main- and nose-gear normal loads ``(n1 N1, n2 N2)`` from eq. (2).

    Vertical balance ``n1 N1 + n2 N2 = m g - F_L``; moment balance about the CG
    ``n2 N2 l2 - n1 N1 l1 = -T_r l_T`` (+ ``(F_m + F_n) l_h`` with ``load_transfer``,
    ``F_m = mu_m n1 N1``, ``F_n = mu_n n2 N2``; the two are then solved jointly).
    """
    weight = p.m * p.g - aero_lift(v, p)
    thrust_moment = residual_thrust(v, p) * p.l_T
    if load_transfer:
        main = (weight * (p.l2 - p.mu_n * p.l_h) + thrust_moment) / (
            p.l1 + p.l2 + (mu_m - p.mu_n) * p.l_h)
    else:
        main = (weight * p.l2 + thrust_moment) / (p.l1 + p.l2)
    return main, weight - main


def clamp_force(Pa):
    """Contact force between pad and disc: the stack pushes, never pulls."""
    return jnp.maximum(Pa, 0.0)


def wheel_acceleration(tyre_torque, brake_torque, w, p: Params, torque_disturbance=0.0):
    """dw/dt of one braked main wheel, eq. (2), with Coulomb stick at ``w = 0``.

    Rolling (``w > 0``): ``J_w dw = T_tyre - k_b Pa - B_w w + tau_d``.
    Locked (``w <= 0``): the brake holds the wheel while it exceeds the drive torque,
    so ``J_w dw = max(T_tyre + tau_d - k_b Pa, 0)``.
    """
    drive = tyre_torque + torque_disturbance
    rolling = drive - brake_torque - p.B_w * w
    locked = jnp.maximum(drive - brake_torque, 0.0)
    return jnp.where(w > 0.0, rolling, locked) / p.J_w


def plant_rhs(t, x, u, p: Params, torque_disturbance=0.0, load_transfer: bool = False,
              friction_scale=1.0):
    """Right-hand side ``dx/dt = h_x(x, u_a, w)`` of eq. (10).

    Args:
      t: time (s), unused (the plant is autonomous); kept for the ``(t, x, u, params)``
        convention.
      x: state ``[v, w, Pa, wm]``.
      u: motor current actually applied (A), i.e. ``u_a`` after fault and saturation.
      p: parameters; ``p.runway`` is the true tyre curve.
      torque_disturbance: runway torque disturbance on the wheel ``tau_d`` (N m).
      load_transfer: use the full moment balance of eq. (2) (not T-S exact).
      friction_scale: multiplier of the runway's friction at every slip (a runway patch of
        other friction, :class:`eabs_jax.closed_loop.Scenario`); 1 is the curve itself.
    """
    del t
    v, w, Pa, wm = x[0], x[1], x[2], x[3]
    w_rolling = jnp.maximum(w, 0.0)
    mu_m = friction_scale * friction_coefficient(wheel_slip(v, w_rolling, p.R), p.runway)
    main_load, nose_load = gear_loads(v, mu_m, p, load_transfer)
    force = clamp_force(Pa)
    gain = screw_gain(p)
    dv = (residual_thrust(v, p) - aero_drag(v, p) - p.mu_n * nose_load - mu_m * main_load) / p.m
    tyre_torque = mu_m * main_load / p.n1 * p.R
    dw = wheel_acceleration(tyre_torque, p.k_b * force, w, p, torque_disturbance)
    dPa = p.c_b * gain * wm                                     # eq. (8)
    dwm = (p.K_T * u - gain * force - p.B_v * wm) / p.J_m       # eq. (9)
    return jnp.stack([dv, dw, dPa, dwm])


def project_state(x):
    """Keep the wheel from turning backwards: ``w <- max(w, 0)`` after each step."""
    return x.at[1].set(jnp.maximum(x[1], 0.0))


def initial_state(p: Params):
    """``x(0) = [v0, w0, Pa0, wm0]``."""
    return jnp.stack([jnp.asarray(p.v0, float), jnp.asarray(p.w0, float),
                      jnp.asarray(p.Pa0, float), jnp.asarray(p.wm0, float)])


def saturate_current(u, p: Params):
    """Motor current limit ``|u| <= i_max``."""
    return jnp.clip(u, -p.i_max, p.i_max)
