"""Friction estimate from the fuselage equation (1) and the measured ground speed.

The braking friction ``mu_m`` is the one unknown force in eq. (1):
``m dv/dt = T_r(v) - F_x(v) - mu_n n2 N2(v) - mu_m n1 N1(v)``, with the loads of eq. (2).
Treating ``mu_m`` as a slowly varying state, a second-order observer on ``[v_f, mu_hat]``
driven by the INS/GPS ground speed ``y_v``::

    dv_f/dt   = (T_r - F_x - mu_n n2 N2 - mu_hat n1 N1)/m + 2 zeta omega (y_v - v_f)
    dmu_hat/dt = -(omega^2 m / n1 N1) (y_v - v_f)

has the error dynamics ``s^2 + 2 zeta omega s + omega^2`` for constant ``mu_m``
(``e_v' = -(n1 N1/m) e_mu - 2 zeta omega e_v``, ``e_mu' = (omega^2 m/n1 N1) e_v``).

Why it separates the three effects (docs/method.md section 3): the estimate reads only the
ground-speed channel and the aircraft's own equation of motion, so a wheel-speed sensor fault
(which enters ``y_w`` only) cannot move it; an actuator fault changes the brake torque, hence
the slip and the friction the runway returns, and the estimate follows that real friction (as
it should: the tyre force is what it is); a runway that differs from the report moves it to
the true friction.  What stays indistinguishable from a friction change is a ground-speed
sensor fault or an unmodelled longitudinal force (thrust reverser, a wrong mass), which this
estimator would read as friction.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from eabs_jax.params import Params
from eabs_jax.plant import aero_drag, clamp_force, gear_loads, residual_thrust
from eabs_jax.tyre import magic_formula

#: Default natural frequency omega (rad/s) of the estimate's error dynamics, damping 1/sqrt(2).
FRICTION_BANDWIDTH = 12.0
#: Default rate (1/s) at which the reported curve's scale follows the estimate.
SCALE_RATE = 10.0
DAMPING = 2.0 ** -0.5


class FrictionEstimate(NamedTuple):
    """State of the friction estimator."""

    v_f: jnp.ndarray     # () filtered ground speed (m/s)
    mu_hat: jnp.ndarray  # () estimated braking friction coefficient mu_m (-)
    mu_ref: jnp.ndarray  # () reported curve at the measured slip, through the same filter (-)
    dmu_ref: jnp.ndarray  # () its derivative (1/s)
    scale: jnp.ndarray   # () scale c of the reported curve, mu_m ~ c MF_reported(lambda) (-)
    v_g: jnp.ndarray     # () filtered ground speed of the ground-speed-only estimate (m/s)
    mu_g: jnp.ndarray    # () ground-speed-only friction estimate (-), the same observer
                         # without the brake-torque prediction


def friction_estimate_init(y_v) -> FrictionEstimate:
    """Start at the first ground-speed sample, no braking friction, the reported curve."""
    zero = jnp.zeros(())
    y_v = jnp.asarray(y_v, float)
    return FrictionEstimate(y_v, zero, zero, zero, jnp.ones(()), y_v, zero)


def torque_friction(torque, v, p: Params):
    """Friction coefficient whose tyre force balances the wheel ``torque`` (N m) of eq. (3),
    ``torque = mu N1 R`` with the main-gear load ``n1 N1`` of eq. (2) at the speed ``v``."""
    main, _ = gear_loads(jnp.maximum(v, p.v_L), 0.0, p)
    return p.n1 * torque / (p.R * main)


def brake_friction(y_P, v, p: Params):
    """Friction that balances the measured brake torque on a quasi-static wheel,
    ``k_b Pa = mu n1 N1 R / n1`` (eq. (2) with ``dw/dt = 0``): the tyre force the clamp force
    predicts, from a sensor that a wheel-speed fault does not reach."""
    return torque_friction(p.k_b * clamp_force(y_P), v, p)


def friction_value(state: FrictionEstimate, brake=0.0):
    """The friction estimate ``mu_hat`` (plus the brake-torque prediction ``brake`` when the
    estimator runs with it, :func:`friction_estimate_rhs`)."""
    return state.mu_hat + brake


def _fuselage_observer_rhs(v_f, mu, y_v, p: Params, bandwidth):
    """``(dv_f/dt, dmu_hat/dt)`` of the observer on eq. (1)-(2) at the friction ``mu``."""
    v = jnp.maximum(v_f, p.v_L)
    main, nose = gear_loads(v, mu, p)
    innovation = y_v - v_f
    dv = ((residual_thrust(v, p) - aero_drag(v, p) - p.mu_n * nose - mu * main) / p.m
          + 2.0 * DAMPING * bandwidth * innovation)
    return dv, -(bandwidth**2 * p.m / main) * innovation


def where_level(condition, x, y):
    """``x`` where ``condition``, else ``y``, for the loop's numeric levels: ``jnp.where`` when
    the levels are traced, a Python choice when they are constants of the program (the
    constant then stays a Python number, folded at trace time as before)."""
    if isinstance(condition, bool):
        return x if condition else y
    return jnp.where(condition, x, y)


def friction_estimate_rhs(state: FrictionEstimate, y_v, slip, p: Params,
                          bandwidth=FRICTION_BANDWIDTH, scale_rate=SCALE_RATE,
                          floor: float = 0.3, brake=0.0,
                          scale_friction: str = "estimate",
                          scale_bandwidth=0.0) -> FrictionEstimate:
    """d/dt of :class:`FrictionEstimate`.

    ``v_f, mu_hat``: eq. (1)-(2) with ``mu_m`` estimated (module docstring); ``mu_hat``
    follows the true friction through ``H(s) = omega^2 / (s^2 + 2 zeta omega s + omega^2)``.
    ``mu_ref``: the reported curve at the measured ``slip`` through the same ``H``, so the two
    are compared without the estimate's lag.  ``scale``:
    ``dc/dt = r (mu_hat - c mu_ref) / mu_ref`` (first order at rate ``r`` 1/s towards
    ``mu_hat / mu_ref``), updated only while ``mu_ref`` exceeds ``floor`` times the curve's
    peak (below, the brake is not applied enough to tell).

    ``brake``: the brake-torque prediction :func:`brake_friction` (0: none).  With it the
    estimated friction is ``brake + mu_hat`` and ``mu_hat`` only estimates the remainder, the
    wheel's own inertia and damping torque, which is small and slow while the wheel is
    modulated: a change of the clamp force (an actuator fault, the brake-force loop ringing at
    the current limit) reaches the estimate without the observer's lag.

    ``scale_friction``: the friction the scale learns from: ``"estimate"`` (``brake +
    mu_hat``) or ``"ground_speed"``: ``v_g, mu_g``, the same observer without the brake
    prediction, which lags the true friction through the same ``H`` as ``mu_ref`` (the brake
    prediction leads it, and on a low-friction runway, where the wheel's inertia torque is a
    large part of the brake torque, swings with the clamp-force modulation), at its own
    natural frequency ``scale_bandwidth`` (rad/s; 0: ``bandwidth``), with ``mu_ref``
    through the same ``H``.  With ``"estimate"`` the states ``v_g, mu_g`` are held.
    """
    mu = friction_value(state, brake)
    dv, dmu = _fuselage_observer_rhs(state.v_f, mu, y_v, p, bandwidth)
    omega_ref = bandwidth       # natural frequency of the mu_ref filter: that of the scale's mu
    if scale_friction == "ground_speed":
        omega_ref = where_level(scale_bandwidth > 0, scale_bandwidth, bandwidth)
        dv_g, dmu_g = _fuselage_observer_rhs(state.v_g, state.mu_g, y_v, p, omega_ref)
        mu = state.mu_g
    else:
        dv_g, dmu_g = jnp.zeros_like(state.v_g), jnp.zeros_like(state.mu_g)
    ddmu_ref = (omega_ref**2 * (magic_formula(slip, p.nominal) - state.mu_ref)
                - 2.0 * DAMPING * omega_ref * state.dmu_ref)
    informative = state.mu_ref > floor * p.nominal.D
    dscale = jnp.where(informative, scale_rate * (mu - state.scale * state.mu_ref)
                       / jnp.where(informative, state.mu_ref, 1.0), 0.0)
    return FrictionEstimate(dv, dmu, state.dmu_ref, ddmu_ref, dscale, dv_g, dmu_g)


def scale_learning_rate(t, J1, J1_threshold, start, scale_rate, tracking, gate,
                        informative=True):
    """Rate (1/s) at which the curve scale learns at time ``t``: ``scale_rate`` before the
    evaluation ``start`` (the brake-application phase), ``tracking x scale_rate`` after it,
    and 0 while ``J1`` exceeds ``gate x J1_threshold`` (a wheel-speed sensor fault must not
    be learnt as runway) or, after the start, while the operating point is not
    ``informative`` (the closed loop's rule: :func:`curve_is_flat`)."""
    early = t < start
    learning = early | ((J1 < gate * J1_threshold) & informative)
    return scale_rate * learning * jnp.where(early, 1.0, tracking)


def curve_elasticity(slip, curve):
    """``d ln mu / d ln lambda`` of the magic-formula ``curve`` at ``slip`` (the peak-slip
    search's ``e_0`` at the reported target, :func:`curve_is_flat`)."""
    mu, slope = jax.jvp(lambda s: magic_formula(s, curve), (slip,), (jnp.ones_like(slip),))
    return slope * slip / mu


def curve_is_flat(slip, curve, elasticity_bound):
    """``|d ln mu / d ln lambda| < elasticity_bound`` of the reported ``curve`` at ``slip``
    (taken >= 1e-3).  The learnt scale is ``mu_hat / mu_ref(lambda)``: a relative slip error
    ``d lambda / lambda`` (a wheel-speed error of ``v d lambda / R`` rad/s) moves it by the
    elasticity times that, so where the curve is steep (the brake applied lightly, released,
    or a sensor reading the wheel too fast) a small sensor fault is learnt as runway; near the
    peak it is not."""
    return jnp.abs(curve_elasticity(jnp.maximum(slip, 1e-3), curve)) < elasticity_bound
