"""Observer 2, eq. (22): estimates x, f_s and f_a together (Theorems 2-4).

``dz = sum_q alpha_q (N_q z + M_q u + Hbar_q fa_hat + L_q y)``, ``Hbar_q = M_q H = S B H``,
``d fa_hat = sum_q alpha_q V_q (y - Cbar x_check) + rho fa_hat``.  As printed ``rho = 1``
(``fa_update="paper"``); ``rho = 0`` is pure integral action (``fa_update="integral"``).
The gains carry ``rho`` since V_q is designed for it.
"""
from __future__ import annotations

from eabs_jax.observers.descriptor import (descriptor_drift, initial_descriptor_estimate,
                                           output_residual)
from eabs_jax.ts.membership import blend


def observer2_rhs(z, fa_hat, u, y, A_theta, alpha, gains, B, C, G, H):
    """(dz/dt, d fa_hat/dt) of Observer 2 at blended weights ``alpha``."""
    xcheck = z + gains.Q @ y
    e_y = output_residual(y, xcheck, C, G)
    dz = descriptor_drift(A_theta, B, u + (H @ fa_hat)[0], xcheck, gains.S) + blend(
        alpha, gains.W2) @ e_y
    dfa = blend(alpha, gains.V2) @ e_y + gains.rho * fa_hat
    return dz, dfa


def observer2_init(y0, gains, n_fs: int = 1):
    """z(0) with ``x_check(0) = [y(0); 0]``; fa_hat(0) = 0 is set by the caller."""
    return initial_descriptor_estimate(y0, gains.Q, n_fs)
