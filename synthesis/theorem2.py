"""Theorem 2, LMI (25): Observer 2 (22) gains ``[W_q; V_q] = P_b^-1 [Wbar_q; Vbar_q]``.

(The paper's statement says "observer (13)"; the observer is (22), docs/method.md §5.)  Per vertex:
``[[He(P_b Atilde_q - Gbar_q Ctilde) + Ctilde'Ctilde, P_b Etilde - Gbar_q Dtilde +
Ctilde'Dtilde], [*, -eps_2 I + Dtilde'Dtilde]] <= -delta I``; the ``- Gbar_q Dtilde`` term
(dropped in the paper's Psi_12) follows from ``Z_q = Etilde - Gamma_q Dtilde`` of (24).
``rho`` is the f_a self-term: 1 as printed, 0 for ``fa_update="integral"``.
"""
from __future__ import annotations

from synthesis.certificate import DEFAULT_MARGIN, Certificate
from synthesis.lmi_blocks import thm2_system
from synthesis.observer_design import ObserverResult, certify_observer2, design_brl, split_gamma
from synthesis.region import Region, observer_region_for
from synthesis.scaling import ScaledModel, unscale_observer

NAME = "Theorem 2"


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
    d = design_brl(NAME, systems, eps, region, delta=delta, p_min=p_min, fallback=fallback,
                   n_gains=M.n_gains)
    W_s, V_s = split_gamma(d.Gamma, M.S.shape[0])
    W, V = unscale_observer(M.scaling, W_s, V_s)
    cert = certify_theorem2(M, W, V, d.P, d.eps, region, rho, margin, d.R)
    if check:
        cert.raise_if_failed()
    return ObserverResult(NAME, W, V, d.P, d.eps, region, d.info, cert, d.fixed_modes, d.R)
