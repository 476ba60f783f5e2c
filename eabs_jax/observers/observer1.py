"""Observer 1, eq. (14)-(15): estimates x and f_s, treats f_a as a disturbance (Theorem 1).

``dz = sum_q alpha_q (N_q z + M_q u + L_q y)``, ``x_check = z + Q y`` with
``N_q = S Abar_q - W_q Cbar``, ``M_q = S B``, ``L_q = W_q + N_q Q``.  Substituting,
``N_q z + L_q y = S Abar_q x_check + W_q (y - Cbar x_check)``, which is what is evaluated
(the blend of ``A_q`` taken in closed form since ``A(theta)`` is multi-affine).
"""
from __future__ import annotations

from eabs_jax.observers.descriptor import (descriptor_drift, initial_descriptor_estimate,
                                           output_residual)
from eabs_jax.ts.membership import blend


def observer1_rhs(z, u, y, A_theta, alpha, gains, B, C, G, known=0.0):
    """dz/dt of Observer 1, eq. (14), at its own premises' weights ``alpha`` and
    ``A_theta = A(theta_hat)``: ``S (A x_check + B u) + W(alpha) (y - Cbar x_check)``, plus
    a ``known`` input of the model (:func:`eabs_jax.observers.descriptor.lift_off_drift`;
    0 in the paper)."""
    xcheck = z + gains.Q @ y
    e_y = output_residual(y, xcheck, C, G)
    return (descriptor_drift(A_theta, B, u, xcheck, gains.S) + blend(alpha, gains.W1) @ e_y
            + known)


def observer1_init(y0, gains, n_fs: int = 1):
    """z(0) with ``x_check(0) = [y(0); 0]``."""
    return initial_descriptor_estimate(y0, gains.Q, n_fs)
