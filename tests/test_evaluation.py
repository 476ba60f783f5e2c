"""Windowed residual evaluation (17): ring buffer against a direct sum, exponential window."""
import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.evaluation import (alarms, isolate, residual_energy, window_capacity, window_init,
                                 window_update)
from eabs_jax.closed_loop import default_evaluation


def _run(energies, dt, window, kind):
    state = window_init(window_capacity(window, dt))

    def body(s, ke):
        k, e = ke
        s, J = window_update(s, e, k, dt, window, kind)
        return s, J

    _, J = jax.lax.scan(body, state, (jnp.arange(len(energies)), energies))
    return np.asarray(J)


def test_ring_window_equals_direct_integral():
    rng = np.random.default_rng(0)
    energies = jnp.asarray(rng.uniform(0, 2, size=(400, 2)))
    dt, window = 0.01, 0.5                     # 50 samples per window
    J = _run(energies, dt, window, "ring")
    e = np.asarray(energies)
    direct = np.array([np.sqrt(e[max(0, k - 49):k + 1].sum(axis=0) * dt) for k in range(400)])
    np.testing.assert_allclose(J, direct, rtol=1e-12)


def test_ring_window_interpolates_and_is_differentiable_in_window():
    energies = jnp.ones((300, 2))
    dt = 0.01
    J = _run(energies, dt, 0.505, "ring")        # 50.5 samples: the oldest counts half
    np.testing.assert_allclose(J[-1], np.sqrt(50.5 * dt), rtol=1e-12)
    f = lambda w: _run(energies, dt, w, "ring")[-1, 0]
    g = jax.grad(lambda w: jnp.asarray(_run_j(energies, dt, w)))(0.505)
    fd = (f(0.505 + 1e-6) - f(0.505 - 1e-6)) / 2e-6
    assert abs(g - fd) < 1e-5 * abs(fd)


def _run_j(energies, dt, window):
    state = window_init(window_capacity(0.6, dt))
    def body(s, ke):
        k, e = ke
        return window_update(s, e, k, dt, window, "ring")
    _, J = jax.lax.scan(body, state, (jnp.arange(energies.shape[0]), energies))
    return J[-1, 0]


def test_exponential_window_matches_constant_level():
    energies = jnp.ones((5000, 2))
    J = _run(energies, 1e-3, 0.5, "exponential")
    np.testing.assert_allclose(J[-1], np.sqrt(0.5), rtol=1e-3)   # steady state = window length


def test_residual_schemes_and_isolation_logic():
    fs_hat, fa_hat = jnp.array([2.0]), jnp.array([3.0])
    e1, e2 = jnp.array([1.0, 0, 0, 0]), jnp.array([0, 2.0, 0, 0])
    np.testing.assert_allclose(residual_energy("estimate", fs_hat, fa_hat, e1, e2), [4.0, 9.0])
    np.testing.assert_allclose(residual_energy("paper", fs_hat, fa_hat, e1, e2), [1.0, 4.0])
    ev = default_evaluation(0.5, (1.0, 2.0), start=1.0)
    np.testing.assert_array_equal(alarms(jnp.array([1.0, 1.9]), ev, 1.5), [True, False])
    np.testing.assert_array_equal(alarms(jnp.array([5.0, 5.0]), ev, 0.5), [False, False])
    assert isolate(True, False) == "sensor" and isolate(False, False) == "none"
