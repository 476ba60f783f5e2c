"""Descriptor-form pieces shared by both observers (section III-A)."""
from __future__ import annotations

import jax.numpy as jnp


def descriptor_output(xcheck, C, G):
    """``y_check = Cbar x_check`` with ``Cbar = [C G]``, eq. (14)."""
    n_x = C.shape[1]
    return C @ xcheck[:n_x] + G @ xcheck[n_x:]


def output_residual(y, xcheck, C, G):
    """Residual generator ``e_y = y - Cbar x_check`` (below eq. (14))."""
    return y - descriptor_output(xcheck, C, G)


def descriptor_drift(A_theta, B, u, xcheck, S):
    """``S (Abar x_check + B u)`` with ``Abar = [A 0]``: the model part of dz/dt."""
    n_x = A_theta.shape[0]
    return S @ (A_theta @ xcheck[:n_x] + B[:, 0] * u)


def initial_descriptor_estimate(y0, Q, n_fs: int):
    """``z(0)`` such that ``x_check(0) = [y(0); 0]`` (state from the first measurement, no fault)."""
    xcheck0 = jnp.concatenate([y0, jnp.zeros(n_fs)])
    return xcheck0 - Q @ y0
