"""Observer and controller gains as one pytree (the contract between synthesis and simulation).

All gains are in SI units (synthesis scales states for the solver and unscales before it
builds a ``GainSet``).  Rule axis first, rule order as :mod:`eabs_jax.ts.membership`.

Dimensions with the defaults: n_x = 4, n_u = 1, n_y = 4, n_fs = 1, n_fa = 1, so the
descriptor state ``xbar = [x; f_s]`` has n_xb = 5.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class GainSet(NamedTuple):
    """Everything the closed loop needs from synthesis.

    ``rho`` is the f_a update's self-term of eq. (22): 1.0 as printed (``fa_update="paper"``),
    0.0 for pure integral action (``fa_update="integral"``); W2/V2 are designed for it.
    """

    S: jnp.ndarray   # (n_xb, n_y)  with S Tbar + Q Cbar = I
    Q: jnp.ndarray   # (n_xb, n_y)
    W1: jnp.ndarray  # (8, n_xb, n_y) Observer 1 gains (Theorem 1)
    W2: jnp.ndarray  # (8, n_xb, n_y) Observer 2 gains (Theorem 2, 3 or 4)
    V2: jnp.ndarray  # (8, n_fa, n_y) Observer 2 actuator-fault gains
    K: jnp.ndarray   # (8, n_u, n_x) controller gains (Theorem 3 step 1 or Theorem 4)
    rho: float       # f_a self-term (1 = paper, 0 = integral)


def descriptor_matrices(C, G):
    """``Tbar = [I 0]`` and ``Cbar = [C G]`` of section III-A."""
    C = np.asarray(C, float)
    G = np.asarray(G, float)
    n_x, n_fs = C.shape[1], G.shape[1]
    Tbar = np.hstack([np.eye(n_x), np.zeros((n_x, n_fs))])
    return Tbar, np.hstack([C, G])


def output_equivalence(C, G):
    """S, Q with ``S Tbar + Q Cbar = I`` from the left inverse of ``[Tbar; Cbar]``."""
    Tbar, Cbar = descriptor_matrices(C, G)
    left_inverse = np.linalg.pinv(np.vstack([Tbar, Cbar]))
    n_x = Tbar.shape[0]
    return left_inverse[:, :n_x], left_inverse[:, n_x:]
