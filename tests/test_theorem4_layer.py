"""The differentiable Theorem 4 layer: the barrier-regularised one-step (31)-(32) solves to
Newton's optimum, its solution passes the independent certificate of (40)-(41), and the
implicit derivatives of the SI gains (K, W, V) with respect to log gamma, log vartheta_1,
log vartheta_2 and log eps_4 match central differences of re-solved SDPs.

Two vertices of the ``paper`` model (the extremes of the rule grid) keep the cold solve
short while the gains of different vertices stay coupled through the shared Pb, y_v, P2, P3.
"""
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eabs_jax.params import make_params
from synthesis.scaling import scaled_model
from synthesis.theorem4_layer import SCALARS4, Theorem4SDP, certify_layer, sub_model

#: The paper factorisation's one-step point (gamma, vartheta_1, vartheta_2, eps_4 scaled).
THETA = np.log([1.0, 100.0, 1.0, 1e6])
H = 1e-3


@lru_cache(maxsize=None)
def layer():
    M = scaled_model(make_params(), "paper")
    sdp = Theorem4SDP(sub_model(M, [0, M.n_rules - 1]))
    return sdp, sdp.solve(THETA)


def _gain_blocks(sdp, x):
    return [np.asarray(a) for a in sdp.si_gains(jnp.asarray(x))]


def _central_difference(sdp, sol, j, h):
    """Central difference of the SI gains in scalar ``j`` with step ``h`` (log space): each
    side re-solved to Newton's optimum from the first-order prediction ``x* +- h dx*/dtheta_j``
    (the minimiser is unique; the prediction only spares the cold cvxpy start)."""
    e = np.zeros(len(SCALARS4))
    e[j] = h
    sides = []
    for s in (1.0, -1.0):
        re = sdp.solve(sol.theta + s * e, x0=sol.x + s * h * sol.dx_dtheta[:, j])
        assert re.status == "optimal", (SCALARS4[j], s, re.newton_decrement)
        sides.append(_gain_blocks(sdp, re.x))
    return [(p - m) / (2 * h) for p, m in zip(*sides)]


def test_theorem4_layer_is_optimal_and_certified():
    """Cold solve along the central path (barrier weights mu 10^k, k = 4..0) to the
    rounding-level stop; every constraint strictly satisfied; (40)-(41) hold at the gains."""
    sdp, sol = layer()
    assert sol.status == "optimal" and len(sol.info["stages"]) == 5, sol.info
    assert sol.info["min_margin"] > 0
    margin, _, failures = certify_layer(sdp, sol)
    assert not failures and margin > 0, (margin, failures)


@pytest.mark.parametrize("j", range(len(SCALARS4)), ids=SCALARS4)
def test_theorem4_gain_derivatives_match_central_differences_of_re_solves(j):
    """d(K, W, V)/d(log scalar) from the implicit function theorem against central
    differences of re-solves at step h and, as a check that the difference is in its
    asymptotic range, against the Richardson extrapolation (4 D(h/2) - D(h)) / 3: relative
    error (Frobenius norm, each gain separately) below 1e-3."""
    sdp, sol = layer()
    J = jax.jacfwd(sdp.si_gains)(jnp.asarray(sol.x))
    implicit = [np.tensordot(np.asarray(Jb), sol.dx_dtheta[:, j], axes=1) for Jb in J]
    d_h = _central_difference(sdp, sol, j, H)
    d_h2 = _central_difference(sdp, sol, j, H / 2)
    for name, d, a, b in zip("KWV", implicit, d_h, d_h2):
        assert np.linalg.norm(d) > 0, name
        richardson = (4.0 * b - a) / 3.0
        for ref in (a, richardson):
            err = np.linalg.norm(d - ref) / np.linalg.norm(ref)
            assert err < 1e-3, (SCALARS4[j], name, err)
