"""Slip target from the local friction-slip elasticity: a search for the true peak slip.

The reference's ``lambda*`` is a fraction of the *reported* curve's peak slip (docs/method.md
section 4); on a runway whose curve peaks at another slip it sits too far below the peak (less
friction than the runway offers) or too close to it.  A magic-formula curve
``mu = D f(B lambda)`` has the elasticity

    e(lambda) = d ln mu / d ln lambda = B lambda f'(B lambda) / f(B lambda),

a function of ``B lambda`` alone: the slip at which ``e`` equals a given ``e_0`` is the same
fraction of the peak slip whatever ``B`` and ``D`` are (``e`` falls from 1 at zero slip to 0
at the peak).  With ``e_0`` the reported curve's own elasticity at the reported target
``lambda*_0`` (:func:`eabs_jax.estimation.friction.curve_elasticity`; at ``0.8 x`` the peak
slip 0.048 on dry, 0.124 on wet, 0.061 on snow and ice), the search keeps the design's
fraction of the peak on a runway whose curve has another ``B``: it estimates ``e`` where the
wheel runs and moves ``lambda*`` until the estimate reaches ``e_0``.

**Friction from the wheel-torque balance**, eq. (3) solved for the tyre force::

    mu_w = n1 (k_b Pa + J_w dw/dt + B_w w) / (R n1 N1)

from the measured clamp force and wheel speed, both low-passed at ``omega_c`` (the wheel
speed's filtered derivative is the deceleration guard's, docs/method.md section 3a), with the
main-gear load of eq. (2) at the filtered ground speed.  The slip ``lambda_w = 1 - R w_lp /
v_f`` is formed from the same low-passed wheel speed, so the two carry the same lag.

**Local elasticity at the dither frequency.**  A sinusoidal dither ``sin(2 pi f t)`` on
``lambda*`` (relative amplitude ``a``, at most ``DITHER_SLIP_CAP`` in slip, so that the wheel
deceleration it causes on snow and ice, where lambda* is large, stays well below the
deceleration guard's bound) moves the slip.  The deviations of ``mu_w`` and ``lambda_w`` from
their slow means ``mu_bar``, ``lambda_bar`` (first order at ``MEAN_BANDWIDTH``) are demodulated
at ``f``: ``M``, ``L`` (in-phase and quadrature parts, first order at ``FIT_BANDWIDTH``), and::

    e_hat = Re(M conj(L)) / |L|^2 x lambda_bar / mu_bar

the least-squares slope of friction on slip at the dither frequency, made relative; a slow
trend of the slip does not enter it.  While the slip is more than ``SETTLE_BAND`` from its mean
(brake application, a release) the means restart at the present values and ``M``, ``L`` at
zero, so such a transient does not linger in the averages.

**Adaptation**: ``lambda* = lambda*_0 exp(rho)``, ``drho/dt = k (e_hat - e_0)`` while the
estimate is informative (``|L| > q lambda_bar``), the wheel runs near the target
(``|lambda_bar / lambda* - 1| < TRACKING_BAND``) and ``adapting`` holds (the loop: the brake
held, before the evaluation start); while the anti-lock guard releases, ``rho`` falls at
``RELEASE_BACKOFF`` towards 0 (a release takes back a raise of lambda*, never below the design
target); ``rho`` stays in ``[log r_min, log r_max]`` (``RATIO_RANGE``).

What biases it: noise or a sensor fault on the wheel speed adds slip variation that the friction
does not follow (the fault's derivative term is in quadrature with it), which lowers ``e_hat``
and so ``lambda*``: the safe side.  A curve of another family than the reported one (Burckhardt's)
has its own elasticity at a given fraction of its peak.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from eabs_jax.estimation.friction import torque_friction
from eabs_jax.params import Params
from eabs_jax.plant import clamp_force

#: Natural frequency (rad/s) of the slow means mu_bar, lambda_bar.
MEAN_BANDWIDTH = 4.0
#: Rate (1/s) of the running moments of the regression.
FIT_BANDWIDTH = 2.0
#: Adaptation gain k (1/s per unit elasticity error).
ADAPTATION_GAIN = 3.0
#: Range [r_min, r_max] of lambda* / lambda*_0.
RATIO_RANGE = (0.5, 4.0)
#: Smallest relative slip deviation q (rms) for an informative fit.
MIN_EXCITATION = 0.02
#: Largest relative distance of the mean slip from lambda* at which the search adapts.
TRACKING_BAND = 0.3
#: Largest relative slip deviation from its mean (-) at which the averages run; beyond it the
#: means restart at the present values and the phasors at zero.
SETTLE_BAND = 0.2
#: Rate (1/s) at which rho falls while the anti-lock guard releases.
RELEASE_BACKOFF = 2.0
#: Largest dither amplitude in slip (-): at 0.01 and 70 m/s the dither moves the wheel by
#: 2.6 rad/s, 33 rad/s^2 at 2 Hz, well below the deceleration guard's bound.
DITHER_SLIP_CAP = 0.01
#: Dither frequency (Hz) on lambda*.
DITHER_FREQUENCY = 2.0


class SlipSearch(NamedTuple):
    """State of the peak-slip search."""

    Pa_lowpass: jnp.ndarray   # () measured clamp force low-passed at omega_c (N)
    mu_mean: jnp.ndarray      # () slow mean mu_bar of the wheel-torque friction (-)
    slip_mean: jnp.ndarray    # () slow mean lambda_bar of the slip (-)
    mu_phasor: jnp.ndarray    # (2,) in-phase and quadrature parts of mu_w - mu_bar at the
                              # dither frequency (-)
    slip_phasor: jnp.ndarray  # (2,) the same of lambda_w - lambda_bar (-)
    log_ratio: jnp.ndarray    # () rho = log(lambda* / lambda*_0) (-)


def slip_search_init(y_P) -> SlipSearch:
    zero = jnp.zeros(())
    return SlipSearch(jnp.asarray(y_P, float), zero, zero, jnp.zeros(2), jnp.zeros(2), zero)


def wheel_torque_friction(Pa_lowpass, w_lowpass, dw_lowpass, v_f, p: Params):
    """``mu_w``: the tyre force that eq. (3) needs for the filtered clamp force and wheel
    speed, ``n1 (k_b Pa + J_w dw/dt + B_w w) / (R n1 N1)``."""
    torque = p.k_b * clamp_force(Pa_lowpass) + p.J_w * dw_lowpass + p.B_w * w_lowpass
    return torque_friction(torque, v_f, p)


def elasticity_estimate(state: SlipSearch):
    """``e_hat = Re(M conj(L)) / |L|^2 (lambda_bar / mu_bar)`` from the dither-frequency
    phasors ``M`` of the friction and ``L`` of the slip (module docstring); 0 without data."""
    power = jnp.sum(state.slip_phasor**2)
    slope = jnp.sum(state.mu_phasor * state.slip_phasor) / jnp.where(power > 0, power, 1.0)
    return jnp.where(power > 0, slope * state.slip_mean / jnp.maximum(state.mu_mean, 1e-3), 0.0)


def dither_phase(t):
    return 2.0 * jnp.pi * DITHER_FREQUENCY * t


def searched_slip(state: SlipSearch, slip0, t, dither):
    """``lambda* + min(a lambda*, DITHER_SLIP_CAP) sin(2 pi f t)``, ``lambda* = lambda*_0
    exp(rho)``: the searched target with its dither (relative amplitude ``a``)."""
    target = slip0 * jnp.exp(state.log_ratio)
    return target + jnp.minimum(dither * target, DITHER_SLIP_CAP) * jnp.sin(dither_phase(t))


def slip_search_update(state: SlipSearch, t, w_lowpass, dw_lowpass, y_P, v_f, slip_target,
                       target_elasticity, adapting, releasing, dt, bandwidth,
                       p: Params) -> SlipSearch:
    """One step (forward Euler at the sample period ``dt``) of the filters, the demodulation
    and the adaptation.  ``adapting``: the brake is held and the wheel-speed sensor trusted;
    ``releasing``: the anti-lock guard releases (the target backs off); ``slip_target``: the
    undithered lambda* of this step; ``target_elasticity``: ``e_0``; ``bandwidth``:
    ``omega_c``."""
    Pa_lowpass = state.Pa_lowpass + dt * bandwidth * (clamp_force(y_P) - state.Pa_lowpass)
    v = jnp.maximum(v_f, p.v_L)
    mu = wheel_torque_friction(state.Pa_lowpass, w_lowpass, dw_lowpass, v, p)
    slip = 1.0 - p.R * w_lowpass / v
    d_mu, d_slip = mu - state.mu_mean, slip - state.slip_mean
    # a slip transient far larger than the dither (brake application, a release) would linger
    # in the averages: while the slip is that far from its mean, the means restart at the
    # present values and the phasors at zero
    settled = jnp.abs(d_slip) < SETTLE_BAND * state.slip_mean
    mu_mean = jnp.where(settled, state.mu_mean + dt * MEAN_BANDWIDTH * d_mu, mu)
    slip_mean = jnp.where(settled, state.slip_mean + dt * MEAN_BANDWIDTH * d_slip, slip)
    carrier = 2.0 * jnp.stack([jnp.sin(dither_phase(t)), jnp.cos(dither_phase(t))])
    mu_phasor = jnp.where(settled, state.mu_phasor
                          + dt * FIT_BANDWIDTH * (carrier * d_mu - state.mu_phasor), 0.0)
    slip_phasor = jnp.where(settled, state.slip_phasor
                            + dt * FIT_BANDWIDTH * (carrier * d_slip - state.slip_phasor), 0.0)
    informative = (adapting
                   & (jnp.sum(state.slip_phasor**2) > (MIN_EXCITATION * state.slip_mean) ** 2)
                   & (jnp.abs(state.slip_mean / slip_target - 1.0) < TRACKING_BAND))
    rate = jnp.where(informative,
                     ADAPTATION_GAIN * (elasticity_estimate(state) - target_elasticity), 0.0)
    low, high = RATIO_RANGE
    log_ratio = jnp.clip(state.log_ratio + dt * rate, jnp.log(low), jnp.log(high))
    # a release takes back a raise (never below the design target: a release at brake
    # application, before the curve scale has learnt the runway, is not the target's doing)
    log_ratio = jnp.where(releasing, jnp.maximum(state.log_ratio - dt * RELEASE_BACKOFF,
                                                 jnp.minimum(state.log_ratio, 0.0)), log_ratio)
    return SlipSearch(Pa_lowpass, mu_mean, slip_mean, mu_phasor, slip_phasor, log_ratio)
