"""One bounded-real LMI design over all vertices, shared by Theorems 1, 2 and 3 (step 2).

Variables: ``P = diag(P_top, P_obs)`` (``P_top`` only for Theorem 3's tracking block; a full
``P_obs`` otherwise), ``Gbar_q = P_obs Gamma_q`` for every vertex, and ``eps`` when it is
minimised.  Constraints per vertex q: the reduced LMI (18)/(25)/(30) ``<= -delta I``, the pole
region on the observer block; normalisation ``P >= p_min I``.

Fixed modes (Theorems 1-2, paper factorisation): the wheel-speed mode ``-B_w/J_w`` with
eigenvector ``V0 = [-G; 1]`` is unobservable from e_y and immovable by any gain.  The LMI as
printed then needs ``V0' P V0 -> 0`` (the torque disturbance drives that mode, so the infimum
over P is not attained and interior-point solvers stop with a numerical error).  With
``project_fixed=True`` (default when ``n_top == 0``) the LMIs are posed on the observable part
``range(R)``, ``R`` the orthonormal complement of ``V0``: it is exact for the H-infinity level
(e_y does not see the V0 coordinate) and for stability (the full spectrum is the fixed mode
plus the spectrum on ``range(R)``); the gains are ``Gamma = R Gamma_R`` (``V0' Gamma = 0``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from synthesis.certificate import (Certificate, VertexReport, assemble, hinf_peak, lmi_max_eig,
                                   vertex_spectrum)
from synthesis.errors import SynthesisError
from synthesis.lmi_blocks import (ErrorSystem, blkdiag, brl_reduced, brl_unreduced, closed_loop,
                                  project, zeros)
from synthesis.region import (Region, check_fixed_modes, complement, fixed_subspace,
                             primal_region)
from synthesis.scaling import scale_observer
from synthesis.solve import SolveInfo, solve


@dataclass
class BRLDesign:
    """Solution in scaled coordinates: gains ``Gamma (8, n_obs, n_y)``, ``P``, ``eps``."""

    Gamma: np.ndarray
    P: np.ndarray
    eps: float
    info: SolveInfo
    fixed_modes: list = field(default_factory=list)
    fixed_basis: np.ndarray | None = None
    R: np.ndarray | None = None     # basis the LMIs were posed on (P is R' P_full R)


def feedthrough_floor(systems) -> float:
    """``max_q ||Dz||^2``: every eps of a bounded-real LMI must exceed it (Psi_22 < 0)."""
    return float(max(np.linalg.norm(s.Dz, 2) ** 2 for s in systems))


def design_brl(theorem: str, systems: list[ErrorSystem], eps: float | None, region: Region,
               n_top: int = 0, delta: float = 1e-6, p_min: float = 1e-3,
               eps_max: float | None = None, project_fixed: bool | None = None,
               eps_floor_factor: float = 10.0, fallback: bool = True,
               n_gains: int | None = None) -> BRLDesign:
    """Solve the reduced LMIs of ``systems`` (one per vertex) for ``P`` and ``Gbar_q``.

    ``eps=None`` minimises eps, bounded below by ``eps_floor_factor * max_q ||Dz||^2``.
    ``n_gains``: vertex ``i`` uses gain ``i % n_gains`` (a polytope of corner models, one gain
    per rule); default one gain per vertex.
    """
    floor = feedthrough_floor(systems)
    if eps is not None and eps <= floor:
        raise SynthesisError(theorem, f"eps = {eps:g} is not above the feedthrough floor "
                                      f"||D||^2 = {floor:g} (Psi_22 = -eps I + D'D < 0 impossible)")
    n = systems[0].A0.shape[0]
    n_obs, n_y = n - n_top, systems[0].Cm.shape[0]
    obs_A0 = [s.A0[n_top:, n_top:] for s in systems]
    obs_Cm = systems[0].Cm[:, n_top:]
    V0, lambdas = fixed_subspace(obs_A0, obs_Cm)
    reason = check_fixed_modes(theorem, region, lambdas)
    if reason:
        raise SynthesisError(theorem, reason)
    R = None
    if project_fixed is None:
        project_fixed = n_top == 0
    if project_fixed and V0.shape[1]:
        if n_top:
            raise ValueError("project_fixed needs n_top == 0")
        R = complement(V0)
        full_systems, systems = systems, [project(s, R) for s in systems]
        obs_Cm, n_obs, V0 = obs_Cm @ R, R.shape[1], np.zeros((R.shape[1], 0))
    P_obs = cp.Variable((n_obs, n_obs), symmetric=True)
    P_top = cp.Variable((n_top, n_top), symmetric=True) if n_top else None
    P = blkdiag(P_top, P_obs) if n_top else P_obs
    n_gains = n_gains or len(systems)
    Gb = [cp.Variable((n_obs, n_y)) for _ in range(n_gains)]
    e = cp.Variable(nonneg=True) if eps is None else eps
    cons = [P_obs >> p_min * np.eye(n_obs)]
    if n_top:
        cons.append(P_top >> p_min * np.eye(n_top))
    for i, s in enumerate(systems):
        G = Gb[i % n_gains]
        Gfull = cp.vstack([zeros(n_top, n_y), G]) if n_top else G
        L = brl_reduced(P, Gfull, s, e)
        cons.append(L << -delta * np.eye(L.shape[0]))
        PX = P_obs @ s.A0[n_top:, n_top:] - G @ obs_Cm
        cons += primal_region(P_obs, PX, region, delta, V0)
    if eps is None:
        # Minimising eps down to the feedthrough floor ||D||^2 degenerates P (weakly observable
        # modes are driven by the disturbance, their P-weight -> 0: infimum not attained); stop
        # at eps_floor_factor * floor, which keeps the problem well posed.
        cons.append(e >= eps_floor_factor * floor)
        if eps_max is not None:
            cons.append(e <= eps_max)
    prob = cp.Problem(cp.Minimize(e) if eps is None else cp.Minimize(0), cons)
    info = solve(prob, theorem, fallback=fallback)
    Pv = P.value if n_top else P_obs.value
    Pobs = P_obs.value
    Gamma = np.stack([np.linalg.solve(Pobs, G.value) for G in Gb])
    if R is not None:
        Gamma = np.einsum("ij,qjk->qik", R, Gamma)
        V0 = complement(R)
    eps_val = float(e.value) if eps is None else float(eps)
    return BRLDesign(Gamma, np.asarray(Pv), eps_val, info, lambdas, V0, R)


@dataclass
class ObserverResult:
    """SI gains (rule axis first), Lyapunov matrix (scaled coordinates), eps, certificate."""

    theorem: str
    W: np.ndarray
    V: np.ndarray | None
    P: np.ndarray
    eps: float
    region: Region
    info: SolveInfo
    certificate: Certificate
    fixed_modes: list
    R: np.ndarray | None = None


def certify_brl(theorem, systems, Gammas, P, eps, region, fixed_modes, margin, n_top=0,
                P_blocks=None, R=None) -> Certificate:
    """Unreduced LMI, Hurwitz / region, H-infinity sweep at every vertex (Theorems 1-3).

    Vertex ``q`` uses gain ``q % len(Gammas)`` (a polytope model: one gain per rule).
    With ``R`` (fixed modes projected out) the LMI is checked on the observable part
    ``project(s, R)`` with gains ``R' Gamma``, while spectra and H-infinity peaks use the full
    error system.
    """
    reports = []
    for q, s in enumerate(systems):
        G = Gammas[q % len(Gammas)]
        Gfull = np.vstack([np.zeros((n_top, G.shape[1])), G]) if n_top else G
        if R is not None:
            L = brl_unreduced(P, R.T @ Gfull, project(s, R), eps)
        else:
            L = brl_unreduced(P, Gfull, s, eps)
        X, Z, Cz, Dz = closed_loop(s, Gfull)
        max_re, slow, fast, _ = vertex_spectrum(X)
        _, _, _, ok = vertex_spectrum(X[n_top:, n_top:], region, fixed_modes[q])
        reports.append(VertexReport({"LMI": lmi_max_eig(L)}, max_re, slow, fast,
                                    hinf_peak(X, Z, Cz, Dz), ok))
    return assemble(theorem, P_blocks or [P], reports, margin, float(np.sqrt(eps)))


def split_gamma(Gamma, n_xb):
    """``Gamma_q = [W_q; V_q]`` split at the descriptor-state size ``n_xb``."""
    return Gamma[:, :n_xb, :], Gamma[:, n_xb:, :]


def certify_observer2(theorem, systems, M, W_si, V_si, P, eps, region, margin, n_top=0,
                      P_blocks=None, R=None) -> Certificate:
    W_s, V_s = scale_observer(M.scaling, W_si, V_si)
    Gammas = np.concatenate([W_s, V_s], axis=1)
    obs = [s.A0[n_top:, n_top:] for s in systems]
    _, fixed = fixed_subspace(obs, systems[0].Cm[:, n_top:])
    return certify_brl(theorem, systems, Gammas, P, eps, region, fixed, margin, n_top, P_blocks,
                       R)
