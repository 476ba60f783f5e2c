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
from eabs_jax.plant import plant_rhs, project_state, saturate_current, wheel_slip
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


def loop_step_reference(state: LoopState, k, key, loop: Loop):
    """Reference implementation of :func:`loop_step` (the pre-optimisation code, kept verbatim).

    Builds A(theta) as a 4x4 matrix, blends the 8 vertex gains with ``tensordot`` and integrates
    the ravelled joint state; :func:`loop_step` must reproduce it (``tests/test_bench*.py``).
    """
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


# --------------------------------------------------------------------------------------------
# Optimised step (issue 9).  Same algorithm, same RK4 stages and the same order of operations
# as :func:`loop_step_reference` up to floating-point reassociation (the tests pin both paths
# against each other and against the independent numpy implementation in ``studies/bench``).
#
# What changes (each is exact, not an approximation):
# * A(theta) in closed form, used through its fixed sparsity pattern: only the 8 structural
#   non-zeros of ``state_matrix`` enter ``A x`` (16 -> 8 products per evaluation).
# * ``S (A x + B u) = S A x + (S B) u`` with ``S B`` formed once per step (per-vertex-free
#   product precomputed), all tiny matrix-vector products written as broadcast multiply-adds
#   so that XLA fuses a whole RK stage into a few loop fusions instead of batched ``dot``s.
# * The 8-rule blends are fused: Observer 2's ``W2`` and ``V2`` are blended in one pass
#   (a (8, n_xb + n_fa, n_y) stack), and the memberships are the outer product of the three
#   premise grades (rule ``p = 4 b1 + 2 b2 + b3`` is the C-order flattening of (b1, b2, b3))
#   instead of a gather.
# * The joint state is integrated as a pytree (no ravel / unravel per stage).
# No Python branching on traced values; static options only.
# --------------------------------------------------------------------------------------------


def _memberships(theta, box):
    """alpha_p = F_1(b1) F_2(b2) F_3(b3) as an outer product (no gather); sums to 1."""
    up = (theta - box.lower) / (box.upper - box.lower)
    g = jnp.stack([1.0 - up, up], axis=-1)            # (3, 2)
    return (g[0][:, None, None] * g[1][None, :, None] * g[2][None, None, :]).reshape(8)


def _blend(alpha, stacked):
    """``sum_p alpha_p X_p`` unrolled into multiply-adds (fuses; no dot, no reduce)."""
    return jnp.tensordot(alpha, stacked, axes=1)


def _matvec(M, v):
    """``M @ v`` for a tiny matrix, unrolled over columns (fuses; no dot, no reduce)."""
    return M @ v


def _sparse_A_times(A, x):
    """``A(theta) x`` using the fixed sparsity of :func:`eabs_jax.ts.state_matrix`."""
    return jnp.stack([A[0, 0] * x[0] + A[0, 1] * x[1],
                      A[1, 0] * x[0] + A[1, 1] * x[1] + A[1, 2] * x[2],
                      A[2, 3] * x[3],
                      A[3, 2] * x[2] + A[3, 3] * x[3]])


def _terms(xcheck, loop: Loop):
    theta = estimated_premises(xcheck, loop.params, loop.model.box, loop.config.factorization)
    return state_matrix(theta, loop.params, loop.config.factorization), _memberships(
        theta, loop.model.box)


def _rk4_tree(rhs, t, s, dt):
    """Classical RK4 on a pytree (same arithmetic per leaf as :func:`rk4_step`)."""
    tm = jax.tree_util.tree_map
    k1 = rhs(t, s)
    k2 = rhs(t + 0.5 * dt, tm(lambda a, b: a + 0.5 * dt * b, s, k1))
    k3 = rhs(t + 0.5 * dt, tm(lambda a, b: a + 0.5 * dt * b, s, k2))
    k4 = rhs(t + dt, tm(lambda a, b: a + dt * b, s, k3))
    return tm(lambda a, b1, b2, b3, b4: a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
              s, k1, k2, k3, k4)


def loop_step(state: LoopState, k, key, loop: Loop):
    """Advance one step ``k``; returns (new state, StepSignals at the step start).

    Optimised form of :func:`loop_step_reference` (see the block comment above): measurement,
    controller held over the step, joint RK4 of plant + Observer 1 + Observer 2 + reference
    filter, residual window.
    """
    return loop_step_with(state, k, key, loop, _rk4_tree)


