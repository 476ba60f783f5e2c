"""The LMI scalars of the regularised Theorem 1 and Theorem 2 SDPs and of the Theorem 4 layer
(implicit differentiation) reach the simulation: derivatives of the SDP solution, of a gain functional
and of the study loss through ``lax.scan`` against central differences of re-solved SDPs;
infeasible scalars are reported, never accepted; the tuned gains artifact is re-certified
from the file."""
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from synthesis.differentiable import (LayerSpec, RegularisedObserverSDP, TunedObserver, certify,
                                      default_theta)
from synthesis.scaling import scaled_model
from theorem4_fixtures import layer_rules, tuned as theorem4_tuned
from tuning_fixtures import PARAMS, TP0, gains, loss_fn, value_and_grads


@lru_cache(maxsize=None)
def layer(theorem="theorem1"):
    """The layer of ``theorem`` and its (cold) solution at eps = 4.56, the default disk."""
    sdp = RegularisedObserverSDP(scaled_model(PARAMS, "paper"), LayerSpec(theorem=theorem))
    return sdp, sdp.solve(default_theta(4.56))


def _gradient_vs_central_differences(f, theta, h=1e-4):
    """(reverse-mode gradient, central differences) of ``f`` at ``theta`` (2,)."""
    theta = jnp.asarray(theta)
    g = np.asarray(jax.grad(f)(theta))
    fd = []
    for j in range(2):
        e = np.zeros(2); e[j] = h
        fd.append((float(f(theta + e)) - float(f(theta - e))) / (2 * h))
    return g, np.array(fd)


def _loss_gradient_vs_central_differences(sdp, sol, h=1e-3):
    """d(study loss)/d(log eps) with the layer's gains in the simulation: reverse mode
    through ``lax.scan`` and the implicit SDP derivative, and central differences that
    re-solve the SDP at eps (1 +- h); also the loss itself."""
    tuned = TunedObserver(sdp, gains(), ("eps",), sol.theta)
    assert tuned.check(tuned.initial()) is None
    th0 = jnp.asarray(tuned.initial())
    g0, pullback = jax.vjp(tuned.gains, th0)
    loss0, (_, d_gains) = value_and_grads()(TP0, g0)
    grad = float(pullback(d_gains)[0][0])
    loss = lambda th: float(loss_fn()(TP0, tuned.gains(th)))
    return grad, (loss(th0 + h) - loss(th0 - h)) / (2 * h), float(loss0)


def test_solution_is_certified():
    sdp, sol = layer()
    assert sol.status == "optimal"
    cert = certify(sdp, sol)
    assert cert.passed, cert.failures


def test_gain_functional_gradient_matches_central_differences():
    sdp, sol = layer()
    gains = sdp.gains_fn()
    C = jnp.asarray(np.random.default_rng(0).normal(size=sol.W.shape))
    f = lambda th: jnp.sum((gains(th)[0] / 1e3) ** 2) + jnp.sum(C * gains(th)[0]) / 1e3
    g, fd = _gradient_vs_central_differences(f, sol.theta)
    assert np.all(np.abs(g - fd) <= 1e-4 * np.abs(fd)), (g, fd)


def test_study_loss_gradient_in_log_eps_through_the_simulation_matches_central_differences():
    """Observer 1 from the layer: the ``paper`` scheme puts its output residual in J1."""
    grad, fd, loss0 = _loss_gradient_vs_central_differences(*layer())
    assert abs(grad - fd) <= 1e-4 * abs(fd), (grad, fd)
    assert abs(fd) > 1e-7 * loss0        # the loss does depend on eps


def test_infeasible_scalars_are_reported_not_accepted():
    sdp, sol = layer()
    tuned = TunedObserver(sdp, gains(), ("eps",), sol.theta)
    assert tuned.check(tuned.initial()) is None
    why = tuned.check(np.log([0.5 * sdp.floor]))      # below the feedthrough floor ||D||^2
    assert why is not None and "floor" in why


