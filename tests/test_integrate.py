"""Integrators: RK4 order, agreement with solve_ivp, freezing, input errors, gradients."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from eabs_jax.integrate import check_step, euler_step, rk4_step, sampled_data_step
from eabs_jax.open_loop import (interpolated_stopping_metrics, simulate_open_loop,
                                stopping_metrics)
from eabs_jax.params import make_params
from eabs_jax.plant import initial_state, plant_rhs

STATE_SCALE = np.array([72.0, 240.0, 1e4, 100.0])


def test_rk4_step_exact_on_cubic():
    rhs = lambda t, x: jnp.array([3.0 * t**2])  # x = t^3: RK4 integrates it exactly
    np.testing.assert_allclose(rk4_step(rhs, 1.0, jnp.array([1.0]), 0.5), [1.5**3], rtol=1e-15)
    np.testing.assert_allclose(euler_step(rhs, 1.0, jnp.array([1.0]), 0.5), [2.5], rtol=1e-15)


def _sampled_rhs(t, s):
    """Plant x' = -2 x + c + sin t driven by a computer state c' = x - c (held by the plant)."""
    x, c = s
    return (-2.0 * x + c + jnp.sin(t), x - c)


def test_sampled_data_step_is_euler_for_the_computer_and_rk4_for_the_held_plant():
    t, s, dt = 0.3, (jnp.array(1.5), jnp.array(-0.5)), 0.2
    x1, c1 = sampled_data_step(_sampled_rhs, t, s, dt)
    np.testing.assert_allclose(c1, -0.5 + dt * (1.5 + 0.5), rtol=1e-15)   # Euler at t_k
    held = lambda tt, x: _sampled_rhs(tt, (x, s[1]))[0]
    np.testing.assert_allclose(x1, rk4_step(held, t, s[0], dt), rtol=1e-15)
    x2, c2 = sampled_data_step(_sampled_rhs, t, s, dt, plant_substeps=2)
    np.testing.assert_allclose(x2, rk4_step(held, t + dt / 2, rk4_step(held, t, s[0], dt / 2),
                                            dt / 2), rtol=1e-15)
    np.testing.assert_allclose(c2, c1, rtol=1e-15)


def test_sampled_data_plant_is_fourth_order_with_the_computer_held():
    """Exact solution of x' = -2 x + c0 + sin t over one sample: the error falls as h^5."""
    t0, x0, c0, dt = 0.3, 1.5, -0.5, 0.4

    def exact(h):
        # x = A e^{-2 (t - t0)} + c0 / 2 + (2 sin t - cos t) / 5
        particular = lambda tt: c0 / 2 + (2 * np.sin(tt) - np.cos(tt)) / 5
        return (x0 - particular(t0)) * np.exp(-2 * h) + particular(t0 + h)

    errors = [abs(float(sampled_data_step(_sampled_rhs, t0, (jnp.array(x0), jnp.array(c0)),
                                          dt, plant_substeps=n)[0]) - exact(dt))
              for n in (1, 2, 4, 8)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.7), orders   # global order 4 over the sample (h = dt / n)


def test_rk4_order_on_smooth_braking_segment():
    """5 A for 0.5 s on dry (no lock-up, Pa > 0, w > 0: the rhs is smooth on the path)."""
    p = make_params()
    T, current = 0.5, 5.0
    ref = np.asarray(simulate_open_loop(p, current, 1e-5, 50000).x[-1])
    dts = np.array([4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4])
    errs = []
    for dt in dts:
        tr = simulate_open_loop(p, current, float(dt), int(round(T / dt)))
        assert bool(jnp.all(tr.x[:, 1] > 0)) and bool(jnp.all(tr.x[1:, 2] > 0))
        errs.append(np.max(np.abs(np.asarray(tr.x[-1]) - ref) / STATE_SCALE))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - 4.0) <= 0.5, (slope, errs)
    assert errs[-1] > 1e3 * 1e-16  # still above round-off: the slope is meaningful
    # Euler is first order on the same problem
    e_errs = [np.max(np.abs(np.asarray(simulate_open_loop(
        p, current, float(dt), int(round(T / dt)), method="euler").x[-1]) - ref) / STATE_SCALE)
        for dt in dts[2:]]
    assert abs(np.polyfit(np.log(dts[2:]), np.log(e_errs), 1)[0] - 1.0) < 0.5