def loop_step_with(state: LoopState, k, key, loop: Loop, integrate):
    """:func:`loop_step` with the one-step integrator ``integrate(rhs, t, s, dt) -> s_next``
    as a parameter (``rhs(t, s)`` on the joint pytree state); the benchmark swaps in diffrax."""
    p, gains, model, sc, cfg, dt = (loop.params, loop.gains, loop.model, loop.scenario,
                                    loop.config, loop.dt)
    n_x = model.C.shape[1]
    t = k * dt
    draw = jax.random.normal(jax.random.fold_in(key, k), (5,))
    tau = p.sigma_tau * sc.disturbance_scale * draw[0]
    noise = sc.noise_scale * _matvec(model.D[:, 1:], draw[1:])
    G0 = model.G[:, 0]
    SB = _matvec(gains.S, model.B[:, 0])                 # S B (n_xb,)
    W2V2 = jnp.concatenate([gains.W2, gains.V2], axis=1)  # fused Observer 2 blend
    n_xb = gains.W2.shape[1]
    H0 = model.H[0]

    def meas(xs, fs_t):
        return _matvec(model.C, xs) + G0 * fs_t + noise

    def residual(ys, xcheck):
        return ys - (_matvec(model.C, xcheck[:n_x]) + _matvec(model.G, xcheck[n_x:]))

    x = state.x
    latched = latch(sc.sensor, t, x[1], state.latched)
    fs = fault_signal(sc.sensor, t, true_value=x[1], latched=latched)
    y = meas(x, fs)
    Qy = _matvec(gains.Q, y)
    xcheck1 = state.z1 + Qy
    xcheck2 = state.z2 + Qy
    x_hat = xcheck2[:4] if cfg.ftc else y
    fa_comp = state.fa_hat if cfg.ftc else jnp.zeros_like(state.fa_hat)
    A_c, alpha_c = _terms(x_hat, loop)
    alpha_o1 = _memberships(estimated_premises(xcheck1, p, model.box, cfg.factorization),
                            model.box)
    v_hat = jnp.clip(x_hat[0], model.box.lower[0], model.box.upper[0])
    dv_hat = A_c[0, 0] * x_hat[0] + A_c[0, 1] * x_hat[1]
    slip_star = target_slip(cfg.reference, sc.target, v_hat, p, loop.peak_slip)
    Pa_star = clamp_force_target(v_hat, dv_hat, slip_star, p)
    x_r, dwm_r = reference_state(v_hat, slip_star, state.ref, Pa_star, sc.reference_bandwidth, p)
    feedback = jnp.sum(_blend(alpha_c, gains.K[:, 0, :]) * (x_hat - x_r))
    feedforward = -(A_c[3, 2] * x_r[2] + A_c[3, 3] * x_r[3] - dwm_r) / model.B[3, 0]
    u = saturate_current(feedback - jnp.sum(H0 * fa_comp) + feedforward, p)
    fa = fault_signal(sc.actuator, t, command=u)

    def rhs(tt, s):
        xs, z1, z2, fa_hat, ref = s
        fs_t = fault_signal(sc.sensor, tt, true_value=xs[1], latched=latched)
        fa_t = fault_signal(sc.actuator, tt, command=u)
        ys = meas(xs, fs_t)
        Qys = _matvec(gains.Q, ys)
        xc1 = z1 + Qys
        xc2 = z2 + Qys
        A1, a1 = _terms(xc1, loop)
        A2, a2 = _terms(xc2, loop)
        e1 = residual(ys, xc1)
        e2 = residual(ys, xc2)
        dz1 = (_matvec(gains.S, _sparse_A_times(A1, xc1[:n_x])) + SB * u
               + _matvec(_blend(a1, gains.W1), e1))
        gain2 = _matvec(_blend(a2, W2V2), e2)
        dz2 = (_matvec(gains.S, _sparse_A_times(A2, xc2[:n_x])) + SB * (u + jnp.sum(H0 * fa_hat))
               + gain2[:n_xb])
        dfa = gain2[n_xb:] + gains.rho * fa_hat
        dx = plant_rhs(tt, xs, u + jnp.sum(H0 * fa_t), p, tau, cfg.load_transfer)
        return dx, dz1, dz2, dfa, reference_filter_rhs(ref, Pa_star, sc.reference_bandwidth)

    s0 = (x, state.z1, state.z2, state.fa_hat, state.ref)
    x1, z1, z2, fa_hat, ref = integrate(rhs, t, s0, dt)
    active = x[0] > p.v_L
    stepped = (project_state(x1), z1, z2, fa_hat, ref)
    x1, z1, z2, fa_hat, ref = jax.tree_util.tree_map(
        lambda new, old: jnp.where(active, new, old), stepped, s0)

    energy = residual_energy(cfg.scheme, xcheck2[4:], state.fa_hat, residual(y, xcheck1),
                             residual(y, xcheck2))
    window, J = window_update(state.window, energy, k, dt, loop.evaluation.window, cfg.window,
                              active=active)

    true_theta = premises(x[0], x[1], p, p.nominal, cfg.factorization)
    raw_theta = premises(jnp.clip(xcheck2[0], 1e-3, None), xcheck2[1], p, p.nominal,
                         cfg.factorization)
    signals = StepSignals(
        t=t, x=x, y=y, xcheck1=xcheck1, xcheck2=xcheck2, fa_hat=state.fa_hat, fs=fs, fa=fa, u=u,
        x_r=x_r, J=J,
        alpha_plant=_memberships(jnp.clip(true_theta, model.box.lower, model.box.upper),
                                 model.box),
        alpha_obs1=alpha_o1, alpha_ctrl=alpha_c,
        premises_inside=inside_box(raw_theta, model.box, rtol=1e-9), active=active)
    return LoopState(x1, z1, z2, fa_hat, ref, latched, window), signals
