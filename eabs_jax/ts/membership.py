"""Fuzzy sets and the 8 rule memberships alpha_p, below eq. (11).

Each premise i has two linear sets: ``F_i1 = (U_i - theta_i)/(U_i - L_i)`` (rule index bit 0,
vertex at ``L_i``) and ``F_i2 = (theta_i - L_i)/(U_i - L_i)`` (bit 1, vertex at ``U_i``).
Rule ``p = 4 b1 + 2 b2 + b3`` (theta_1 outer, theta_3 inner, the paper's F_pi list).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from eabs_jax.ts.premises import PremiseBox

#: (8, 3) bits of the rules: row p is (b1, b2, b3).
RULE_BITS = np.array([[(p >> 2) & 1, (p >> 1) & 1, p & 1] for p in range(8)], np.int32)


def fuzzy_sets(theta, box: PremiseBox):
    """(3, 2) grades ``[F_i1, F_i2]`` of each premise (theta assumed inside the box)."""
    upper_grade = (theta - box.lower) / (box.upper - box.lower)
    return jnp.stack([1.0 - upper_grade, upper_grade], axis=-1)


def membership_weights(theta, box: PremiseBox):
    """alpha_p(theta) = F_1(b1) F_2(b2) F_3(b3) for the 8 rules (below eq. (11)); sums to 1.

    The outer product of the three premises' grades, flattened in C order: rule
    ``p = 4 b1 + 2 b2 + b3`` is element ``(b1, b2, b3)`` (no gather, fuses into one loop).
    """
    g = fuzzy_sets(theta, box)                           # (3, 2)
    return (g[0][:, None, None] * g[1][None, :, None] * g[2][None, None, :]).reshape(8)


def vertex_premises(box: PremiseBox):
    """(8, 3) premise vertices: rule p sits at ``L_i`` for bit 0 and ``U_i`` for bit 1."""
    return jnp.where(RULE_BITS == 1, box.upper, box.lower)


def blend(alpha, stacked):
    """``sum_p alpha_p X_p`` over the leading (rule) axis of ``stacked``: the T-S blend of the
    vertex matrices or gains in eq. (11), (14), (22) and (27)."""
    return jnp.tensordot(alpha, stacked, axes=1)
