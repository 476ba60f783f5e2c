"""The runway-robust closed loop (``LoopConfig(**eabs_jax.closed_loop.ROBUST_LOOP)``) written
by hand in plain numpy, vectorised over the batch: the robust counterpart of
:mod:`studies.bench.numpy_loop` (whose model pieces, fault signals and metric accumulators it
reuses by subclassing :class:`~studies.bench.numpy_loop.NumpyClosedLoop`), the benchmark's
numpy peer of the default loop and an independent oracle the tests pin
:func:`eabs_jax.closed_loop.step.loop_step` against (``tests/test_bench.py``).

Same algorithm, step by step (docs/method.md sections 3, 3a and 4; the modules named):

* measurement (11) with the stuck-sensor latch (``eabs_jax.faults.latch``), both observers'
  estimates ``x_check = z + Q y`` (14);
* the momentum wheel speed ``w_tilde = xi - c v_f`` and its low-passed sensor residual
  (``eabs_jax.estimation.momentum``) as the controller's sensor correction
  (``ftc_sensor="momentum"``), replaced by ``w_tilde`` itself once J1 has alarmed (sensor
  fallback, ``LoopState.fallback`` ramping over ``FALLBACK_RAMP``);
* the controller's premises from the reported curve scaled by the learnt curve scale
  (``premise_terms`` of ``eabs_jax.closed_loop.step``);
* lambda* from the peak-slip search with its dither before the evaluation start
  (``eabs_jax.estimation.slip_search``: ``searched_slip``, ``slip_search_update``), the
  degraded target after a sensor alarm (``degraded_target_scale``, falling with the ground
  speed);
* the anti-lock guard: controller and momentum slip (``guard_releases``), the measured wheel
  deceleration, and the momentum wheel deceleration while the sensor is set aside or suspect
  (``suspect_fraction``); release through the references (``guard_release="reference"``);
* the clamp-force target of the wheel equation (2) at ``c MF_nominal(lambda*)``, its reference
  filter and the control law (27)-(28), Remark 5 (``eabs_jax.control``), held over the step;
* the curve scale's learning rate (``scale_learning_rate``) with the elasticity gate
  (``curve_is_flat``, here from the magic formula's analytic derivative);
* one classical RK4 step of the joint state: plant (1)-(10), Observer 1 (14) and Observer 2
  (22) with the pad's contact as a known input (``lift_off_drift``), the reference filter,
  the friction estimate with its brake-torque feed-forward and the ground-speed-only estimate
  the scale learns from (``friction_estimate_rhs``, ``scale_friction="ground_speed"``), and
  the momentum estimate (``momentum_rhs``);
* ``w >= 0`` projection, freezing at ``v <= v_L``, the ring window of the momentum residual
  scheme (``residual_energy("momentum", ...)``, ``window_update``), and every metric of
  :class:`eabs_jax.closed_loop.metrics.RunMetrics` (the paper peer's, plus the friction,
  guard and estimator-health ones).

Supported: exactly ``LoopConfig(**ROBUST_LOOP)`` (continuous controller, float64, ring window,
paper factorisation, slip reference); any other option value raises ``ValueError`` naming the
option, except the options that do not change the values (``window_capacity``,
``record_every``, ``checkpoint``, ``checkpoint_segment``, ``unroll``).  Every fault kind and
the scenario's runway friction step.  Every run in the batch shares parameters, gains and
scenario and differs in its noise draws.  Python-level branches are on static choices only.
"""
from __future__ import annotations

import math
from collections import namedtuple
from contextlib import contextmanager
from typing import Callable

import numpy as np

from eabs_jax.closed_loop.config import ROBUST_LOOP, LoopConfig
from eabs_jax.closed_loop.metrics import ESTIMATE_BOUND, SLIP_FROM, STATUS_ESTIMATOR
from eabs_jax.closed_loop.step import (DECELERATION_BANDWIDTH, FALLBACK_RAMP,
                                       FALLBACK_SCHEDULE_SPEEDS, MOMENTUM_SLIP_TOLERANCE,
                                       SEARCH_TAPER)
