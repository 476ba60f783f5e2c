"""Descriptor-form pieces shared by both observers (section III-A, eq. (13)-(14)).

Descriptor state ``x_bar = [x; f_s]``, ``Cbar = [C G]``, ``Abar = [A 0]``; the observers run
on ``z`` with ``x_check = z + Q y`` and ``S Tbar + Q Cbar = I`` (docs/method.md section 3).
"""
from __future__ import annotations

import jax.numpy as jnp

from eabs_jax.plant import clamp_force
from eabs_jax.ts.matrices import state_matrix_times


def descriptor_output(xcheck, C, G):
    """``y_check = Cbar x_check`` with ``Cbar = [C G]``, eq. (14)."""
    n_x = C.shape[1]
    return C @ xcheck[:n_x] + G @ xcheck[n_x:]


def output_residual(y, xcheck, C, G):
    """Residual generator ``e_y = y - Cbar x_check`` (below eq. (14))."""
    return y - descriptor_output(xcheck, C, G)


def descriptor_drift(A_theta, B, u, xcheck, S):
    """``S (Abar x_check + B u) = S A(theta) x + (S B) u``: the model part of dz/dt in (14)
    and (22); ``A(theta) x`` over its structural non-zeros."""
    n_x = A_theta.shape[0]
    return S @ state_matrix_times(A_theta, xcheck[:n_x]) + (S @ B[:, 0]) * u


def lift_off_drift(A_theta, y_clamp, S):
    """``S A(theta)[:, 2] (max(P_a, 0) - P_a)`` at the measured clamp force ``y_clamp``.

    The plant's pad presses on the disc, never pulls (:func:`eabs_jax.plant.clamp_force`): its
    wheel and motor rows of eq. (8)-(9) see the contact force ``max(P_a, 0)``, while the linear
    model of eq. (11) puts ``A(theta)[:, 2] P_a`` on them also when the stack has retracted
    past the contact point (``P_a < 0``).  Added to dz/dt of (14) and (22), this known input
    (the measured lifted part, zero while the pad presses) makes the observers' model the
    plant's; their error dynamics are unchanged up to the clamp-force sensor's noise near
    contact, so the certificates of Theorems 1-4 still hold for them.
    """
    lifted = clamp_force(y_clamp) - y_clamp
    return S @ (A_theta[:, 2] * lifted)


def initial_descriptor_estimate(y0, Q, n_fs: int):
    """``z(0)`` such that ``x_check(0) = [y(0); 0]`` (state from the first measurement, no
    fault)."""
    xcheck0 = jnp.concatenate([y0, jnp.zeros(n_fs)])
    return xcheck0 - Q @ y0
