"""Observer 2, eq. (22): estimates x, f_s and f_a together (Theorems 2-4).

``dz = sum_q alpha_q (N_q z + M_q u + Hbar_q fa_hat + L_q y)``, ``Hbar_q = M_q H = S B H``,
``d fa_hat = sum_q alpha_q V_q (y - Cbar x_check) + rho fa_hat``.  As printed ``rho = 1``
(``fa_update="paper"``); ``rho = 0`` is pure integral action (``fa_update="integral"``).
The gains carry ``rho`` since V_q is designed for it.
"""
from __future__ import annotations

import jax.numpy as jnp

from eabs_jax.observers.descriptor import (descriptor_drift, initial_descriptor_estimate,
                                           output_residual)
from eabs_jax.ts.membership import blend


def observer2_rhs(z, fa_hat, u, y, A_theta, alpha, gains, B, C, G, H, known=0.0):
    """(dz/dt, d fa_hat/dt) of Observer 2, eq. (22), at its premises' weights ``alpha``; a
    ``known`` input of the model (:func:`eabs_jax.observers.descriptor.lift_off_drift`; 0 in
    the paper) is added to dz/dt.

    ``W_q`` and ``V_q`` act on the same residual, so they are blended in one pass over the
    stacked ``[W_q; V_q]``.
    """
    xcheck = z + gains.Q @ y
    e_y = output_residual(y, xcheck, C, G)
    n_xb = gains.W2.shape[1]
    correction = blend(alpha, jnp.concatenate([gains.W2, gains.V2], axis=1)) @ e_y
    dz = (descriptor_drift(A_theta, B, u + jnp.sum(H[0] * fa_hat), xcheck, gains.S)
          + correction[:n_xb] + known)
    dfa = correction[n_xb:] + gains.rho * fa_hat
    return dz, dfa


def observer2_init(y0, gains, n_fs: int = 1):
    """z(0) with ``x_check(0) = [y(0); 0]``; fa_hat(0) = 0 is set by the caller."""
    return initial_descriptor_estimate(y0, gains.Q, n_fs)