@pytest.mark.parametrize("theorem", ["theorem1", "theorem2"])
def test_tuned_gains_artifact_is_recertified_from_the_file(tmp_path, theorem):
    """The tuner's artifact path: the layer's gains written into the design's GainSet, saved,
    reloaded, and the tuned observer's LMIs re-checked on the gains read from the file."""
    from studies.tuning.driver import _write_gains
    from synthesis.design import design_gains

    sdp, sol = layer(theorem)
    design = design_gains(PARAMS, "paper", "theorem3" if theorem == "theorem1" else "theorem2",
                          polytope=None)
    tuned = TunedObserver(sdp, design.gains, ("eps", "radius"), sol.theta)
    log = []
    cert = _write_gains(tmp_path, PARAMS, design, tuned, tuned.initial(), log.append)
    assert cert["passed"] and cert[f"{theorem}_recertified_from_file"], cert
    assert theorem in log[0]
    from synthesis import load_gains
    written, _ = load_gains(tmp_path / "gains.npz", params=PARAMS, factorization="paper")
    assert np.allclose(written.W1 if theorem == "theorem1" else written.W2, sol.W)


def test_theorem2_layer_converges_and_its_gains_differentiate():
    """Observer 2 (W2, V2): a cold solve follows the central path (barrier weights mu 10^k)
    to Newton's optimum (without it Newton stopped 'inaccurate' after 200 damped steps), the
    solution passes the independent certificate, and d(gain functional)/d(log eps, log r)
    matches central differences of warm re-solves."""
    sdp, sol = layer("theorem2")
    assert sol.status == "optimal" and len(sol.info["stages"]) == 5, sol.info
    assert sol.info["min_margin"] > 0
    cert = certify(sdp, sol)
    assert cert.passed, cert.failures
    fn = sdp.gains_fn()
    rng = np.random.default_rng(1)
    C, D = (jnp.asarray(rng.normal(size=a.shape)) for a in (sol.W, sol.V))
    f = lambda th: jnp.sum(C * fn(th)[0]) / 1e3 + jnp.sum(D * fn(th)[1])
    g, fd = _gradient_vs_central_differences(f, sol.theta)
    assert np.all(np.abs(g - fd) <= 1e-3 * np.abs(fd)), (g, fd)


def test_theorem2_scalars_reach_the_study_loss_through_the_simulation():
    """Observer 2 from the Theorem 2 layer: its e_y is J2 of the ``paper`` scheme."""
    grad, fd, loss0 = _loss_gradient_vs_central_differences(*layer("theorem2"))
    assert abs(grad - fd) <= 1e-3 * abs(fd), (grad, fd)
    assert abs(fd) > 1e-7 * loss0


def test_theorem4_scalars_reach_the_study_loss_through_the_simulation():
    """d(study loss)/d(log gamma, log vartheta_1, log vartheta_2, log eps_4): reverse mode
    through ``lax.scan`` and the Theorem 4 layer's implicit derivative against central
    differences that re-solve (31)-(32) at each scalar x (1 +- h).  The two-vertex layer
    (:mod:`theorem4_fixtures`) designs rules 0 and n_rules - 1: its K, W2, V2 replace those
    rules of the Theorem 3 set, so the controller and Observer 2 (J2 of the ``paper``
    scheme) both carry the scalars into the loss."""
    _, _, tuned = theorem4_tuned()
    base = gains()
    rules = jnp.asarray(layer_rules(base.K.shape[0]))

    def embedded(th):
        g = tuned.gains(th)
        return base._replace(**{k: getattr(base, k).at[rules].set(getattr(g, k))
                                for k in ("K", "W2", "V2")})

    th0, h = jnp.asarray(tuned.initial()), 1e-3
    g0, pullback = jax.vjp(embedded, th0)
    loss0, (_, d_gains) = value_and_grads()(TP0, g0)
    grad = np.asarray(pullback(d_gains)[0])
    loss = lambda th: float(loss_fn()(TP0, embedded(th)))
    fd = np.array([(loss(th0 + h * e) - loss(th0 - h * e)) / (2 * h)
                   for e in np.eye(len(th0))])
    assert np.all(np.abs(grad - fd) <= 1e-3 * np.abs(fd)), (grad, fd)
    assert np.all(np.abs(fd[:3]) > 1e-7 * float(loss0)), fd   # gamma, vartheta_1, vartheta_2