def test_braking_run_agrees_with_solve_ivp():
    p = make_params()
    current, T, dt = 5.0, 4.0, 1e-3
    tr = simulate_open_loop(p, current, dt, int(round(T / dt)))
    assert bool(jnp.all(tr.x[:, 1] > 0))  # no lock-up at 5 A on dry
    f = jax.jit(lambda t, x: plant_rhs(t, x, current, p))
    sol = solve_ivp(lambda t, x: np.asarray(f(t, x)), (0.0, T), np.asarray(initial_state(p)),
                    method="DOP853", rtol=1e-9, atol=1e-9, dense_output=True)
    assert sol.success
    ref = sol.sol(np.asarray(tr.t)).T
    x = np.asarray(tr.x)
    for i in (0, 1):  # v and w
        rel = np.max(np.abs(x[:, i] - ref[:, i]) / np.abs(ref[:, i]))
        assert rel <= 1e-6, (i, rel)


def test_freeze_after_cutoff_and_metrics():
    p = make_params(v0=8.0, w0=8.0 / 0.3)
    dt = 1e-3
    tr = simulate_open_loop(p, 8.0, dt, 3000)
    active = np.asarray(tr.active)
    assert active[0] and not active[-1]
    k = int(active.sum())
    x = np.asarray(tr.x)
    assert x[k - 1, 0] <= p.v_L < (x[k - 2, 0] if k >= 2 else p.v0)
    assert np.all(x[k:] == x[k - 1])  # frozen
    t_stop, d_stop = (float(z) for z in stopping_metrics(tr, dt))
    assert t_stop == pytest.approx(k * dt)
    t_i, d_i = (float(z) for z in interpolated_stopping_metrics(tr, dt, p.v0, p.v_L))
    assert t_stop - dt <= t_i <= t_stop
    assert d_i == pytest.approx(d_stop, abs=10 * dt * p.v0)
    # not stopped -> NaN, never a silently truncated number
    short = simulate_open_loop(p, 8.0, dt, 100)
    assert all(np.isnan(float(z)) for z in stopping_metrics(short, dt))
    assert all(np.isnan(float(z)) for z in interpolated_stopping_metrics(short, dt, p.v0, p.v_L))


def test_grad_of_stopping_distance_matches_finite_differences():
    """d(stopping distance)/d(current) on a short stop (8 -> 5 m/s), float64."""
    p = make_params(v0=8.0, w0=8.0 / 0.3)
    dt, n = 5e-4, 4000

    def distance(current):
        tr = simulate_open_loop(p, current, dt, n)
        return interpolated_stopping_metrics(tr, dt, p.v0, p.v_L)[1]

    u0 = 8.0
    g = float(jax.grad(distance)(u0))
    eps = 1e-5  # smaller than the spacing of the O(dt) kinks of the interpolation
    fd = float((distance(u0 + eps) - distance(u0 - eps)) / (2 * eps))
    assert np.isfinite(g) and g < 0  # more current, shorter stop
    assert g == pytest.approx(fd, rel=1e-5)
    t_grad = jax.grad(lambda c: interpolated_stopping_metrics(
        simulate_open_loop(p, c, dt, n), dt, p.v0, p.v_L)[0])(u0)
    assert np.isfinite(float(t_grad)) and float(t_grad) < 0


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), float("inf")])
def test_bad_step_rejected(dt):
    p = make_params()
    with pytest.raises(ValueError, match="dt"):
        simulate_open_loop(p, 8.0, dt, 100)
    with pytest.raises(ValueError, match="dt"):
        check_step(dt, 10)


def test_other_bad_inputs_rejected():
    p = make_params()
    with pytest.raises(ValueError, match="n_steps"):
        simulate_open_loop(p, 8.0, 1e-3, 0)
    with pytest.raises(ValueError, match="method"):
        simulate_open_loop(p, 8.0, 1e-3, 10, method="rk45")
    with pytest.raises(ValueError, match="current"):
        simulate_open_loop(p, float("nan"), 1e-3, 10)
    # parameters edited after make_params are validated too (nothing silently clipped)
    with pytest.raises(ValueError, match="'m'"):
        simulate_open_loop(p._replace(m=-1.0), 8.0, 1e-3, 10)
    with pytest.raises(ValueError, match="v0"):
        simulate_open_loop(p._replace(v0=90.0), 8.0, 1e-3, 10)
    with pytest.raises(ValueError, match="'k_b'"):
        simulate_open_loop(p._replace(k_b=float("nan")), 8.0, 1e-3, 10)


def test_jit_and_vmap_of_simulation():
    p = make_params()
    currents = jnp.array([2.0, 5.0, 8.0])
    batched = jax.vmap(lambda c: simulate_open_loop(p, c, 1e-3, 200).x[-1])(currents)
    for i, c in enumerate(currents):
        np.testing.assert_allclose(batched[i], simulate_open_loop(p, float(c), 1e-3, 200).x[-1],
                                   rtol=1e-12)
