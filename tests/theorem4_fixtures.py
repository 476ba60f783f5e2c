"""Shared, cached Theorem 4 layer for tests/test_theorem4_layer.py and tests/test_tuning_lmi.py:
two vertices of the ``paper`` model (the extremes of the rule grid, rules 0 and n_rules - 1)
keep the cold solve short while the gains of different vertices stay coupled through the
shared Pb, y_v, P2, P3."""
from functools import lru_cache

import numpy as np

from eabs_jax.gains import GainSet
from eabs_jax.params import make_params
from synthesis.scaling import scaled_model
from synthesis.theorem4_layer import PAPER_POINT, SCALARS4, Theorem4SDP, TunedTheorem4, sub_model

THETA = np.log(PAPER_POINT)


def layer_rules(n_rules: int) -> list:
    """The rules of the full model that the two-vertex layer designs."""
    return [0, n_rules - 1]


@lru_cache(maxsize=None)
def layer():
    """``(sdp, solution)``: the two-vertex layer and its cold solve at the paper point."""
    M = scaled_model(make_params(), "paper")
    sdp = Theorem4SDP(sub_model(M, layer_rules(M.n_rules)))
    return sdp, sdp.solve(THETA)


def tuned():
    """``(sdp, solution, TunedTheorem4)`` over a zero base GainSet of the layer's shapes (only
    K, W2 and V2 come from the layer)."""
    sdp, sol = layer()
    n_q, n_u, n_x = sol.K.shape
    n_xb, n_y = sol.W.shape[1:]
    z = np.zeros
    base = GainSet(z((n_xb, n_y)), z((n_xb, n_y)), z((n_q, n_xb, n_y)), z((n_q, n_xb, n_y)),
                   z((n_q,) + sol.V.shape[1:]), z((n_q, n_u, n_x)), sdp.spec.rho)
    return sdp, sol, TunedTheorem4(sdp, base, SCALARS4, sol.theta)
