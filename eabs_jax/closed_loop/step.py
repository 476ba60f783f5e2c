"""One closed-loop step, composed from the equation modules (no equation of its own).

Per step ``k`` (``t = k dt``): draw noise and disturbance, measure (11), form both observers'
estimates ``x_check = z + Q y`` (14), the controller's premises and memberships from
Observer 2's estimate (or the raw measurement without FTC), the reference
(:mod:`eabs_jax.control.reference`) and the current (27)-(28), Remark 5, held over the step;
then one joint RK4 step of plant (1)-(10), Observer 1 (14), Observer 2 (22), the reference
filter and the friction estimate; then the residual window (17).  With
``config.friction = "estimated"`` the friction premise and the reference's friction come from
the friction estimate, and with ``config.guard`` the anti-lock guard releases the brake while
the controller's slip estimate exceeds ``lambda* + guard_margin``; with ``config.slip_search``
lambda* comes from the peak-slip search (:mod:`eabs_jax.estimation.slip_search`).  Pure
jax.numpy; static options only.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from eabs_jax.closed_loop.config import LoopConfig, LoopLevels, Scenario
from eabs_jax.control import (ReferenceFilter, clamp_force_target, control_law,
                              reference_filter_rhs, reference_state, target_slip)
from eabs_jax.estimation import (FrictionEstimate, MomentumEstimate, SlipSearch, brake_friction,
                                 friction_estimate_rhs, friction_value, momentum_rhs,
                                 curve_elasticity, curve_is_flat, momentum_wheel_speed,
                                 scale_learning_rate,
                                 searched_slip, slip_search_update, where_level)
from eabs_jax.evaluation import Evaluation, WindowState, residual_energy, window_update
from eabs_jax.faults import fault_signal, latch
from eabs_jax.gains import GainSet
from eabs_jax.integrate import rk4_step, sampled_data_step
from eabs_jax.observers import lift_off_drift, observer1_rhs, observer2_rhs, output_residual
from eabs_jax.params import Params
from eabs_jax.plant import plant_rhs, project_state, wheel_slip
from eabs_jax.ts import (TSModel, estimated_premises, measurement, membership_weights, premises,
                         state_matrix, state_matrix_times)
from eabs_jax.ts.premises import inside_box, saturate_premises
from eabs_jax.tyre import friction_coefficient


#: Error (rad/s) of the momentum wheel speed that the momentum guard allows for.
MOMENTUM_SLIP_TOLERANCE = 10.0
#: Time (s) over which lambda* moves to its degraded value after a sensor alarm.
FALLBACK_RAMP = 1.0
#: Bandwidth (rad/s) of the filtered derivative of the measured wheel speed that the
#: deceleration guard reads (``guard_deceleration``).
DECELERATION_BANDWIDTH = 50.0
#: Time (s) over which the dither of the peak-slip search fades out before the evaluation start.
SEARCH_TAPER = 0.25
#: Ground speeds (m/s) between which the degraded target moves from ``fallback_target_scale``
#: (above) to ``fallback_low_speed_scale`` (below) x lambda*.
FALLBACK_SCHEDULE_SPEEDS = (10.0, 20.0)
#: Clamp force (N) by which the measured force must exceed ``(1 + fallback_force_margin)`` x
#: the reference before the degraded mode's force release acts (25 sigma_P: never noise).
FORCE_GUARD_FLOOR = 500.0


class LoopState(NamedTuple):
    """Carry of the closed-loop scan."""

    x: jnp.ndarray        # (4,) plant state [v, w, Pa, wm]
    z1: jnp.ndarray       # (5,) Observer 1 state
    z2: jnp.ndarray       # (5,) Observer 2 state
    fa_hat: jnp.ndarray   # (1,) actuator-fault estimate
    ref: ReferenceFilter  # clamp-force reference filter
    latched: jnp.ndarray  # () sensor value held by a stuck fault
    window: WindowState   # residual windows J1, J2
    friction: FrictionEstimate  # on-line friction estimate (held at its start value unless
                                # config.friction = "estimated")
    J: jnp.ndarray        # (2,) residual evaluation [J1, J2] of the previous step
    momentum: MomentumEstimate  # wheel speed from the aircraft's momentum (held unless
                                # config.friction = "estimated")
    guard_hold: jnp.ndarray  # () time (s) the anti-lock guard keeps the brake released
    fallback: jnp.ndarray  # () 0 until J1 alarms, then rising at 1 / FALLBACK_RAMP per s
                           # to 1: the wheel-speed sensor is set aside (sensor_fallback)
    wheel_lowpass: jnp.ndarray  # () measured wheel speed low-passed at
                                # DECELERATION_BANDWIDTH (rad/s): the guard's wheel deceleration
                                # (held unless config.guard_deceleration or slip_search)
    momentum_lowpass: jnp.ndarray  # () momentum wheel speed low-passed at
                                   # DECELERATION_BANDWIDTH (rad/s), the guard's wheel
                                   # deceleration in the degraded mode (held unless
                                   # config.guard_deceleration and sensor_fallback)
    search: SlipSearch  # peak-slip search (held unless config.slip_search)


class StepSignals(NamedTuple):
    """What one step exposes to metrics and traces (values at the step start)."""

    t: jnp.ndarray        # () time (s)
    x: jnp.ndarray        # (4,) true state
    y: jnp.ndarray        # (4,) measurement
    xcheck1: jnp.ndarray  # (5,) Observer 1 [x; f_s] estimate
    xcheck2: jnp.ndarray  # (5,) Observer 2 [x; f_s] estimate
    fa_hat: jnp.ndarray   # (1,) actuator-fault estimate (A)
    fs: jnp.ndarray       # () true sensor fault (rad/s)
    fa: jnp.ndarray       # () true actuator fault (A)
    u: jnp.ndarray        # () commanded (saturated) current (A)
    x_r: jnp.ndarray      # (4,) reference
    J: jnp.ndarray        # (2,) [J1, J2]
    alpha_plant: jnp.ndarray  # (8,) memberships at the true premises
    alpha_obs1: jnp.ndarray   # (8,) Observer 1's memberships
    alpha_ctrl: jnp.ndarray   # (8,) Observer 2 / controller memberships
    premises_inside: jnp.ndarray  # () unsaturated estimated premises inside the box
    active: jnp.ndarray   # () still braking (v > v_L)
    mu_hat: jnp.ndarray   # () friction estimate (-), 0 unless config.friction = "estimated"
    guard: jnp.ndarray    # () anti-lock guard releasing the brake this step
    mu_true: jnp.ndarray  # () friction the true runway returns at the true slip (-)
    mu_peak: jnp.ndarray  # () peak friction of the true runway curve (-)
    w_momentum: jnp.ndarray  # () wheel speed from the aircraft's momentum (rad/s)
    friction_scale: jnp.ndarray  # () learnt scale of the reported curve (-), 1 unless
                                 # config.friction = "estimated"


class Loop(NamedTuple):
    """Everything fixed during a run (closed over by the scan body)."""

    params: Params
    gains: GainSet
    model: TSModel
    scenario: Scenario
    evaluation: Evaluation
    config: LoopConfig      # structure (its numeric levels None: see ``levels``)
    levels: LoopLevels      # () each, the config's numeric levels (traced or constant)
    dt: jnp.ndarray         # () step (s)
    peak_slip: jnp.ndarray  # () peak slip of the reported curve
    peak_friction: jnp.ndarray  # () peak friction of the true runway curve


def friction_scale_at(scenario: Scenario, t):
    """Multiplier of the true runway's friction at time ``t`` (:class:`Scenario`)."""
    return jnp.where(t >= scenario.friction_step_time, scenario.friction_step_scale, 1.0)


