"""One closed-loop step: measurement, controller (held over the step), joint RK4 of plant,
observers and reference filter, residual window.  Pure jax.numpy, no Python branching on
traced values (static options only)."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from eabs_jax.closed_loop.config import LoopConfig, Scenario
from eabs_jax.control import (ReferenceFilter, clamp_force_target, control_law,
                              reference_filter_rhs, reference_state, target_slip)
from eabs_jax.evaluation import Evaluation, WindowState, residual_energy, window_update
from eabs_jax.faults import fault_signal, latch
from eabs_jax.integrate import rk4_step
from eabs_jax.observers import observer1_rhs, observer2_rhs, output_residual
from eabs_jax.plant import plant_rhs, project_state, wheel_slip
from eabs_jax.ts import TSModel, estimated_premises, membership_weights, premises, state_matrix
from eabs_jax.ts.premises import inside_box


class LoopState(NamedTuple):
    """Carry of the closed-loop scan."""

    x: jnp.ndarray        # (4,) plant state [v, w, Pa, wm]
    z1: jnp.ndarray       # (5,) Observer 1 state
    z2: jnp.ndarray       # (5,) Observer 2 state
    fa_hat: jnp.ndarray   # (1,) actuator-fault estimate
    ref: ReferenceFilter  # clamp-force reference filter
    latched: jnp.ndarray  # () sensor value held by a stuck fault
    window: WindowState   # residual windows J1, J2


class StepSignals(NamedTuple):
    """What one step exposes to metrics and traces (values at the step start)."""

    t: jnp.ndarray
    x: jnp.ndarray        # (4,) true state
    y: jnp.ndarray        # (4,) measurement
    xcheck1: jnp.ndarray  # (5,) Observer 1 [x; f_s] estimate
    xcheck2: jnp.ndarray  # (5,) Observer 2 [x; f_s] estimate
    fa_hat: jnp.ndarray   # (1,)
    fs: jnp.ndarray       # () true sensor fault
    fa: jnp.ndarray       # () true actuator fault
    u: jnp.ndarray        # () commanded (saturated) current
    x_r: jnp.ndarray      # (4,) reference
    J: jnp.ndarray        # (2,) [J1, J2]
    alpha_plant: jnp.ndarray  # (8,) memberships at the true premises
    alpha_obs1: jnp.ndarray   # (8,) Observer 1's memberships
    alpha_ctrl: jnp.ndarray   # (8,) Observer 2 / controller memberships
    premises_inside: jnp.ndarray  # () unsaturated estimated premises inside the box
    active: jnp.ndarray   # () still braking (v > v_L)


class Loop(NamedTuple):
    """Everything fixed during a run (closed over by the scan body)."""

    params: object
    gains: object
    model: TSModel
    scenario: Scenario
    evaluation: Evaluation
    config: LoopConfig
    dt: jnp.ndarray
    peak_slip: jnp.ndarray


def _estimate_terms(xcheck, loop: Loop):
    theta = estimated_premises(xcheck, loop.params, loop.model.box, loop.config.factorization)
    return (state_matrix(theta, loop.params, loop.config.factorization),
            membership_weights(theta, loop.model.box))


def measure(x, fs, noise, model: TSModel):
    """``y = C x + G f_s + D w`` (eq. (11)), noise already scaled."""
    return model.C @ x + model.G[:, 0] * fs + noise


def loop_step(state: LoopState, k, key, loop: Loop):
    """Advance one step ``k``; returns (new state, StepSignals at the step start)."""
    p, gains, model, sc, cfg, dt = (loop.params, loop.gains, loop.model, loop.scenario,
                                    loop.config, loop.dt)
    t = k * dt
    draw = jax.random.normal(jax.random.fold_in(key, k), (5,))
    tau = p.sigma_tau * sc.disturbance_scale * draw[0]
    noise = sc.noise_scale * (model.D[:, 1:] @ draw[1:])
    x = state.x
    latched = latch(sc.sensor, t, x[1], state.latched)
    fs = fault_signal(sc.sensor, t, true_value=x[1], latched=latched)
    y = measure(x, fs, noise, model)

    xcheck1 = state.z1 + gains.Q @ y
    xcheck2 = state.z2 + gains.Q @ y
    x_hat = xcheck2[:4] if cfg.ftc else y
    fa_comp = state.fa_hat if cfg.ftc else jnp.zeros_like(state.fa_hat)
    A_c, alpha_c = _estimate_terms(x_hat, loop)
    A_o1, alpha_o1 = _estimate_terms(xcheck1, loop)
    v_hat = jnp.clip(x_hat[0], model.box.lower[0], model.box.upper[0])
    dv_hat = (A_c @ x_hat)[0]
    slip_star = target_slip(cfg.reference, sc.target, v_hat, p, loop.peak_slip)
    Pa_star = clamp_force_target(v_hat, dv_hat, slip_star, p)
    x_r, dwm_r = reference_state(v_hat, slip_star, state.ref, Pa_star, sc.reference_bandwidth, p)
    u = control_law(x_hat, x_r, dwm_r, fa_comp, alpha_c, gains.K, A_c, model.B, model.H, p)
    fa = fault_signal(sc.actuator, t, command=u)

    def rhs(tt, s):
        xs, z1, z2, fa_hat, ref = s
        fs_t = fault_signal(sc.sensor, tt, true_value=xs[1], latched=latched)
        fa_t = fault_signal(sc.actuator, tt, command=u)
        ys = measure(xs, fs_t, noise, model)
        A1, a1 = _estimate_terms(z1 + gains.Q @ ys, loop)
        A2, a2 = _estimate_terms(z2 + gains.Q @ ys, loop)
        dz1 = observer1_rhs(z1, u, ys, A1, a1, gains, model.B, model.C, model.G)
        dz2, dfa = observer2_rhs(z2, fa_hat, u, ys, A2, a2, gains, model.B, model.C, model.G,
                                 model.H)
        dx = plant_rhs(tt, xs, u + (model.H[0] * fa_t)[0], p, tau, cfg.load_transfer)
        return dx, dz1, dz2, dfa, reference_filter_rhs(ref, Pa_star, sc.reference_bandwidth)

    s0 = (x, state.z1, state.z2, state.fa_hat, state.ref)
    flat0, unflatten = ravel_pytree(s0)     # integrate plant, observers and filter jointly
    flat1 = rk4_step(lambda tt, f: ravel_pytree(rhs(tt, unflatten(f)))[0], t, flat0, dt)
    x1, z1, z2, fa_hat, ref = unflatten(flat1)
    active = x[0] > p.v_L
    stepped = (project_state(x1), z1, z2, fa_hat, ref)
    x1, z1, z2, fa_hat, ref = jax.tree_util.tree_map(
        lambda new, old: jnp.where(active, new, old), stepped, s0)

    energy = residual_energy(cfg.scheme, xcheck2[4:], state.fa_hat,
                             output_residual(y, xcheck1, model.C, model.G),
                             output_residual(y, xcheck2, model.C, model.G))
    window_new, J = window_update(state.window, energy, k, dt, loop.evaluation.window, cfg.window)
    window = jax.tree_util.tree_map(lambda n, o: jnp.where(active, n, o), window_new, state.window)

    true_theta = premises(x[0], x[1], p, p.nominal, cfg.factorization)
    raw_theta = premises(jnp.clip(xcheck2[0], 1e-3, None), xcheck2[1], p, p.nominal,
                         cfg.factorization)
    signals = StepSignals(
        t=t, x=x, y=y, xcheck1=xcheck1, xcheck2=xcheck2, fa_hat=state.fa_hat, fs=fs, fa=fa, u=u,
        x_r=x_r, J=J,
        alpha_plant=membership_weights(jnp.clip(true_theta, model.box.lower, model.box.upper),
                                       model.box),
        alpha_obs1=alpha_o1, alpha_ctrl=alpha_c,
        premises_inside=inside_box(raw_theta, model.box, rtol=1e-9), active=active)
    return LoopState(x1, z1, z2, fa_hat, ref, latched, window), signals