from eabs_jax.estimation import slip_search as ss
from eabs_jax.estimation.friction import DAMPING
from eabs_jax.estimation.momentum import RESIDUAL_BANDWIDTH, TRUST_GAIN
from studies.bench.numpy_loop import (NumpyClosedLoop, NumpyResult, _acc_init, _accumulate,
                                      _finalize, _mf, _span, ring_window, rk4_projected)

#: Options that change only how eabs_jax runs the loop, not its values.
FREE_OPTIONS = ("window_capacity", "record_every", "checkpoint", "checkpoint_segment", "unroll")
#: The one loop this peer implements.
ROBUST_CONFIG = LoopConfig(**ROBUST_LOOP)


#: The robust loop's final states beyond the paper peer's (FrictionEstimate, MomentumEstimate and
#: SlipSearch as columns in their field order): friction (B, 7) [v_f, mu_hat, mu_ref, dmu_ref,
#: scale, v_g, mu_g], momentum (B, 2) [xi, fs], search (B, 8) [Pa_lowpass, mu_mean, slip_mean,
#: mu_phasor (2), slip_phasor (2), log_ratio], J (B, 2), and the (B,) fallback, guard_hold,
#: wheel_lowpass, momentum_lowpass and latched of ``LoopState``.
ROBUST_STATES = ("friction", "momentum", "search", "J", "fallback", "guard_hold",
                 "wheel_lowpass", "momentum_lowpass", "latched")
#: :class:`~studies.bench.numpy_loop.NumpyResult`'s fields (x, z1, z2, fa_hat, ref, running),
#: the robust states, and the metrics (name -> (B,) array, the names of RunMetrics).
NumpyRobustResult = namedtuple("NumpyRobustResult",
                               NumpyResult._fields[:-1] + ROBUST_STATES + ("metrics",))


def _mf_slope(slip, B, C, D, E):
    """d mu / d lambda of the magic formula (4), the chain rule in the order of its terms."""
    bs = B * slip
    phi = bs - E * (bs - np.arctan(bs))
    dphi = B - E * (B - B / (1.0 + bs**2))
    return D * np.cos(C * np.arctan(phi)) * C * dphi / (1.0 + phi**2)


def _elasticity(slip, curve):
    """``d ln mu / d ln lambda`` of the magic-formula ``curve`` (B, C, D, E) at ``slip``."""
    return _mf_slope(slip, *curve) * slip / _mf(slip, *curve)


def _schedule(v_hat, value, low_speed_value):
    """``value`` above FALLBACK_SCHEDULE_SPEEDS[1], linear in v_hat to ``low_speed_value`` at
    FALLBACK_SCHEDULE_SPEEDS[0] and below (``low_speed_schedule``)."""
    low, high = FALLBACK_SCHEDULE_SPEEDS
    weight = np.clip((v_hat - low) / (high - low), 0.0, 1.0)
    return low_speed_value + weight * (value - low_speed_value)


def check_robust_config(config: LoopConfig) -> None:
    """``ValueError`` naming the first option whose value is not the robust loop's."""
    for name in LoopConfig._fields:
        if name in FREE_OPTIONS:
            continue
        value, expected = getattr(config, name), getattr(ROBUST_CONFIG, name)
        if value != expected:
            raise ValueError(f"numpy robust loop: {name}={value!r} is not implemented (only "
                             f"the runway-robust loop's {name}={expected!r})")


