"""The closed loop of ``eabs_jax.closed_loop`` written by hand in plain numpy, vectorised over
the batch (what an engineer would write without JAX): the benchmark's ``numpy_vectorized``
entry and an independent implementation the tests pin ``eabs_jax`` against.

Same algorithm, step by step: measurement ``y = C x + G f_s + D w``, controller (Remark 5) held
over the step, one classical RK4 step of plant + Observer 1 + Observer 2 + reference filter
(the observers see the measurement of the RK4 stage state), ``w >= 0`` projection, freezing at
``v <= v_L``, ring-buffer (or exponential) residual window, the same per-run metrics.
Every run in the batch shares parameters, gains and scenario and differs in its noise draws.

Supported: both factorisations, both schemes, ``ftc`` on/off, ``load_transfer``, both windows,
magic-formula and Burckhardt truth curves, every fault kind; ``reference="slip"`` only (the
deceleration reference needs a bisection per step and is not benchmarked).
Python-level branches are on static choices only (fault kind, factorisation), as a hand-written
numpy loop would have them.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from eabs_jax.closed_loop.metrics import BLOWUP, SETTLE, SLIP_FROM
from eabs_jax.faults import FAULT_KINDS
from eabs_jax.ts import load_polynomials, premise_box, ts_model


class NumpyResult(NamedTuple):
    x: np.ndarray        # (B, 4) final plant state
    z1: np.ndarray       # (B, 5)
    z2: np.ndarray       # (B, 5)
    fa_hat: np.ndarray   # (B, 1)
    ref: np.ndarray      # (B, 2) [Pa_r, dPa_r]
    running: np.ndarray  # (B, 2) window running sums
    metrics: dict        # name -> (B,) array, same names as RunMetrics


def _f(v):
    return float(np.asarray(v))


def _mf(slip, B, C, D, E):
    bs = B * slip
    return D * np.sin(C * np.arctan(bs - E * (bs - np.arctan(bs))))


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


class NumpyClosedLoop:
    """Precomputed constants of one configuration; :meth:`run` simulates a batch."""

    def __init__(self, params, gains, scenario, evaluation, dt, config):
        if config.reference != "slip":
            raise ValueError("numpy closed loop: only reference='slip' is implemented")
        p = params
        self.p = {name: _f(getattr(p, name)) for name in p._fields
                  if name not in ("runway", "nominal")}
        self.runway = tuple(_f(c) for c in p.runway)
        self.nominal = tuple(_f(c) for c in p.nominal)
        self.cfg = config
        model = ts_model(p, config.factorization)
        box = premise_box(p, config.factorization)
        self.L, self.U = np.asarray(box.lower), np.asarray(box.upper)
        self.C, self.G, self.H = (np.asarray(model.C), np.asarray(model.G), np.asarray(model.H))
        self.Bm = np.asarray(model.B)
        self.sig = np.asarray(model.D)[:, 1:]
        self.S, self.Q = np.asarray(gains.S), np.asarray(gains.Q)
        self.W1 = np.asarray(gains.W1).reshape(8, -1)
        self.W2 = np.asarray(gains.W2).reshape(8, -1)
        self.V2 = np.asarray(gains.V2).reshape(8, -1)
        self.K = np.asarray(gains.K).reshape(8, -1)
        self.rho = _f(gains.rho)
        self.nxb, self.ny, self.nfa = gains.W2.shape[1], gains.W2.shape[2], gains.V2.shape[1]
        (self.a0, self.a1, self.a2), (self.b0, self.b1, self.b2) = (
            tuple(_f(c) for c in ab) for ab in load_polynomials(p))
        q = self.p
        self.gain = q["L0"] / (2.0 * math.pi)
        self.cD = 0.5 * q["rho"] * q["C_x"] * q["S_w"]
        self.cL = 0.5 * q["rho"] * q["C_z"] * q["S_w"]
        self.dt = float(dt)
        self.window = _f(evaluation.window)
        self.thresholds = np.asarray(evaluation.thresholds, float)
        self.eval_start = _f(evaluation.start)
        self.sc = scenario
        self.faults = {ch: tuple(_f(v) for v in getattr(scenario, ch)) for ch in
                       ("sensor", "actuator")}
        self.target = _f(scenario.target)
        self.noise_scale = _f(scenario.noise_scale)
        self.dist_scale = _f(scenario.disturbance_scale)
        self.bw = _f(scenario.reference_bandwidth)

    # ---- model pieces -------------------------------------------------------------------
    def gear_loads(self, v, mu, load_transfer):
        q = self.p
        weight = q["m"] * q["g"] - self.cL * v**2
        thrust_moment = (q["T_i"] + q["k_v"] * v) * q["l_T"]
        if load_transfer:
            main = (weight * (q["l2"] - q["mu_n"] * q["l_h"]) + thrust_moment) / (
                q["l1"] + q["l2"] + (mu - q["mu_n"]) * q["l_h"])
        else:
            main = (weight * q["l2"] + thrust_moment) / (q["l1"] + q["l2"])
        return main, weight - main

    def friction(self, slip):
        kind, B, C, D, E, c1, c2, c3 = self.runway
        if kind > 0.5:
            mag = np.abs(slip)
            return np.sign(slip) * (c1 * (1.0 - np.exp(-c2 * mag)) - c3 * mag)
        return _mf(slip, B, C, D, E)

    def plant(self, x, u, tau):
        q = self.p
        v, w, Pa, wm = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
        slip = 1.0 - np.maximum(w, 0.0) * q["R"] / np.maximum(v, 1e-3)
        mu = self.friction(slip)
        main, nose = self.gear_loads(v, mu, self.cfg.load_transfer)
        force = np.maximum(Pa, 0.0)
        dv = (q["T_i"] + q["k_v"] * v - self.cD * v**2 - q["mu_n"] * nose - mu * main) / q["m"]
        drive = mu * main / q["n1"] * q["R"] + tau
        rolling = drive - q["k_b"] * force - q["B_w"] * w
        locked = np.maximum(drive - q["k_b"] * force, 0.0)
        dw = np.where(w > 0.0, rolling, locked) / q["J_w"]
        dPa = q["c_b"] * self.gain * wm
        dwm = (q["K_T"] * u - self.gain * force - q["B_v"] * wm) / q["J_m"]
        return np.stack([dv, dw, dPa, dwm], axis=1)

    def premises_raw(self, v, w):
        """[v, 1/v, mu or kappa] with the nominal curve (unsaturated)."""
        q = self.p
        slip = 1.0 - w * q["R"] / np.maximum(v, 1e-3)
        B, C, D, E = self.nominal
        if self.cfg.factorization == "paper":
            third = _mf(slip, B, C, D, E)
        else:
            small = np.abs(slip) < 1e-6
            safe = np.where(small, 1.0, slip)
            third = np.where(small, B * C * D, _mf(safe, B, C, D, E) / safe)
        return np.stack([v, 1.0 / np.maximum(v, 1e-3), third], axis=1)

    def terms(self, xe):
        """(A entries a11, a12, a21, a22 as (B,) arrays, memberships (B, 8))."""
        q = self.p
        v_hat = np.clip(xe[:, 0], self.L[0], self.U[0])
        th = np.clip(self.premises_raw(v_hat, xe[:, 1]), self.L, self.U)
        th1, th2, th3 = th[:, 0], th[:, 1], th[:, 2]
        s = self.a0 * th2 + self.a1 + self.a2 * th1
        fr = th3 * s
        a11 = (q["T_i"] * th2 + q["k_v"] - self.cD * th1
               - q["mu_n"] * (self.b0 * th2 + self.b1 + self.b2 * th1) - fr) / q["m"]
        a21 = fr * q["R"] / (q["n1"] * q["J_w"])
        a22 = np.full_like(a11, -q["B_w"] / q["J_w"])
        a12 = np.zeros_like(a11)
        if self.cfg.factorization == "slip":
            a12 = fr * q["R"] / q["m"]
            a22 = a22 - fr * q["R"] ** 2 / (q["n1"] * q["J_w"])
        up = (th - self.L) / (self.U - self.L)
        g0, g1, g2 = ([1.0 - up[:, i], up[:, i]] for i in range(3))
        alpha = np.stack([g0[b1] * g1[b2] * g2[b3] for b1 in (0, 1) for b2 in (0, 1)
                          for b3 in (0, 1)], axis=1)
        return (a11, a12, a21, a22), alpha

    def A_times(self, a, xs):
        q = self.p
        a11, a12, a21, a22 = a
        return np.stack([a11 * xs[:, 0] + a12 * xs[:, 1],
                         a21 * xs[:, 0] + a22 * xs[:, 1] - q["k_b"] / q["J_w"] * xs[:, 2],
                         q["c_b"] * self.gain * xs[:, 3],
                         -self.gain / q["J_m"] * xs[:, 2] - q["B_v"] / q["J_m"] * xs[:, 3]],
                        axis=1)

    def fault(self, channel, t, command=0.0, true_value=0.0, latched=0.0):
        kind, onset, duration, m, freq, edge = self.faults[channel]
        kind = int(kind)
        if kind == FAULT_KINDS["none"]:
            return 0.0
        end = onset + duration
        if edge > 0:
            window = _sigmoid((t - onset) / edge) * (1.0 if math.isinf(end) else
                                                      _sigmoid((end - t) / edge))
        else:
            window = float(onset <= t < end)
        since = t - onset
        if kind in (FAULT_KINDS["bias"], FAULT_KINDS["pulse"]):
            shape = m
        elif kind == FAULT_KINDS["drift"]:
            shape = m * since
        elif kind == FAULT_KINDS["oscillation"]:
            shape = m * math.sin(2 * math.pi * freq * since)
        elif kind == FAULT_KINDS["loss_of_effectiveness"]:
            shape = -m * command
        else:  # stuck
            shape = latched - true_value
        return window * shape

    def blend_apply(self, alpha, W, e, rows):
        Wb = (alpha @ W).reshape(-1, rows, self.ny)
        return np.einsum("bij,bj->bi", Wb, e)

    def control(self, x, z1, z2, fah, ref, t, noise, latched):
        """Measurement and the controller of Remark 5, held over the step."""
        q, cfg = self.p, self.cfg
        batch, nx = x.shape[0], 4
        G0, H0 = self.G[:, 0], self.H[0]
        b4 = self.Bm[3, 0]
        mu_star = _mf(self.target, *self.nominal)
        bw = self.bw
        fs = self.fault("sensor", t, true_value=x[:, 1], latched=latched) * np.ones(batch)
        y = x @ self.C.T + np.outer(fs, G0) + noise
        Qy = y @ self.Q.T
        xc1, xc2 = z1 + Qy, z2 + Qy
        x_hat = xc2[:, :nx] if cfg.ftc else y
        fa_comp = fah if cfg.ftc else np.zeros_like(fah)
        a_c, al_c = self.terms(x_hat)
        v_hat = np.clip(x_hat[:, 0], self.L[0], self.U[0])
        dv_hat = a_c[0] * x_hat[:, 0] + a_c[1] * x_hat[:, 1]
        main, _ = self.gear_loads(v_hat, mu_star, False)
        w_r = (1.0 - self.target) * v_hat / q["R"]
        torque = (mu_star * main / q["n1"] * q["R"] - q["B_w"] * w_r
                  - q["J_w"] * (1.0 - self.target) * dv_hat / q["R"])
        Pa_star = np.maximum(torque / q["k_b"], 0.0)
        ddPa = bw**2 * (Pa_star - ref[:, 0]) - 2.0 * bw * ref[:, 1]
        cg = q["c_b"] * self.gain
        x_r = np.stack([v_hat, w_r, ref[:, 0], ref[:, 1] / cg], axis=1)
        dwm_r = ddPa / cg
        Kb = al_c @ self.K
        feedback = np.sum(Kb * (x_hat - x_r), axis=1)
        ff = -(-self.gain / q["J_m"] * x_r[:, 2] - q["B_v"] / q["J_m"] * x_r[:, 3]
               - dwm_r) / b4
        u = np.clip(feedback - fa_comp @ H0 + ff, -q["i_max"], q["i_max"])
        fa = self.fault("actuator", t, command=u) * np.ones(batch)
        return u, Pa_star, y, xc1, xc2, fs, fa

    def rhs(self, u, Pa_star, noise, tau, latched):
        """Joint right-hand side of plant, both observers and the reference filter."""
        q = self.p
        batch, nx, nxb, nfa = u.shape[0], 4, self.nxb, self.nfa
        G0, H0 = self.G[:, 0], self.H[0]
        SB = self.S @ self.Bm[:, 0]
        bw = self.bw

        def rhs(tt, s):
            xs, zz1, zz2, ff_a, rf = s
            fs_t = self.fault("sensor", tt, true_value=xs[:, 1], latched=latched)
            fa_t = self.fault("actuator", tt, command=u)
            ys = xs @ self.C.T + np.outer(fs_t * np.ones(batch), G0) + noise
            Qys = ys @ self.Q.T
            c1, c2 = zz1 + Qys, zz2 + Qys
            A1, a1 = self.terms(c1)
            A2, a2 = self.terms(c2)
            e1 = ys - (c1[:, :nx] @ self.C.T + c1[:, nx:] @ self.G.T)
            e2 = ys - (c2[:, :nx] @ self.C.T + c2[:, nx:] @ self.G.T)
            dz1 = (self.A_times(A1, c1[:, :nx]) @ self.S.T + np.outer(u, SB)
                   + self.blend_apply(a1, self.W1, e1, nxb))
            dz2 = (self.A_times(A2, c2[:, :nx]) @ self.S.T
                   + np.outer(u + ff_a @ H0, SB) + self.blend_apply(a2, self.W2, e2, nxb))
            dfa = self.blend_apply(a2, self.V2, e2, nfa) + self.rho * ff_a
            dx = self.plant(xs, u + H0[0] * fa_t, tau)
            drf = np.stack([rf[:, 1], bw**2 * (Pa_star - rf[:, 0]) - 2.0 * bw * rf[:, 1]],
                           axis=1)
            return [dx, dz1, dz2, dfa, drf]
        return rhs

    # ---- the loop -----------------------------------------------------------------------
    def run(self, batch: int, n_steps: int, draws: Callable | None = None,
            seed: int = 0) -> NumpyResult:
        """Simulate ``batch`` runs for ``n_steps``; ``draws(k) -> (batch, 5)`` unit normals of
        step k (default: numpy's generator; the tests pass eabs_jax's draws)."""
        q, cfg, dt = self.p, self.cfg, self.dt
        rng = np.random.default_rng(seed)
        draws = draws or (lambda k: rng.standard_normal((batch, 5)))
        nx, nxb, nfa = 4, self.nxb, self.nfa
        x = np.tile([q["v0"], q["w0"], q["Pa0"], q["wm0"]], (batch, 1)).astype(float)
        y0 = x @ self.C.T
        z0 = np.concatenate([y0, np.zeros((batch, nxb - nx))], axis=1) - y0 @ self.Q.T
        z1, z2 = z0.copy(), z0.copy()
        fah = np.zeros((batch, nfa))
        ref = np.zeros((batch, 2))
        latched = x[:, 1].copy()
        cap = cfg.window_capacity
        buf = np.zeros((batch, 2, cap))
        running = np.zeros((batch, 2))
        steps_w = self.window / dt
        n_w = int(math.floor(steps_w))
        frac = steps_w - n_w
        acc = _acc_init(batch)
        G0, H0 = self.G[:, 0], self.H[0]
        SB = self.S @ self.Bm[:, 0]
        b4 = self.Bm[3, 0]
        mu_star = _mf(self.target, *self.nominal)
        onset_s, end_s = _span(self.faults["sensor"], n_steps * dt)
        onset_a, end_a = _span(self.faults["actuator"], n_steps * dt)
        onset = np.array([onset_s, onset_a])
        end = np.array([end_s, end_a])
        sens_kind = int(self.faults["sensor"][0])
        bw = self.bw
        for k in range(n_steps):
            t = k * dt
            dr = draws(k)
            tau = q["sigma_tau"] * self.dist_scale * dr[:, 0]
            noise = self.noise_scale * (dr[:, 1:] @ self.sig.T)
            if sens_kind == FAULT_KINDS["stuck"]:
                latched = np.where(t <= self.faults["sensor"][1], x[:, 1], latched)
            u, Pa_star, y, xc1, xc2, fs, fa = self.control(x, z1, z2, fah, ref, t, noise,
                                                           latched)
            rhs = self.rhs(u, Pa_star, noise, tau, latched)

            s0 = [x, z1, z2, fah, ref]
            active = x[:, 0] > q["v_L"]
            new = rk4_projected(rhs, t, s0, dt, active)

            e_y1 = y - (xc1[:, :nx] @ self.C.T + xc1[:, nx:] @ self.G.T)
            e_y2 = y - (xc2[:, :nx] @ self.C.T + xc2[:, nx:] @ self.G.T)
            if cfg.scheme == "estimate":
                energy = np.stack([np.sum(xc2[:, nx:] ** 2, 1), np.sum(fah**2, 1)], axis=1)
            else:
                energy = np.stack([np.sum(e_y1**2, 1), np.sum(e_y2**2, 1)], axis=1)
            if cfg.window == "exponential":
                run_new = running * math.exp(-dt / self.window) + energy * dt
                J = np.sqrt(run_new)
                running = np.where(active[:, None], run_new, running)
            else:
                running, J = ring_window(buf, running, energy, k, n_w, frac, dt, active)

            raw = self.premises_raw(np.maximum(xc2[:, 0], 1e-3), xc2[:, 1])
            span = self.U - self.L
            inside = np.all((raw >= self.L - 1e-9 * span) & (raw <= self.U + 1e-9 * span), 1)
            fired = (J >= self.thresholds) & (t >= self.eval_start)
            _accumulate(acc, t, x, xc2, fah, fs, fa, J, inside, active, fired, onset, end,
                        self.eval_start, dt, q["R"])
            x, z1, z2, fah, ref = new
        metrics = _finalize(acc, x[:, 0] > q["v_L"], onset, dt)
        return NumpyResult(x, z1, z2, fah, ref, running, metrics)


def ring_window(buf, running, energy, k, n_w, frac, dt, active):
    """``window_update`` of the ring window at step ``k`` (``buf`` updated in place):
    ``(running sums kept, J)``; runs with ``active`` false keep their sums and slot."""
    oldest = buf[:, :, (k - n_w) % len(buf[0, 0])]
    run_new = running + energy - oldest
    slot = k % len(buf[0, 0])
    buf[:, :, slot] = np.where(active[:, None], energy, buf[:, :, slot])
    J = np.sqrt(np.maximum(run_new + frac * oldest, 0.0) * dt)
    return np.where(active[:, None], run_new, running), J


def rk4_projected(rhs, t, s0, dt, active):
    """One classical RK4 step of ``ds/dt = rhs(t, s)`` over the list of arrays ``s0`` (the
    plant state first), ``w >= 0`` projected, runs with ``active`` false held."""
    k1 = rhs(t, s0)
    k2 = rhs(t + 0.5 * dt, [a + 0.5 * dt * b for a, b in zip(s0, k1)])
    k3 = rhs(t + 0.5 * dt, [a + 0.5 * dt * b for a, b in zip(s0, k2)])
    k4 = rhs(t + dt, [a + dt * b for a, b in zip(s0, k3)])
    s1 = [a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
          for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4)]
    s1[0][:, 1] = np.maximum(s1[0][:, 1], 0.0)
    return [np.where(active[:, None], a, b) for a, b in zip(s1, s0)]


def _span(profile, horizon):
    kind, onset, duration = profile[0], profile[1], profile[2]
    if int(kind) == 0:
        return np.inf, np.inf
    return onset, min(onset + duration, horizon)


def _acc_init(b):
    return dict(active_steps=np.zeros(b, int), distance=np.zeros(b),
                first_alarm=np.full((b, 2), np.inf), first_alarm_post=np.full((b, 2), np.inf),
                alarm_pre=np.zeros((b, 2), bool), peak_J=np.zeros((b, 2)),
                peak_J_pre=np.zeros((b, 2)), max_slip=np.zeros(b), locked=np.zeros(b, int),
                err2=np.zeros((b, 2)), ref2=np.zeros((b, 2)), peak_est=np.zeros((b, 2)),
                outside=np.zeros(b, int), max_abs=np.zeros(b), finite=np.ones(b, bool))


def _accumulate(a, t, x, xc2, fah, fs, fa, J, inside, on, alarm, onset, end, start, dt, R):
    """Port of :func:`eabs_jax.closed_loop.metrics.accumulate` (in place)."""
    evaluating = on & (t >= start)
    fired = alarm & on[:, None]
    a["first_alarm"] = np.where(fired & np.isinf(a["first_alarm"]), t, a["first_alarm"])
    post = fired & (t >= onset)
    a["first_alarm_post"] = np.where(post & np.isinf(a["first_alarm_post"]), t,
                                     a["first_alarm_post"])
    a["alarm_pre"] |= fired & (t < onset)
    a["peak_J"] = np.where(evaluating[:, None], np.maximum(a["peak_J"], J), a["peak_J"])
    pre = evaluating & (t < np.min(onset))
    a["peak_J_pre"] = np.where(pre[:, None], np.maximum(a["peak_J_pre"], J), a["peak_J_pre"])
    judged = on & (t >= SLIP_FROM)
    slip = 1.0 - x[:, 1] * R / np.maximum(x[:, 0], 1e-3)
    a["max_slip"] = np.where(judged, np.maximum(a["max_slip"], slip), a["max_slip"])
    a["locked"] += (judged & (x[:, 1] <= 0.0)).astype(int)
    est = np.stack([xc2[:, 4], fah[:, 0]], axis=1)
    truth = np.stack([fs, fa], axis=1)
    win = on[:, None] & (t >= onset + SETTLE) & (t < end)
    a["err2"] += np.where(win, (est - truth) ** 2, 0.0)
    a["ref2"] += np.where(win, truth**2, 0.0)
    a["peak_est"] = np.where(evaluating[:, None], np.maximum(a["peak_est"], np.abs(est)),
                             a["peak_est"])
    a["outside"] += (on & ~inside).astype(int)
    a["active_steps"] += on.astype(int)
    a["distance"] += np.where(on, x[:, 0] * dt, 0.0)
    a["max_abs"] = np.maximum(a["max_abs"], np.nan_to_num(np.max(np.abs(x), 1)))
    a["finite"] &= np.all(np.isfinite(x), 1) & np.all(np.isfinite(xc2), 1)


def _finalize(a, final_active, onset, dt):
    present = np.isfinite(onset)
    delay = np.where(present & np.isfinite(a["first_alarm_post"]),
                     a["first_alarm_post"] - onset, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(a["ref2"] > 0, np.sqrt(a["err2"] / np.where(a["ref2"] > 0, a["ref2"], 1)),
                       np.nan)
    stopped = ~final_active
    status = np.where(~a["finite"], 1, np.where(a["max_abs"] > BLOWUP, 2,
                                                np.where(stopped, 0, 3)))
    return dict(
        sensor_alarm=np.isfinite(a["first_alarm"][:, 0]),
        actuator_alarm=np.isfinite(a["first_alarm"][:, 1]),
        sensor_detect_delay=delay[:, 0], actuator_detect_delay=delay[:, 1],
        sensor_false_alarm=a["alarm_pre"][:, 0], actuator_false_alarm=a["alarm_pre"][:, 1],
        fs_rms_error=rel[:, 0], fa_rms_error=rel[:, 1],
        peak_fs_hat=a["peak_est"][:, 0], peak_fa_hat=a["peak_est"][:, 1],
        peak_J1=a["peak_J"][:, 0], peak_J2=a["peak_J"][:, 1],
        peak_J1_fault_free=a["peak_J_pre"][:, 0], peak_J2_fault_free=a["peak_J_pre"][:, 1],
        max_slip_after_1s=a["max_slip"], lockup=a["locked"] > 0,
        stopping_distance=np.where(stopped, a["distance"], np.nan),
        stopping_time=np.where(stopped, a["active_steps"] * dt, np.nan),
        premises_outside_fraction=a["outside"] / np.maximum(a["active_steps"], 1),
        status=status)
