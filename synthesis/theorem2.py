"""Theorem 2, LMI (25): Observer 2 (22) gains ``[W_q; V_q] = P_b^-1 [Wbar_q; Vbar_q]``.

(The paper's statement says "observer (13)"; the observer is (22), SPEC 5.)  Per vertex:
``[[He(P_b Atilde_q - Gbar_q Ctilde) + Ctilde'Ctilde, P_b Etilde - Gbar_q Dtilde +
Ctilde'Dtilde], [*, -eps_2 I + Dtilde'Dtilde]] <= -delta I``; the ``- Gbar_q Dtilde`` term
(dropped in the paper's Psi_12) follows from ``Z_q = Etilde - Gamma_q Dtilde`` of (24).
``rho`` is the f_a self-term: 1 as printed, 0 for ``fa_update="integral"``.
"""
from __future__ import annotations

import numpy as np

from synthesis.certificate import DEFAULT_MARGIN, Certificate
from synthesis.lmi_blocks import thm2_system
from synthesis.observer_design import design_brl
from synthesis.region import Region, observer_region_for, fixed_subspace
from synthesis.scaling import ScaledModel, scale_observer, unscale_observer
from synthesis.theorem1 import ObserverResult, certify_brl

NAME = "Theorem 2"


def split_gamma(Gamma, n_xb):
    return Gamma[:, :n_xb, :], Gamma[:, n_xb:, :]


def certify_observer2(theorem, systems, M, W_si, V_si, P, eps, region, margin, n_top=0,
                      P_blocks=None, R=None) -> Certificate:
    W_s, V_s = scale_observer(M.scaling, W_si, V_si)
    Gammas = np.concatenate([W_s, V_s], axis=1)
    obs = [s.A0[n_top:, n_top:] for s in systems]
    _, fixed = fixed_subspace(obs, systems[0].Cm[:, n_top:])
    return certify_brl(theorem, systems, Gammas, P, eps, region, fixed, margin, n_top, P_blocks,
                       R)


def certify_theorem2(M, W_si, V_si, P, eps, region, rho, margin=DEFAULT_MARGIN, R=None):
    systems = [thm2_system(M, q, rho) for q in range(M.n_rules)]
    return certify_observer2(NAME, systems, M, W_si, V_si, P, eps, region, margin, R=R)


def solve_theorem2(M: ScaledModel, rho: float = 1.0, eps: float | None = None,
                   region: Region | None = None, delta: float = 1e-6, p_min: float = 1e-3,
                   margin: float = DEFAULT_MARGIN, check: bool = True,
                   fallback: bool = True) -> ObserverResult:
    systems = [thm2_system(M, q, rho) for q in range(M.n_rules)]
    region = (observer_region_for(M, [s.A0 for s in systems]) if region is None
              else region)
    d = design_brl(NAME, systems, eps, region, delta=delta, p_min=p_min, fallback=fallback)
    W_s, V_s = split_gamma(d.Gamma, M.S.shape[0])
    W, V = unscale_observer(M.scaling, W_s, V_s)
    cert = certify_theorem2(M, W, V, d.P, d.eps, region, rho, margin, d.R)
    if check:
        cert.raise_if_failed()
    return ObserverResult(NAME, W, V, d.P, d.eps, region, d.info, cert, d.fixed_modes, d.R)