class NumpyRobustLoop(NumpyClosedLoop):
    """Precomputed constants of the robust loop; :meth:`run` simulates a batch."""

    def __init__(self, params, gains, scenario, evaluation, dt, config):
        check_robust_config(config)
        super().__init__(params, gains, scenario, evaluation, dt, config)
        q = self.p
        self.c_mom = q["m"] * q["R"] / (q["n1"] * q["J_w"])       # momentum_ratio
        self.step_time = float(scenario.friction_step_time)
        self.step_scale = float(scenario.friction_step_scale)
        self.peak_friction = float(np.max(super().friction(np.linspace(0.0, 1.0, 2001))))
        self.e0 = float(_elasticity(self.target, self.nominal))   # search's target elasticity
        self.curve_scale = None     # set per stage: the learnt scale in the premises
        self.runway_scale = 1.0     # set per stage: the scenario's runway friction multiplier

    # ---- the hooks into the paper peer's model pieces -----------------------------------
    def premises_raw(self, v, w):
        """The paper peer's premises, the friction premise times the learnt curve scale while
        :meth:`scaled` holds one (``premise_terms`` with ``friction="estimated"``)."""
        theta = super().premises_raw(v, w)
        if self.curve_scale is not None:
            theta[:, 2] = theta[:, 2] * self.curve_scale
        return theta

    def friction(self, slip):
        """The true runway, times the scenario's friction step (``friction_scale_at``)."""
        return self.runway_scale * super().friction(slip)

    def runway_scale_at(self, t):
        return self.step_scale if t >= self.step_time else 1.0

    @contextmanager
    def scaled(self, curve_scale, t):
        """Premises on the reported curve scaled by ``curve_scale``, the runway at time ``t``."""
        self.curve_scale, self.runway_scale = curve_scale, self.runway_scale_at(t)
        try:
            yield
        finally:
            self.curve_scale, self.runway_scale = None, 1.0

    # ---- estimator pieces ---------------------------------------------------------------
    def main_load(self, v):
        return self.gear_loads(v, 0.0, False)[0]

    def torque_friction(self, torque, v):
        q = self.p
        return q["n1"] * torque / (q["R"] * self.main_load(np.maximum(v, q["v_L"])))

    def external_force(self, v):
        """``T_r - F_x - mu_n n2 N2`` at the gear loads without load transfer."""
        q = self.p
        nose = self.gear_loads(v, 0.0, False)[1]
        return q["T_i"] + q["k_v"] * v - self.cD * v**2 - q["mu_n"] * nose

    def fuselage_observer(self, v_f, mu, y_v, bandwidth):
        """(dv_f/dt, dmu/dt) of the friction observer on eq. (1)-(2)."""
        q = self.p
        v = np.maximum(v_f, q["v_L"])
        main = self.main_load(v)
        innovation = y_v - v_f
        dv = ((self.external_force(v) - mu * main) / q["m"]
              + 2.0 * DAMPING * bandwidth * innovation)
        return dv, -(bandwidth**2 * q["m"] / main) * innovation

    def friction_rhs(self, fr, y_v, slip, rate, brake):
        """d/dt of the FrictionEstimate columns (``friction_estimate_rhs``, ground-speed
        scale friction)."""
        cfg = self.cfg
        v_f, mu_hat, mu_ref, dmu_ref, scale, v_g, mu_g = fr.T
        dv, dmu = self.fuselage_observer(v_f, mu_hat + brake, y_v, cfg.friction_bandwidth)
        omega = cfg.scale_bandwidth or cfg.friction_bandwidth
        dv_g, dmu_g = self.fuselage_observer(v_g, mu_g, y_v, omega)
        ddmu_ref = (omega**2 * (_mf(slip, *self.nominal) - mu_ref)
                    - 2.0 * DAMPING * omega * dmu_ref)
        informative = mu_ref > 0.3 * self.nominal[2]
        dscale = np.where(informative, rate * (mu_g - scale * mu_ref)
                          / np.where(informative, mu_ref, 1.0), 0.0)
        return np.stack([dv, dmu, dmu_ref, ddmu_ref, dscale, dv_g, dmu_g], axis=1)

    def momentum_rhs(self, mom, v_f, y_w, y_P, trusted):
        q = self.p
        w_tilde = mom[:, 0] - self.c_mom * v_f
        dxi = (q["R"] / (q["n1"] * q["J_w"]) * self.external_force(np.maximum(v_f, q["v_L"]))
               - (q["k_b"] * np.maximum(y_P, 0.0) + q["B_w"] * w_tilde) / q["J_w"])
        pull = TRUST_GAIN * (y_w + self.c_mom * v_f - mom[:, 0]) if trusted else 0.0
        return np.stack([dxi + pull, RESIDUAL_BANDWIDTH * (y_w - w_tilde - mom[:, 1])], axis=1)

    def slip(self, v, w):
        """``1 - w R / v`` at ``v`` clipped to the premise box."""
        return 1.0 - w * self.p["R"] / np.maximum(np.clip(v, self.L[0], self.U[0]), 1e-3)

    # ---- the controller -----------------------------------------------------------------
    def control_robust(self, t, x, z1, z2, fah, ref, fr, mom, st, noise, latched):
        """Measurement, lambda*, the guard and the controller of one step (held over it)."""
        q, cfg, dt = self.p, self.cfg, self.dt
        batch, nx, R = x.shape[0], 4, q["R"]
        fallback, J_prev, search = st["fallback"], st["J"], st["search"]
        fs = self.fault("sensor", t, true_value=x[:, 1], latched=latched) * np.ones(batch)
        y = x @ self.C.T + np.outer(fs, self.G[:, 0]) + noise
        Qy = y @ self.Q.T
        xc1, xc2 = z1 + Qy, z2 + Qy
        v_f = np.clip(fr[:, 0], self.L[0], self.U[0])
        w_mom = mom[:, 0] - self.c_mom * fr[:, 0]
        slip_mom = 1.0 - w_mom * R / np.maximum(v_f, 1e-3)
        x_hat = xc2[:, :nx].copy()
        x_hat[:, 1] = np.where(fallback > 0.0, w_mom, y[:, 1] - mom[:, 1])
        brake = self.torque_friction(q["k_b"] * np.maximum(y[:, 2], 0.0), fr[:, 0])
        scale = fr[:, 4]
        with self.scaled(scale, t):
            a_c, al_c = self.terms(x_hat)
        v_hat = np.clip(x_hat[:, 0], self.L[0], self.U[0])
        dv_hat = a_c[0] * x_hat[:, 0] + a_c[1] * x_hat[:, 1]
        slip_hat = 1.0 - x_hat[:, 1] * R / np.maximum(v_hat, 1e-3)
        # lambda*: the searched target, its dither fading out before the evaluation start
        target, rho = self.target, search[:, 7]
        dither = cfg.slip_search_dither * min(max((self.eval_start - t) / SEARCH_TAPER, 0.0),
                                              1.0)
        searched = target * np.exp(rho)
        phase = 2.0 * math.pi * ss.DITHER_FREQUENCY * t
        slip_star = searched + np.minimum(dither * searched, ss.DITHER_SLIP_CAP) * math.sin(phase)
        slip_star = slip_star - fallback * np.maximum(slip_star - target, 0.0)
        degraded = _schedule(v_hat, cfg.fallback_target_scale, cfg.fallback_low_speed_scale)
        slip_star = (1.0 - (1.0 - degraded) * fallback) * slip_star
        # the guard: controller or momentum slip, measured or momentum wheel deceleration
        triggered = ((slip_hat > slip_star + cfg.guard_margin)
                     | (slip_mom > slip_star + cfg.guard_margin
                        + R * MOMENTUM_SLIP_TOLERANCE / np.maximum(v_f, q["v_L"])))
        wheel_dec = DECELERATION_BANDWIDTH * (st["wheel_lowpass"] - y[:, 1])
        mom_dec = DECELERATION_BANDWIDTH * (st["momentum_lowpass"] - w_mom)
        suspect = (fallback > 0.0) | ((t >= self.eval_start) & (
            J_prev[:, 0] > cfg.sensor_suspect * _schedule(v_hat, 1.0, cfg.sensor_suspect_low_speed)
            * self.thresholds[0]))
        triggered = (triggered | (wheel_dec > cfg.guard_deceleration)
                     | (suspect & (mom_dec > cfg.guard_deceleration)))
        guard = triggered | (st["guard_hold"] > 0.0)
        # clamp-force target at c MF(lambda*), released to zero while the guard acts
        mu_star = scale * _mf(slip_star, *self.nominal)
        w_r = (1.0 - slip_star) * v_hat / R
        dw_r = (1.0 - slip_star) * dv_hat / R
        torque = (mu_star * self.gear_loads(v_hat, mu_star, False)[0] / q["n1"] * R
                  - q["B_w"] * w_r - q["J_w"] * dw_r)
        Pa_star = np.where(guard, 0.0, np.maximum(torque / q["k_b"], 0.0))
        bw, cg = self.bw, q["c_b"] * self.gain
        ddPa = bw**2 * (Pa_star - ref[:, 0]) - 2.0 * bw * ref[:, 1]
        x_r = np.stack([v_hat, w_r, np.where(guard, 0.0, ref[:, 0]),
                        np.where(guard, 0.0, ref[:, 1] / cg)], axis=1)
        dwm_r = np.where(guard, 0.0, ddPa / cg)
        feedback = np.sum((al_c @ self.K) * (x_hat - x_r), axis=1)
        ff = -(self.A_times(a_c, x_r)[:, 3] - dwm_r) / self.Bm[3, 0]
        u = np.clip(feedback - fah @ self.H[0] + ff, -q["i_max"], q["i_max"])
        fa = self.fault("actuator", t, command=u) * np.ones(batch)
        # the curve scale's learning rate, gated by J1 and (after the start) the elasticity
        early = t < self.eval_start
        informative = (np.abs(u) < q["i_max"]) | (np.abs(_elasticity(
            np.maximum(self.slip(y[:, 0], y[:, 1]), 1e-3), self.nominal)) < cfg.learn_elasticity)
        learning = early | ((J_prev[:, 0] < cfg.learn_gate * self.thresholds[0]) & informative)
        rate = cfg.scale_rate * learning * (1.0 if early else cfg.scale_tracking)
        return dict(u=u, Pa_star=Pa_star, y=y, xc1=xc1, xc2=xc2, fs=fs, fa=fa, guard=guard,
                    triggered=triggered, rate=rate, brake=brake, w_mom=w_mom,
                    wheel_dec=wheel_dec, mom_dec=mom_dec, slip_searched=searched)

    def rhs_robust(self, c, noise, tau, latched, touchdown):
        """Joint right-hand side: the paper peer's plant, observers and reference filter at
        the stage's curve scale, plus the pad contact, the friction and momentum estimates."""
        paper_rhs = self.rhs(c["u"], c["Pa_star"], noise, tau, latched)
        S, none = self.S, (0.0, 0.0, 0.0, 0.0)
        q = self.p

        def rhs(tt, s):
            xs, _, _, _, _, fr, mom = s
            with self.scaled(fr[:, 4], tt):
                dx, dz1, dz2, dfa, drf = paper_rhs(tt, s[:5])
            fs_t = self.fault("sensor", tt, true_value=xs[:, 1], latched=latched)
            ys = xs @ self.C.T + np.outer(fs_t * np.ones(xs.shape[0]), self.G[:, 0]) + noise
            lifted = np.zeros_like(ys)
            lifted[:, 2] = np.maximum(ys[:, 2], 0.0) - ys[:, 2]
            known = self.A_times(none, lifted) @ S.T    # lift_off_drift: A's column 2 only
            brake = self.torque_friction(q["k_b"] * np.maximum(ys[:, 2], 0.0), fr[:, 0])
            dfr = self.friction_rhs(fr, ys[:, 0], self.slip(ys[:, 0], ys[:, 1]), c["rate"],
                                    brake)
            dmom = self.momentum_rhs(mom, fr[:, 0], ys[:, 1], ys[:, 2], touchdown)
            return [dx, dz1 + known, dz2 + known, dfa, drf, dfr, dmom]
        return rhs

    def search_update(self, search, t, w_lp, dw_lp, y_P, v_f, slip_target, adapting,
                      releasing):
        """``slip_search_update``: one forward-Euler step of the peak-slip search's columns."""
        q, dt = self.p, self.dt
        Pa_lp, mu_mean, slip_mean, rho = search[:, 0], search[:, 1], search[:, 2], search[:, 7]
        mu_ph, slip_ph = search[:, 3:5], search[:, 5:7]
        Pa_lp_new = Pa_lp + dt * DECELERATION_BANDWIDTH * (np.maximum(y_P, 0.0) - Pa_lp)
        v = np.maximum(v_f, q["v_L"])
        mu = self.torque_friction(q["k_b"] * np.maximum(Pa_lp, 0.0) + q["J_w"] * dw_lp
                                  + q["B_w"] * w_lp, v)
        slip = 1.0 - q["R"] * w_lp / v
        d_mu, d_slip = mu - mu_mean, slip - slip_mean
        settled = np.abs(d_slip) < ss.SETTLE_BAND * slip_mean
        mu_mean_new = np.where(settled, mu_mean + dt * ss.MEAN_BANDWIDTH * d_mu, mu)
        slip_mean_new = np.where(settled, slip_mean + dt * ss.MEAN_BANDWIDTH * d_slip, slip)
        phase = 2.0 * math.pi * ss.DITHER_FREQUENCY * t
        carrier = 2.0 * np.array([math.sin(phase), math.cos(phase)])
        keep = settled[:, None]
        mu_ph_new = np.where(keep, mu_ph + dt * ss.FIT_BANDWIDTH
                             * (carrier * d_mu[:, None] - mu_ph), 0.0)
        slip_ph_new = np.where(keep, slip_ph + dt * ss.FIT_BANDWIDTH
                               * (carrier * d_slip[:, None] - slip_ph), 0.0)
        power = np.sum(slip_ph**2, axis=1)
        slope = np.sum(mu_ph * slip_ph, axis=1) / np.where(power > 0, power, 1.0)
        e_hat = np.where(power > 0, slope * slip_mean / np.maximum(mu_mean, 1e-3), 0.0)
        informative = (adapting & (power > (ss.MIN_EXCITATION * slip_mean) ** 2)
                       & (np.abs(slip_mean / slip_target - 1.0) < ss.TRACKING_BAND))
        rate = np.where(informative, ss.ADAPTATION_GAIN * (e_hat - self.e0), 0.0)
        low, high = ss.RATIO_RANGE
        rho_new = np.clip(rho + dt * rate, math.log(low), math.log(high))
        rho_new = np.where(releasing, np.maximum(rho - dt * ss.RELEASE_BACKOFF,
                                                 np.minimum(rho, 0.0)), rho_new)
        return np.concatenate([Pa_lp_new[:, None], mu_mean_new[:, None],
                               slip_mean_new[:, None], mu_ph_new, slip_ph_new,
                               rho_new[:, None]], axis=1)

    # ---- the loop -----------------------------------------------------------------------
    def initial_state(self, batch):
        q = self.p
        nx, nxb = 4, self.nxb
        x = np.tile([q["v0"], q["w0"], q["Pa0"], q["wm0"]], (batch, 1)).astype(float)
        y0 = x @ self.C.T
        z0 = np.concatenate([y0, np.zeros((batch, nxb - nx))], axis=1) - y0 @ self.Q.T
        zero = np.zeros(batch)
        fr = np.stack([y0[:, 0], zero, zero, zero, np.ones(batch), y0[:, 0], zero], axis=1)
        mom = np.stack([y0[:, 1] + self.c_mom * y0[:, 0], zero], axis=1)
        search = np.zeros((batch, 8))
        search[:, 0] = y0[:, 2]
        dyn = [x, z0.copy(), z0.copy(), np.zeros((batch, self.nfa)), np.zeros((batch, 2)), fr,
               mom]
        st = dict(latched=x[:, 1].copy(), J=np.zeros((batch, 2)), guard_hold=zero.copy(),
                  fallback=zero.copy(), wheel_lowpass=y0[:, 1].copy(),
                  momentum_lowpass=y0[:, 1].copy(), search=search)
        return dyn, st

    def run(self, batch: int, n_steps: int, draws: Callable | None = None,
            seed: int = 0) -> NumpyRobustResult:
        """Simulate ``batch`` runs for ``n_steps``; ``draws(k) -> (batch, 5)`` unit normals of
        step k (default: numpy's generator; the tests pass eabs_jax's draws)."""
        q, cfg, dt = self.p, self.cfg, self.dt
        rng = np.random.default_rng(seed)
        draws = draws or (lambda k: rng.standard_normal((batch, 5)))
        dyn, st = self.initial_state(batch)
        cap = cfg.window_capacity
        buf = np.zeros((batch, 2, cap))
        running = np.zeros((batch, 2))
        n_w = int(math.floor(self.window / dt))
        frac = self.window / dt - n_w
        acc = _acc_init(batch)
        extra = dict(friction_used=np.zeros(batch), friction_error=np.zeros(batch),
                     judged=np.zeros(batch, int), guard_steps=np.zeros(batch, int))
        onset_s, end_s = _span(self.faults["sensor"], n_steps * dt)
        onset_a, end_a = _span(self.faults["actuator"], n_steps * dt)
        onset, end = np.array([onset_s, onset_a]), np.array([end_s, end_a])
        for k in range(n_steps):
            t = k * dt
            dr = draws(k)
            tau = q["sigma_tau"] * self.dist_scale * dr[:, 0]
            noise = self.noise_scale * (dr[:, 1:] @ self.sig.T)
            x, z1, z2, fah, ref, fr, mom = dyn
            st["latched"] = np.where(t <= self.faults["sensor"][1], x[:, 1], st["latched"])
            c = self.control_robust(t, x, z1, z2, fah, ref, fr, mom, st, noise, st["latched"])
            touchdown = t < self.eval_start
            rhs = self.rhs_robust(c, noise, tau, st["latched"], touchdown)
            active = x[:, 0] > q["v_L"]
            new = rk4_projected(rhs, t, dyn, dt, active)

            # residual window of the momentum scheme: J1 on the momentum residual, J2 on fa_hat
            energy = np.stack([mom[:, 1] ** 2, np.sum(fah**2, 1)], axis=1)
            running, J = ring_window(buf, running, energy, k, n_w, frac, dt, active)

            # metrics: the paper peer's, then friction use, friction error and the guard
            with self.scaled(None, t):
                raw = self.premises_raw(np.maximum(c["xc2"][:, 0], 1e-3), c["xc2"][:, 1])
                mu_true = self.friction(1.0 - np.maximum(x[:, 1], 0.0) * q["R"]
                                        / np.maximum(x[:, 0], 1e-3))
                mu_peak = self.runway_scale * self.peak_friction
            span = self.U - self.L
            inside = np.all((raw >= self.L - 1e-9 * span) & (raw <= self.U + 1e-9 * span), 1)
            fired = (J >= self.thresholds) & (t >= self.eval_start)
            _accumulate(acc, t, x, c["xc2"], fah, c["fs"], c["fa"], J, inside, active, fired,
                        onset, end, self.eval_start, dt, q["R"])
            judged = active & (t >= SLIP_FROM)
            extra["friction_used"] += np.where(active, mu_true / mu_peak, 0.0)
            extra["friction_error"] += np.where(judged, np.abs(fr[:, 1] + c["brake"] - mu_true),
                                                0.0)
            extra["judged"] += judged
            extra["guard_steps"] += active & c["guard"]

            # the discrete states: search, guard hold, filters, fallback
            st["search"] = self.search_update(
                st["search"], t, st["wheel_lowpass"], -c["wheel_dec"], c["y"][:, 2], fr[:, 0],
                c["slip_searched"], (~c["guard"]) & touchdown & active, c["triggered"] & active)
            st["guard_hold"] = np.where(c["triggered"], cfg.guard_hold,
                                        np.maximum(st["guard_hold"] - dt, 0.0))
            st["wheel_lowpass"] = st["wheel_lowpass"] - dt * c["wheel_dec"]
            st["momentum_lowpass"] = st["momentum_lowpass"] - dt * c["mom_dec"]
            alarmed = (st["fallback"] > 0.0) | ((t >= self.eval_start)
                                                & (J[:, 0] > self.thresholds[0]))
            st["fallback"] = np.where(alarmed, np.minimum(st["fallback"] + dt / FALLBACK_RAMP,
                                                          1.0), 0.0)
            st["J"] = J
            dyn = new
        x = dyn[0]
        metrics = _finalize(acc, x[:, 0] > q["v_L"], onset, dt)
        steps = np.maximum(acc["active_steps"], 1)
        healthy = np.all(np.concatenate([acc["peak_J"], acc["peak_est"]], 1) <= ESTIMATE_BOUND,
                         axis=1)
        status = metrics["status"]
        metrics["status"] = np.where(((status == 0) | (status == 3)) & ~healthy,
                                     STATUS_ESTIMATOR, status)
        metrics.update(anti_skid_efficiency=extra["friction_used"] / steps,
                       friction_estimate_error=extra["friction_error"]
                       / np.maximum(extra["judged"], 1),
                       guard_fraction=extra["guard_steps"] / steps)
        return NumpyRobustResult(*dyn[:5], running, dyn[5], dyn[6], st["search"], st["J"],
                                 st["fallback"], st["guard_hold"], st["wheel_lowpass"],
                                 st["momentum_lowpass"], st["latched"], metrics)