def premise_terms(xcheck, loop: Loop, scale):
    """``(A(theta_hat), alpha(theta_hat))`` at the premises estimated from ``xcheck`` (unmatched
    premises, section III): the friction premise from the reported curve at the estimated
    slip, with ``config.friction = "estimated"`` that curve scaled by the estimated ``scale``
    (``mu_m`` and ``kappa`` both scale with it)."""
    p, box, fact = loop.params, loop.model.box, loop.config.factorization
    if loop.config.friction != "estimated":
        theta = estimated_premises(xcheck, p, box, fact)
    else:
        v_hat = jnp.clip(xcheck[0], box.lower[0], box.upper[0])
        theta = premises(v_hat, xcheck[1], p, p.nominal, fact)
        theta = saturate_premises(theta.at[2].multiply(scale), box)
    return state_matrix(theta, p, fact), membership_weights(theta, box)


def filtered_deceleration(lowpass, wheel_speed, dt):
    """``(omega_c (lowpass - w), lowpass one step on)``: the deceleration of a wheel-speed
    reading ``w`` as the derivative of its low-pass at ``omega_c = DECELERATION_BANDWIDTH``,
    ``dlowpass/dt = omega_c (w - lowpass)``, updated once per step (forward Euler), as the
    flight computer would."""
    deceleration = DECELERATION_BANDWIDTH * (lowpass - wheel_speed)
    return deceleration, lowpass - dt * deceleration


