"""Theorem 1, LMI (18): Observer 1 gains ``W_q = P_a^-1 Wbar_q`` (sensor-fault isolation).

Per vertex q: ``[[He(P_a S Abar_q - Wbar_q Cbar) + Cbar'Cbar, Omega_q + Cbar'Dbar],
[*, -eps_1 I + Dbar'Dbar]] <= -delta I`` with ``Omega_q = [P_a S E - Wbar_q D, -P_a Q D,
P_a S, P_a S B H]`` (disturbance ``[omega, d omega, omega_xbar, f_a]``), plus the pole region on
``N_q = S Abar_q - W_q Cbar``.  eps_1 is given, or minimised when ``eps=None``.
"""
from __future__ import annotations

import numpy as np

from synthesis.certificate import DEFAULT_MARGIN, Certificate
from synthesis.lmi_blocks import thm1_system
from synthesis.observer_design import ObserverResult, certify_brl, design_brl
from synthesis.region import Region, fixed_subspace, observer_region_for
from synthesis.scaling import ScaledModel, scale_observer, unscale_observer

NAME = "Theorem 1"


def certify_theorem1(M: ScaledModel, W_si, P, eps, region, margin=DEFAULT_MARGIN,
                     R=None) -> Certificate:
    """Certificate of Theorem 1 from the SI gains (rescaled here, not taken from the solver)."""
    systems = [thm1_system(M, q) for q in range(M.n_rules)]
    _, fixed = fixed_subspace([s.A0 for s in systems], systems[0].Cm)
    return certify_brl(NAME, systems, scale_observer(M.scaling, W_si), P, eps, region, fixed,
                       margin, R=R)


def solve_theorem1(M: ScaledModel, eps: float | None = None, region: Region | None = None,
                   delta: float = 1e-6, p_min: float = 1e-3, margin: float = DEFAULT_MARGIN,
                   check: bool = True,
                   fallback: bool = True) -> ObserverResult:
    systems = [thm1_system(M, q) for q in range(M.n_rules)]
    region = (observer_region_for(M, [s.A0 for s in systems]) if region is None
              else region)
    d = design_brl(NAME, systems, eps, region, delta=delta, p_min=p_min, fallback=fallback,
                   n_gains=M.n_gains)
    W = unscale_observer(M.scaling, d.Gamma)
    cert = certify_theorem1(M, W, d.P, d.eps, region, margin, d.R)
    if check:
        cert.raise_if_failed()
    return ObserverResult(NAME, W, None, d.P, d.eps, region, d.info, cert, d.fixed_modes, d.R)
