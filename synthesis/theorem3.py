"""Theorem 3, LMI (30): two-step design (Remark 6) of Observer 2 with the controller K fixed.

Step 1 (:mod:`synthesis.controller`) gives ``K_q``; step 2 solves, per vertex, the
bounded-real LMI of the joint tracking + estimation error system (29) with
``P_c = diag(P_c1, P_c2)`` and ``[W_q; V_q] = P_c2^-1 [Wbar_q; Vbar_q]`` (Remark 6 prints
``P_c2``; it must be the inverse, docs/method.md §5).  The performance output is ``q = [e_eta; e_y]``
with the tracked rows ``[w, Pa, wm]`` (speed is not controllable, docs/method.md §4-5), so eps_3 bounds
the gain from ``omega_hat`` (disturbance, premise mismatch, f_a and its rate) to the
tracking and output errors.  The pole region applies to the observer block (the fixed
wheel-speed mode of the paper factorisation exempt).
"""
from __future__ import annotations

import numpy as np

from synthesis.certificate import DEFAULT_MARGIN
from synthesis.errors import SynthesisError
from synthesis.lmi_blocks import ErrorSystem, thm3_system
from synthesis.observer_design import ObserverResult, certify_observer2, design_brl, split_gamma
from synthesis.region import Region, fixed_subspace, joint_region, observer_region_for
from synthesis.scaling import ScaledModel, scale_controller, unscale_observer

NAME = "Theorem 3"
TRACKED = (1, 2, 3)


def speed_reduced(sys: ErrorSystem, n_x: int) -> ErrorSystem:
    """Eliminate the speed tracking error: with ``v_r = v_hat`` (docs/method.md §4 reference),
    ``e_r,v = v - v_hat`` *is* the observer's speed error ``e_xbar,v``.

    ``e = Phi z`` with ``z = [e_r,(w,Pa,wm); e_tilde]`` and ``Phi`` copying ``e_xbar,v`` into
    ``e_r,v``; the reduced system is ``(Psi A0 Phi, Psi E0, Cm Phi, Dm, Cz Phi, Dz)`` with
    ``Psi`` dropping the ``e_r,v`` row.  Exact for this reference, and it removes the
    uncontrollable, nearly marginal speed mode (-0.005 1/s) that otherwise makes (30)
    numerically infeasible in the paper factorisation.
    """
    n = sys.A0.shape[0]
    Phi = np.zeros((n, n - 1))
    Phi[1:, :] = np.eye(n - 1)
    Phi[0, n_x - 1] = 1.0               # e_r,v <- e_xbar,v (first observer coordinate)
    Psi = np.eye(n)[1:]
    return ErrorSystem(Psi @ sys.A0 @ Phi, Psi @ sys.E0, sys.Cm @ Phi, sys.Dm, sys.Cz @ Phi,
                       sys.Dz)


def thm3_systems(M: ScaledModel, K_si, rho: float):
    K_s = scale_controller(M.scaling, K_si)
    n_x = M.A.shape[1]
    return [speed_reduced(thm3_system(M, q, K_s[M.rule_of(q)], rho, TRACKED), n_x)
            for q in range(M.n_rules)]


#: eps_3 search (scaled units): minimising eps directly is ill-conditioned (the infimum is
#: approached with a degenerating P, interior-point solvers stop "inaccurate"), so eps is
#: lowered on a log grid from EPS_START while the certificate still passes.
EPS_START, EPS_STEP, EPS_TRIES = 1e6, 10 ** 0.5, 9


def solve_theorem3(M: ScaledModel, K_si, rho: float = 1.0, eps: float | None = None,
                   region: Region | None = None, delta: float = 1e-6, p_min: float = 1e-3,
                   margin: float = DEFAULT_MARGIN, check: bool = True) -> ObserverResult:
    """Observer 2 gains for fixed SI controller gains ``K_si`` (8, n_u, n_x).

    ``eps=None``: the smallest certified eps on the log grid ``EPS_START / EPS_STEP^k``
    (each point one feasibility solve); ``info.attempts`` lists the grid that was tried.
    """
    systems = thm3_systems(M, K_si, rho)
    n_top = M.A.shape[1] - 1
    if region is None:
        region = joint_region(M, observer_region_for(M, [s.A0[n_top:, n_top:] for s in systems]))
    if eps is None:
        best, tried = None, []
        for k in range(EPS_TRIES):
            value = EPS_START / EPS_STEP**k
            try:
                result = _solve_at(M, systems, n_top, value, region, delta, p_min, margin,
                                   fallback=False)
            except SynthesisError as err:
                tried.append((value, f"failed: {err.reason}"))
                break
            tried.append((value, "certified" if result.certificate.passed else "not certified"))
            if not result.certificate.passed:
                break
            best = result
        if best is None:
            raise SynthesisError(NAME, f"no certified eps on the grid: {tried}")
        best.info.attempts = best.info.attempts + [("eps grid", tried)]
        return best
    result = _solve_at(M, systems, n_top, eps, region, delta, p_min, margin)
    if check:
        result.certificate.raise_if_failed()
    return result


def _solve_at(M, systems, n_top, eps, region, delta, p_min, margin,
              fallback: bool = True) -> ObserverResult:
    d = design_brl(NAME, systems, eps, region, n_top=n_top, delta=delta, p_min=p_min,
                   fallback=fallback, n_gains=M.n_gains)
    W_s, V_s = split_gamma(d.Gamma, M.S.shape[0])
    W, V = unscale_observer(M.scaling, W_s, V_s)
    P_blocks = [d.P[:n_top, :n_top], d.P[n_top:, n_top:]]
    cert = certify_observer2(NAME, systems, M, W, V, d.P, d.eps, region, margin, n_top=n_top,
                             P_blocks=P_blocks)
    return ObserverResult(NAME, W, V, d.P, d.eps, region, d.info, cert, d.fixed_modes, None)