def guard_releases(slip_controller, slip_momentum, v_f, slip_star, margin, guard_slip: str,
                   p: Params):
    """Anti-lock guard condition: the slip read by ``guard_slip`` exceeds the target by more
    than ``margin`` (``LoopConfig.guard_margin``).

    ``controller``: the controller's slip estimate above ``lambda* + guard_margin``.
    ``momentum``: the momentum slip (:mod:`eabs_jax.estimation.momentum`, no wheel-speed
    sensor) above ``lambda* + guard_margin + R w_tol / v``; the last term is the momentum wheel
    speed's error ``w_tol`` (:data:`MOMENTUM_SLIP_TOLERANCE`) in slip units, which grows as the
    aircraft slows.  ``both``: either.
    """
    controller = slip_controller > slip_star + margin
    momentum = slip_momentum > (slip_star + margin
                                + p.R * MOMENTUM_SLIP_TOLERANCE / jnp.maximum(v_f, p.v_L))
    if guard_slip == "controller":
        return controller
    if guard_slip == "momentum":
        return momentum
    return controller | momentum


def degraded_target_scale(v_hat, lv: LoopLevels):
    """The degraded mode's lambda* / lambda*: ``fallback_target_scale``, or with
    ``fallback_low_speed_scale`` set, that scale above ``FALLBACK_SCHEDULE_SPEEDS[1]`` falling
    linearly in the estimated ground speed ``v_hat`` to ``fallback_low_speed_scale`` at
    ``FALLBACK_SCHEDULE_SPEEDS[0]`` and below."""
    return where_level(lv.fallback_low_speed_scale > 0.0,
                       low_speed_schedule(v_hat, lv.fallback_target_scale,
                                          lv.fallback_low_speed_scale),
                       lv.fallback_target_scale)


def low_speed_schedule(v_hat, value, low_speed_value):
    """``value`` above ``FALLBACK_SCHEDULE_SPEEDS[1]``, falling linearly in the estimated
    ground speed ``v_hat`` to ``low_speed_value`` at ``FALLBACK_SCHEDULE_SPEEDS[0]`` and
    below."""
    low, high = FALLBACK_SCHEDULE_SPEEDS
    weight = jnp.clip((v_hat - low) / (high - low), 0.0, 1.0)
    return low_speed_value + weight * (value - low_speed_value)


def suspect_fraction(v_hat, lv: LoopLevels):
    """The fraction of J1's threshold above which the sensor is suspect (before its alarm):
    ``sensor_suspect``, or with ``sensor_suspect_low_speed`` set, that x
    :func:`low_speed_schedule` from 1 to ``sensor_suspect_low_speed``."""
    return where_level(lv.sensor_suspect_low_speed > 0.0,
                       lv.sensor_suspect * low_speed_schedule(v_hat, 1.0,
                                                              lv.sensor_suspect_low_speed),
                       lv.sensor_suspect)


