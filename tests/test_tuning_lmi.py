"""Issue 6: the LMI scalars of the regularised Theorem 1 SDP (implicit differentiation) reach
the simulation: derivatives of the SDP solution, of a gain functional and of the study loss
through ``lax.scan`` against central differences of re-solved SDPs; infeasible scalars are
reported, never accepted; the tuned gains artifact is re-certified from the file."""
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from synthesis.differentiable import (LayerSpec, RegularisedObserverSDP, TunedObserver, certify,
                                      default_theta)
from synthesis.scaling import scaled_model
from tuning_fixtures import PARAMS, TP0, gains, loss_fn, value_and_grads


@lru_cache(maxsize=None)
def layer():
    M = scaled_model(PARAMS, "paper")
    sdp = RegularisedObserverSDP(M, LayerSpec(theorem="theorem1"))
    return sdp, sdp.solve(default_theta(4.56))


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
    theta = jnp.asarray(sol.theta)
    g = np.asarray(jax.grad(f)(theta))
    h = 1e-4
    for j in range(2):
        e = np.zeros(2); e[j] = h
        fd = (float(f(theta + e)) - float(f(theta - e))) / (2 * h)
        assert abs(g[j] - fd) <= 1e-4 * abs(fd), (j, g[j], fd)


def test_study_loss_gradient_in_log_eps_through_the_simulation_matches_central_differences():
    """d(loss of a batch simulated with Observer 1 from the layer)/d(log eps): reverse mode
    through ``lax.scan`` and the implicit SDP derivative vs central differences that re-solve
    the SDP at eps (1 +- h).  The ``paper`` scheme puts Observer 1's output residual in J1."""
    sdp, sol = layer()
    tuned = TunedObserver(sdp, gains(), ("eps",), sol.theta)
    th0 = jnp.asarray(tuned.initial())
    g0, pullback = jax.vjp(tuned.gains, th0)
    loss0, (_, d_gains) = value_and_grads()(TP0, g0)
    grad = float(pullback(d_gains)[0][0])
    loss = lambda th: float(loss_fn()(TP0, tuned.gains(th)))
    h = 1e-3
    fd = (loss(th0 + h) - loss(th0 - h)) / (2 * h)
    assert abs(grad - fd) <= 1e-4 * abs(fd), (grad, fd)
    assert abs(fd) > 1e-7 * float(loss0)        # the loss does depend on eps


def test_infeasible_scalars_are_reported_not_accepted():
    sdp, sol = layer()
    tuned = TunedObserver(sdp, gains(), ("eps",), sol.theta)
    assert tuned.check(tuned.initial()) is None
    why = tuned.check(np.log([0.5 * sdp.floor]))      # below the feedthrough floor ||D||^2
    assert why is not None and "floor" in why


def test_tuned_gains_artifact_is_recertified_from_the_file(tmp_path):
    from synthesis.design import DesignResult
    from studies.tuning.driver import _certify_artifact
    from synthesis import save_gains

    sdp, sol = layer()
    base = gains()
    tuned = TunedObserver(sdp, base, ("eps", "radius"), sol.theta)
    obs = tuned.observer_result(tuned.initial())
    design = DesignResult(base._replace(W1=jnp.asarray(obs.W)), "paper", "theorem3", "paper",
                          {"theorem1": obs})
    save_gains(tmp_path / "gains.npz", design, PARAMS)
    cert = _certify_artifact(tmp_path / "gains.npz", PARAMS, design)
    assert cert["passed"] and cert["theorem1_recertified_from_file"], cert
    assert np.allclose(obs.W, sol.W)
