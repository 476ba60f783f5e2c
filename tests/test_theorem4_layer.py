"""The differentiable Theorem 4 layer: the barrier-regularised one-step (31)-(32) solves to
Newton's optimum, its solution passes the independent certificate of (40)-(41), the
implicit derivatives of the SI gains (K, W, V) with respect to log gamma, log vartheta_1,
log vartheta_2 and log eps_4 match central differences of re-solved SDPs, and the layer as
the tuner's scalar synthesis puts its gains in a GainSet, differentiably, and reports an
infeasible point instead of accepting it.

The layer is :func:`theorem4_fixtures.layer` (two vertices of the ``paper`` model).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from synthesis.theorem4_layer import (PAPER_POINT, SCALARS4, TunedTheorem4, certify_gains,
                                      certify_layer)
from theorem4_fixtures import layer, tuned as _tuned

H = 1e-3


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


def test_tuned_theorem4_gains_and_their_gradient_through_the_layer():
    """``gains`` puts the layer's K, W, V into K, W2, V2 of the GainSet; the gradient of a gain
    functional through the layer's custom VJP matches central differences of the layer's own
    re-solves (warm-started at the prediction from the last solution)."""
    sdp, sol, tuned = _tuned()
    th0 = tuned.initial()
    assert tuned.check(th0) is None
    g = tuned.gains(jnp.asarray(th0))
    for name, ref in (("K", sol.K), ("W2", sol.W), ("V2", sol.V)):
        np.testing.assert_allclose(np.asarray(getattr(g, name)), ref, rtol=1e-12, atol=0)
    assert not np.any(np.asarray(g.W1))                 # Observer 1 stays the base one
    rng = np.random.default_rng(4)
    C = {k: jnp.asarray(rng.normal(size=getattr(g, k).shape)) for k in ("K", "W2", "V2")}
    f = lambda th: sum(jnp.sum(C[k] * getattr(tuned.gains(th), k)) for k in C)
    grad = np.asarray(jax.grad(f)(jnp.asarray(th0)))
    fd = []
    for j in range(len(SCALARS4)):
        e = np.zeros(len(SCALARS4))
        e[j] = H
        fd.append((float(f(jnp.asarray(th0 + e))) - float(f(jnp.asarray(th0 - e)))) / (2 * H))
    fd = np.array(fd)
    assert np.all(np.abs(grad - fd) <= 1e-3 * np.abs(fd)), (grad, fd)
    assert sdp.last.status == "optimal"


def test_tuned_theorem4_rejects_infeasible_scalars_and_unknown_names():
    """eps_4 below the feedthrough bound of (31)-(32): no strictly feasible point, a reason
    string for the tuner (never an accepted step); a name outside the four scalars: refused."""
    sdp, sol, tuned = _tuned()
    why = tuned.check(np.log([1.0, 100.0, 1.0, 1e-6]))
    assert why is not None and "no strictly feasible point" in why, why
    with pytest.raises(ValueError, match="radius"):
        TunedTheorem4(sdp, tuned.base, ("gamma", "radius"))


def test_gains_alone_are_recertified_and_broken_gains_are_not():
    """The artifact check: (40)-(41) re-solved for the Lyapunov matrices at the layer's SI
    gains K, W, V (as read from a file) certify them; the observer gains with their sign
    flipped do not."""
    sdp, sol = layer()
    gamma, th1, th2, _ = PAPER_POINT
    margin, failures = certify_gains(sdp, sol.K, sol.W, sol.V, gamma, th1, th2)
    assert not failures and margin > 0, (margin, failures)
    margin, failures = certify_gains(sdp, sol.K, -sol.W, -sol.V, gamma, th1, th2)
    assert failures, margin