def force_overshoot(y_clamp, Pa_r, margin):
    """Degraded-mode force release: the measured clamp force ``y_P`` above the clamp-force
    reference, ``y_P > (1 + margin) Pa_r + FORCE_GUARD_FLOOR``."""
    return y_clamp > (1.0 + margin) * Pa_r + FORCE_GUARD_FLOOR


def loop_step(state: LoopState, k, key, loop: Loop, integrate: Callable = rk4_step):
    """Advance one step ``k``; returns (new state, StepSignals at the step start).

    ``integrate(rhs, t, s, dt) -> s_next`` is the one-step integrator of the joint pytree
    state ``s = (x, z1, z2, fa_hat, ref, friction, momentum)`` of the continuous loop (RK4; the
    benchmark swaps in diffrax's); ``config.controller = "digital"`` uses
    :func:`eabs_jax.integrate.sampled_data_step` instead (plant RK4, the rest discrete).
    """
    p, gains, model, sc, cfg, lv, dt = (loop.params, loop.gains, loop.model, loop.scenario,
                                        loop.config, loop.levels, loop.dt)
    t = k * dt
    with jax.enable_x64(True):   # the same noise in float32 runs (rounded), see LoopConfig
        draw = jax.random.normal(jax.random.fold_in(key, k), (5,), jnp.float64)
    draw = draw.astype(state.x.dtype)
    tau = p.sigma_tau * sc.disturbance_scale * draw[0]
    noise = sc.noise_scale * (model.D[:, 1:] @ draw[1:])

    x = state.x
    latched = latch(sc.sensor, t, x[1], state.latched)
    fs = fault_signal(sc.sensor, t, true_value=x[1], latched=latched)
    y = measurement(x, fs, noise, model)
    xcheck1 = state.z1 + gains.Q @ y
    xcheck2 = state.z2 + gains.Q @ y
    v_f = jnp.clip(state.friction.v_f, model.box.lower[0], model.box.upper[0])
    w_momentum = momentum_wheel_speed(state.momentum, state.friction.v_f, p)
    slip_momentum = wheel_slip(v_f, w_momentum, p.R)
    x_hat = xcheck2[:4] if cfg.ftc else y
    if cfg.ftc and cfg.ftc_sensor == "momentum":
        x_hat = x_hat.at[1].set(y[1] - state.momentum.fs)
    if cfg.ftc and cfg.sensor_fallback:
        # after a sensor alarm the controller reads the momentum wheel speed alone
        x_hat = x_hat.at[1].set(jnp.where(state.fallback > 0.0, w_momentum, x_hat[1]))
    if cfg.ftc and cfg.friction == "estimated":
        # the fault-corrected wheel speed stays within what the momentum supports (0: off)
        bound = lv.wheel_speed_bound
        x_hat = x_hat.at[1].set(where_level(
            bound > 0.0, jnp.clip(x_hat[1], w_momentum - bound, w_momentum + bound), x_hat[1]))
    fa_comp = state.fa_hat if cfg.ftc else jnp.zeros_like(state.fa_hat)
    estimating = cfg.friction == "estimated"
    brake = (brake_friction(y[2], state.friction.v_f, p) if cfg.brake_feedforward
             else jnp.zeros(()))
    mu_hat, scale = friction_value(state.friction, brake), state.friction.scale
    A_c, alpha_c = premise_terms(x_hat, loop, scale)
    alpha_o1 = premise_terms(xcheck1, loop, scale)[1]
    v_hat = jnp.clip(x_hat[0], model.box.lower[0], model.box.upper[0])
    dv_hat = state_matrix_times(A_c, x_hat)[0]
    slip_hat = wheel_slip(v_hat, x_hat[1], p.R)
    slip_star = target_slip(cfg.reference, sc.target, v_hat, p, loop.peak_slip)
    slip_star = lv.target_scale * slip_star
    slip_searched, slip_design = slip_star, slip_star
    if cfg.slip_search:
        # the search runs in the brake-application phase, before the evaluation start (the
        # wheel-speed sensor taken as healthy, as the momentum estimate does); its dither
        # fades out over SEARCH_TAPER seconds so that the residuals never see it
        dither = lv.slip_search_dither * jnp.clip((loop.evaluation.start - t) / SEARCH_TAPER,
                                                   0.0, 1.0)
        slip_searched = searched_slip(state.search, slip_star, t, 0.0)
        slip_star = searched_slip(state.search, slip_star, t, dither)
    if cfg.slip_search and cfg.ftc and cfg.sensor_fallback:
        # degraded mode: without the wheel-speed sensor a search that raised lambda* above the
        # design target gives that up (over the same ramp)
        slip_star = slip_star - state.fallback * jnp.maximum(slip_star - slip_design, 0.0)
    if cfg.ftc and cfg.sensor_fallback:
        # degraded mode: without the wheel-speed sensor, a target further below the peak (and
        # with fallback_low_speed_scale further still as the aircraft slows; 1: the same)
        degraded = degraded_target_scale(v_hat, lv)
        slip_star = (1.0 - (1.0 - degraded) * state.fallback) * slip_star
    triggered = (guard_releases(slip_hat, slip_momentum, v_f, slip_star, lv.guard_margin,
                                cfg.guard_slip, p) if cfg.guard else jnp.zeros((), bool))
    wheel_lowpass = state.wheel_lowpass    # held unless the deceleration guard or the search
    momentum_lowpass = state.momentum_lowpass  # held unless the deceleration guard and fallback
    # a bias or a slow drift of the sensor leaves the measured deceleration unchanged, a wheel
    # running into lock does not
    wheel_deceleration, wheel_lowpass_next = filtered_deceleration(state.wheel_lowpass, y[1], dt)
    decelerating = lv.guard_deceleration > 0.0       # the deceleration release is on
    if cfg.guard:
        triggered = triggered | (decelerating & (wheel_deceleration > lv.guard_deceleration))
        if cfg.ftc and cfg.sensor_fallback:
            # once the sensor is set aside (a stuck sensor hides the wheel), the release also
            # reads the momentum wheel speed's deceleration; its low-pass follows w_tilde until
            # then, so the switch reads as no deceleration
            momentum_deceleration, momentum_next = filtered_deceleration(
                state.momentum_lowpass, w_momentum, dt)
            momentum_lowpass = where_level(decelerating, momentum_next, state.momentum_lowpass)
            # ... and so it does while J1 is above sensor_suspect x its threshold (0: off): a
            # stuck sensor that hides a wheel running into lock before the alarm
            suspect = (state.fallback > 0.0) | ((lv.sensor_suspect > 0.0)
                                                & (t >= loop.evaluation.start) & (
                state.J[0] > suspect_fraction(v_hat, lv) * loop.evaluation.thresholds[0]))
            triggered = triggered | (decelerating & suspect
                                     & (momentum_deceleration > lv.guard_deceleration))
            # degraded mode: with the wheel-speed sensor set aside, a clamp force above the
            # reference is released before the wheel it would lock can be seen (0: off)
            triggered = triggered | ((lv.fallback_force_margin > 0.0) & (state.fallback > 0.0)
                                     & force_overshoot(y[2], state.ref.Pa_r,
                                                       lv.fallback_force_margin))
    if cfg.slip_search:
        wheel_lowpass = wheel_lowpass_next
    elif cfg.guard:
        wheel_lowpass = where_level(decelerating, wheel_lowpass_next, state.wheel_lowpass)
    guard = triggered | (state.guard_hold > 0.0)
    guard_hold = jnp.where(triggered, lv.guard_hold, jnp.maximum(state.guard_hold - dt, 0.0))
    Pa_star = clamp_force_target(v_hat, dv_hat, slip_star, p, scale if estimating else None)
    if cfg.guard and cfg.guard_release == "reference":
        release_force = where_level(lv.guard_release_force > 0.0,
                                    jnp.minimum(Pa_star, lv.guard_release_force), 0.0)
        Pa_star = jnp.where(guard, release_force, Pa_star)
    x_r, dwm_r = reference_state(v_hat, slip_star, state.ref, Pa_star, sc.reference_bandwidth, p)
    if cfg.guard and cfg.guard_release == "reference":
        # release: track the release clamp force (zero by default) and zero motor speed now,
        # re-apply through the filter
        x_r = jnp.where(guard, x_r.at[2].set(release_force).at[3].set(0.0), x_r)
        dwm_r = jnp.where(guard, 0.0, dwm_r)
    u = control_law(x_hat, x_r, dwm_r, fa_comp, alpha_c, gains.K, A_c, model.B, model.H, p)
    if cfg.guard and cfg.guard_release == "reverse":
        u = jnp.where(guard, -p.i_max, u)
    fa = fault_signal(sc.actuator, t, command=u)

    # the curve scale learns from the measured slip while the wheel-speed sensor is trusted
    # (scale_slip "measured": always, "touchdown": before the evaluation start), from
    # Observer 2's fault-corrected slip otherwise
    ev = loop.evaluation
    touchdown = t < ev.start
    trusted = (touchdown if cfg.scale_slip == "touchdown"
               else jnp.asarray(cfg.scale_slip == "measured"))
    informative = True
    if estimating:
        # while the current saturates, the brake and not the controller sets the slip, which
        # may then lie on the steep part of the curve: the scale learns there only where the
        # reported curve is flat (learn_elasticity 0: everywhere)
        lo, hi = model.box.lower[0], model.box.upper[0]
        informative = (lv.learn_elasticity <= 0.0) | (jnp.abs(u) < p.i_max) | curve_is_flat(
            wheel_slip(jnp.clip(y[0], lo, hi), y[1], p.R), p.nominal, lv.learn_elasticity)
    rate = scale_learning_rate(t, state.J[0], ev.thresholds[0], ev.start, lv.scale_rate,
                               lv.scale_tracking, lv.learn_gate, informative)

    def rhs(tt, s):
        xs, z1, z2, fa_hat, ref, fr, mom = s
        fs_t = fault_signal(sc.sensor, tt, true_value=xs[1], latched=latched)
        fa_t = fault_signal(sc.actuator, tt, command=u)
        ys = measurement(xs, fs_t, noise, model)
        xc2 = z2 + gains.Q @ ys
        A1, a1 = premise_terms(z1 + gains.Q @ ys, loop, fr.scale)
        A2, a2 = premise_terms(xc2, loop, fr.scale)
        # the pad's contact in the observers' model (A's clamp-force column is the same at
        # every premise, so one term serves both)
        known = lift_off_drift(A2, ys[2], gains.S) if cfg.observer_contact else 0.0
        dz1 = observer1_rhs(z1, u, ys, A1, a1, gains, model.B, model.C, model.G, known)
        dz2, dfa = observer2_rhs(z2, fa_hat, u, ys, A2, a2, gains, model.B, model.C, model.G,
                                 model.H, known)
        dx = plant_rhs(tt, xs, u + jnp.sum(model.H[0] * fa_t), p, tau, cfg.load_transfer,
                       friction_scale_at(sc, tt))
        lo, hi = model.box.lower[0], model.box.upper[0]
        if cfg.scale_slip == "momentum":
            slip_source = wheel_slip(jnp.clip(fr.v_f, lo, hi),
                                     momentum_wheel_speed(mom, fr.v_f, p), p.R)
        else:
            slip_source = jnp.where(trusted, wheel_slip(jnp.clip(ys[0], lo, hi), ys[1], p.R),
                                    wheel_slip(jnp.clip(xc2[0], lo, hi), xc2[1], p.R))
        if estimating:
            brake_t = (brake_friction(ys[2], fr.v_f, p) if cfg.brake_feedforward
                       else jnp.zeros(()))
            dfr = friction_estimate_rhs(fr, ys[0], slip_source, p, lv.friction_bandwidth, rate,
                                        brake=brake_t, scale_friction=cfg.scale_friction,
                                        scale_bandwidth=lv.scale_bandwidth)
            dmom = momentum_rhs(mom, fr.v_f, ys[1], ys[2], touchdown, p)
        else:
            dfr, dmom = jax.tree_util.tree_map(jnp.zeros_like, (fr, mom))
        return (dx, dz1, dz2, dfa, reference_filter_rhs(ref, Pa_star, sc.reference_bandwidth),
                dfr, dmom)

    s0 = (x, state.z1, state.z2, state.fa_hat, state.ref, state.friction, state.momentum)
    if cfg.controller == "digital":
        x1, z1, z2, fa_hat, ref, fr, mom = sampled_data_step(rhs, t, s0, dt, cfg.plant_substeps)
    else:
        x1, z1, z2, fa_hat, ref, fr, mom = integrate(rhs, t, s0, dt)
    active = x[0] > p.v_L
    stepped = (project_state(x1), z1, z2, fa_hat, ref, fr, mom)
    x1, z1, z2, fa_hat, ref, fr, mom = jax.tree_util.tree_map(
        lambda new, old: jnp.where(active, new, old), stepped, s0)

    energy = residual_energy(cfg.scheme, xcheck2[4:], state.fa_hat,
                             output_residual(y, xcheck1, model.C, model.G),
                             output_residual(y, xcheck2, model.C, model.G), state.momentum.fs)
    window, J = window_update(state.window, energy, k, dt, loop.evaluation.window, cfg.window,
                              active=active)

    runway_scale = friction_scale_at(sc, t)
    true_theta = premises(x[0], x[1], p, p.nominal, cfg.factorization)
    raw_theta = premises(jnp.clip(xcheck2[0], 1e-3, None), xcheck2[1], p, p.nominal,
                         cfg.factorization)
    signals = StepSignals(
        t=t, x=x, y=y, xcheck1=xcheck1, xcheck2=xcheck2, fa_hat=state.fa_hat, fs=fs, fa=fa, u=u,
        x_r=x_r, J=J,
        alpha_plant=membership_weights(jnp.clip(true_theta, model.box.lower, model.box.upper),
                                       model.box),
        alpha_obs1=alpha_o1, alpha_ctrl=alpha_c,
        premises_inside=inside_box(raw_theta, model.box, rtol=1e-9), active=active,
        mu_hat=mu_hat, guard=guard,
        mu_true=runway_scale * friction_coefficient(wheel_slip(x[0], jnp.maximum(x[1], 0.0), p.R),
                                                    p.runway),
        mu_peak=runway_scale * loop.peak_friction, w_momentum=w_momentum,
        friction_scale=state.friction.scale)
    search = state.search
    if cfg.slip_search:
        # adapts while the brake is held before the evaluation start; a release of the guard
        # takes back a raise of lambda*, also later
        search = slip_search_update(state.search, t, state.wheel_lowpass, -wheel_deceleration,
                                    y[2], state.friction.v_f, slip_searched,
                                    curve_elasticity(slip_design, p.nominal),
                                    (~guard) & touchdown & active, triggered & active,
                                    dt, DECELERATION_BANDWIDTH, p)
    alarmed = (state.fallback > 0.0) | ((t >= ev.start) & (J[0] > ev.thresholds[0]))
    fallback = jnp.where(alarmed, jnp.minimum(state.fallback + dt / FALLBACK_RAMP, 1.0), 0.0)
    return (LoopState(x1, z1, z2, fa_hat, ref, latched, window, fr, J, mom, guard_hold,
                      fallback, wheel_lowpass, momentum_lowpass, search), signals)
