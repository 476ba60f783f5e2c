"""Issue 6: derivative of the regularised Theorem 2 SDP solution in the LMI scalars (implicit
differentiation) against central differences of the re-solved SDP; certificate of the result."""
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.params import make_params
from synthesis.differentiable import LayerSpec, RegularisedObserverSDP, certify, default_theta
from synthesis.scaling import scaled_model


@lru_cache(maxsize=None)
def layer():
    M = scaled_model(make_params(), "paper")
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
