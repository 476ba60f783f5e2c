"""Nonlinear plant (eq. (1)-(10)): physics sanity, wheel lock, clamp force, jit/vmap."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from eabs_jax.open_loop import simulate_open_loop
from eabs_jax.params import make_params
from eabs_jax.plant import (aero_drag, aero_lift, clamp_force, gear_loads, initial_state,
                            plant_rhs, residual_thrust, saturate_current, wheel_acceleration,
                            wheel_slip)
from eabs_jax.tyre import RUNWAY_PRESETS, magic_formula


def _weight(p, v):
    return p.m * p.g - 0.5 * p.rho * p.C_z * p.S_w * v**2


def _free_rolling_accel(p, v):
    """Hand formula at lambda = 0: thrust - drag - nose-wheel friction, eq. (1)-(2)."""
    weight = _weight(p, v)
    thrust = p.T_i + p.k_v * v
    main = (weight * p.l2 + thrust * p.l_T) / (p.l1 + p.l2)
    nose = weight - main
    return (thrust - 0.5 * p.rho * p.C_x * p.S_w * v**2 - p.mu_n * nose) / p.m


def test_gear_loads_balance():
    p = make_params()
    for v in (0.0, 30.0, 72.0):
        main, nose = gear_loads(v, 0.5, p)
        weight = _weight(p, v)
        assert float(main + nose) == pytest.approx(weight, rel=1e-14)
        thrust = p.T_i + p.k_v * v
        assert float(nose * p.l2 - main * p.l1) == pytest.approx(-thrust * p.l_T, abs=1e-8)
        mu = 0.7
        main, nose = gear_loads(v, mu, p, load_transfer=True)
        assert float(main + nose) == pytest.approx(weight, rel=1e-14)
        moment = -thrust * p.l_T + (mu * main + p.mu_n * nose) * p.l_h
        assert float(nose * p.l2 - main * p.l1) == pytest.approx(float(moment), abs=1e-7)
    # static share with no lift/thrust
    main, _ = gear_loads(0.0, 0.0, p._replace(T_i=0.0, k_v=0.0))
    assert float(main) / (p.m * p.g) == pytest.approx(p.l2 / (p.l1 + p.l2), rel=1e-14)


def test_free_rolling_initial_deceleration_is_drag_thrust_and_nose():
    p = make_params()
    x0 = initial_state(p)
    assert float(wheel_slip(x0[0], x0[1], p.R)) == 0.0
    dx = plant_rhs(0.0, x0, 0.0, p)
    assert float(dx[0]) == pytest.approx(_free_rolling_accel(p, p.v0), rel=1e-12)
    assert float(dx[0]) < 0  # drag (~9.9 kN at 72 m/s) dominates the residual thrust
    assert float(dx[1]) == pytest.approx(-p.B_w * p.w0 / p.J_w, rel=1e-12)
    assert float(dx[2]) == 0.0 and float(dx[3]) == 0.0


def test_free_rolling_run():
    """u = 0 for 2 s: lambda stays ~0, no clamp force, v follows the hand formula.

    Over a run the rolling wheel's bearing damping B_w w and inertia J_w are carried by a
    tiny tyre friction (lambda ~ 1e-3), so the hand formula adds the quasi-static wheel terms:
    ``(m + n1 J_w / R^2) dv/dt = T_r - F_x - mu_n n2 N2 - n1 B_w v / R^2``.
    """
    p = make_params()
    dt, n = 1e-3, 2000
    tr = simulate_open_loop(p, 0.0, dt, n)
    x = np.asarray(tr.x)
    slip = 1.0 - x[:, 1] * p.R / x[:, 0]
    assert np.max(np.abs(slip)) < 5e-3
    assert np.all(x[:, 2] == 0.0) and np.all(x[:, 3] == 0.0)

    def hand(v):
        force = _free_rolling_accel(p, v) * p.m - p.n1 * p.B_w * v / p.R**2
        return force / (p.m + p.n1 * p.J_w / p.R**2)

    v = x[:, 0]
    k = np.arange(200, n - 1)  # after the ~20 ms transient in which the slip builds up
    accel = (v[k + 1] - v[k - 1]) / (2 * dt)
    np.testing.assert_allclose(accel, hand(v[k]), rtol=1e-3)
    # and without the wheel terms the speed loss would differ by ~10%: the check has teeth
    loss_sim = p.v0 - x[-1, 0]
    loss_drag_only = -_free_rolling_accel(p, p.v0) * n * dt
    assert abs(loss_sim - loss_drag_only) / loss_sim < 0.15


def test_locked_wheel_on_ice_deceleration():
    """15 A on ice locks the wheel (lambda = 1); then dv/dt = -(mu(1) n1 N1 + F_x + ...)/m.

    Main-gear part of the deceleration vs ``D_ice * (g - F_L/m) * l2/(l1+l2)``: tolerance 5 %,
    because the sliding friction is mu_ice(1) = 0.962 D (the curve is past its peak, -3.8 %) and
    the thrust moment T_r l_T shifts N1 by +0.1 %.  The full formula (with mu(1), drag, nose
    friction and thrust) is checked to 1e-6 (finite differences of the RK4 trace).
    """
    p = make_params("ice")
    dt = 1e-3
    tr = simulate_open_loop(p, 15.0, dt, 1000)
    x = np.asarray(tr.x)
    locked = np.nonzero(x[:, 1] == 0.0)[0]
    assert locked.size > 500
    first = locked[0]
    assert np.all(x[first:, 1] == 0.0)  # stays locked while brake torque > tyre torque
    v = x[:, 0]
    k = np.arange(first + 5, len(v) - 1)
    accel = (v[k + 1] - v[k - 1]) / (2 * dt)
    vk = v[k]
    weight = _weight(p, vk)
    thrust = p.T_i + p.k_v * vk
    main = (weight * p.l2 + thrust * p.l_T) / (p.l1 + p.l2)
    mu1 = float(magic_formula(1.0, RUNWAY_PRESETS["ice"]))
    other = (thrust - 0.5 * p.rho * p.C_x * p.S_w * vk**2 - p.mu_n * (weight - main)) / p.m
    full = other - mu1 * main / p.m
    np.testing.assert_allclose(accel, full, rtol=1e-6)
    main_part = other - accel
    spec_formula = p.runway.D * weight / p.m * p.l2 / (p.l1 + p.l2)
    np.testing.assert_allclose(main_part, spec_formula, rtol=0.05)
    assert np.all(main_part < spec_formula)  # sliding friction is below the peak D


def test_wheel_never_negative_and_locks_under_hard_braking():
    p = make_params("dry")
    tr = simulate_open_loop(p, 30.0, 1e-3, 3000)
    w = np.asarray(tr.x[:, 1])
    assert np.all(w >= 0.0)
    assert np.any(w == 0.0)  # 30 A locks the wheel even on dry


def test_wheel_acceleration_stick_logic():
    p = make_params()
    # locked, brake holds: no spin-up, no reverse
    assert float(wheel_acceleration(100.0, 200.0, 0.0, p)) == 0.0
    # locked, tyre torque exceeds brake: spins up
    assert float(wheel_acceleration(300.0, 200.0, 0.0, p)) == pytest.approx(100.0 / p.J_w)
    # rolling: the full equation, may decelerate
    assert float(wheel_acceleration(100.0, 200.0, 10.0, p)) == pytest.approx(
        (100.0 - 200.0 - p.B_w * 10.0) / p.J_w)
    # torque disturbance counts as drive torque when locked
    assert float(wheel_acceleration(100.0, 200.0, 0.0, p, 150.0)) == pytest.approx(50.0 / p.J_w)
    # through the plant: locked wheel with a large clamp force stays at dw = 0
    x = jnp.array([50.0, 0.0, 2e4, 0.0])
    assert float(plant_rhs(0.0, x, 0.0, p)[1]) == 0.0
    x = jnp.array([50.0, 0.0, 100.0, 0.0])
    assert float(plant_rhs(0.0, x, 0.0, p)[1]) > 0.0
    # a (never produced) negative w is treated as locked, not as reverse rotation
    xneg = jnp.array([50.0, -3.0, 2e4, 0.0])
    assert float(plant_rhs(0.0, xneg, 0.0, p)[1]) == 0.0


def test_negative_pa_gives_zero_clamp_force():
    p = make_params()
    assert float(clamp_force(-500.0)) == 0.0 and float(clamp_force(500.0)) == 500.0
    x_gap = jnp.array([60.0, 195.0, -500.0, 3.0])
    x_touch = x_gap.at[2].set(0.0)
    np.testing.assert_array_equal(plant_rhs(0.0, x_gap, 4.0, p), plant_rhs(0.0, x_touch, 4.0, p))
    # with contact, the force brakes the wheel and loads the motor
    x_push = x_gap.at[2].set(500.0)
    d = plant_rhs(0.0, x_push, 4.0, p) - plant_rhs(0.0, x_touch, 4.0, p)
    assert float(d[1]) == pytest.approx(-p.k_b * 500.0 / p.J_w)
    assert float(d[3]) == pytest.approx(-p.L0 / (2 * np.pi) * 500.0 / p.J_m)


def test_plant_rows_by_hand():
    p = make_params("wet")
    v, w, Pa, wm, u = 40.0, 120.0, 3000.0, 5.0, 7.0
    x = jnp.array([v, w, Pa, wm])
    dx = plant_rhs(0.0, x, u, p, torque_disturbance=10.0)
    lam = 1 - w * p.R / v
    mu = float(magic_formula(lam, RUNWAY_PRESETS["wet"]))
    main, nose = (float(z) for z in gear_loads(v, mu, p))
    thrust = float(residual_thrust(v, p))
    assert float(dx[0]) == pytest.approx(
        (thrust - float(aero_drag(v, p)) - p.mu_n * nose - mu * main) / p.m, rel=1e-13)
    assert float(dx[1]) == pytest.approx(
        (mu * main / p.n1 * p.R - p.k_b * Pa - p.B_w * w + 10.0) / p.J_w, rel=1e-13)
    gain = p.L0 / (2 * np.pi)
    assert float(dx[2]) == pytest.approx(p.c_b * gain * wm, rel=1e-14)
    assert float(dx[3]) == pytest.approx((p.K_T * u - gain * Pa - p.B_v * wm) / p.J_m, rel=1e-13)
    assert float(aero_lift(v, p)) == pytest.approx(0.5 * p.rho * p.C_z * p.S_w * v**2)
    # a runway patch of 0.7 x the friction: both tyre-force rows with 0.7 mu, the rest unchanged
    patch = plant_rhs(0.0, x, u, p, torque_disturbance=10.0, friction_scale=0.7)
    assert float(patch[0]) == pytest.approx(
        (thrust - float(aero_drag(v, p)) - p.mu_n * nose - 0.7 * mu * main) / p.m, rel=1e-13)
    assert float(patch[1]) == pytest.approx(
        (0.7 * mu * main / p.n1 * p.R - p.k_b * Pa - p.B_w * w + 10.0) / p.J_w, rel=1e-13)
    np.testing.assert_array_equal(patch[2:], dx[2:])


def test_saturate_current():
    p = make_params()
    np.testing.assert_array_equal(saturate_current(jnp.array([-50.0, 3.0, 50.0]), p),
                                  [-30.0, 3.0, 30.0])


@pytest.mark.parametrize("load_transfer", [False, True])
def test_jit_equals_eager(load_transfer):
    p = make_params("snow")
    rng = np.random.default_rng(1)
    xs = np.column_stack([rng.uniform(5, 75, 20), rng.uniform(0, 250, 20),
                          rng.uniform(-1e3, 3e4, 20), rng.uniform(-100, 100, 20)])
    jitted = jax.jit(plant_rhs, static_argnames="load_transfer")
    for xk in xs:
        eager = plant_rhs(0.0, jnp.asarray(xk), 5.0, p, 0.0, load_transfer)
        fast = jitted(0.0, jnp.asarray(xk), 5.0, p, 0.0, load_transfer=load_transfer)
        np.testing.assert_allclose(fast, eager, rtol=1e-13, atol=1e-12)


def test_vmap_over_masses():
    p = make_params()
    masses = jnp.array([4000.0, 5000.0, 6500.0])
    x = jnp.array([60.0, 190.0, 5e3, 1.0])
    batched = jax.vmap(lambda m: plant_rhs(0.0, x, 5.0, p._replace(m=m)))(masses)
    for i, m in enumerate(masses):
        np.testing.assert_allclose(batched[i], plant_rhs(0.0, x, 5.0, p._replace(m=float(m))),
                                   rtol=1e-13)
    runs = jax.vmap(lambda m: simulate_open_loop(p._replace(m=m), 8.0, 1e-3, 300).x[-1])(masses)
    for i, m in enumerate(masses):
        single = simulate_open_loop(make_params(m=float(m)), 8.0, 1e-3, 300).x[-1]
        np.testing.assert_allclose(runs[i], single, rtol=1e-12)
    assert len({float(r) for r in runs[:, 0]}) == 3  # the masses really differ in the batch
