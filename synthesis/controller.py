"""Theorem 3, step 1 (Remark 6): state-feedback gains K_q with A_q + B K_q Hurwitz for all q.

docs/method.md sections 4-5: the speed state is not reachable from the motor current, so K acts on the
``[w, Pa, wm]`` subsystem only (zero speed column).  Dual (``Y = P^-1``) LMIs per vertex,
in the solver's scaled coordinates:

* ``Y = diag(y_v, Y_r) >= I`` (normalisation), ``Kb = [0, Kb_r]``, ``K_q = Kb_q Y^-1``;
* ``He(A_q Y + B Kb_q) <= -delta I``: one common quadratic Lyapunov function, full system;
* the pole region (disk ``|lambda| <= r``, decay ``alpha`` on the ``[w, Pa, wm]`` block);
* a gain bound ``[[mu I, Kb_r], [Kb_r', Y_r]] >= 0`` (``Kb_r Y_r^-1 Kb_r' <= mu``), and
  ``mu`` is minimised: the gentlest gains that achieve the decay.  Without a gain objective the
  solver returns some interior point of the region, which can be an aggressive, saturating
  controller (i_max = 30 A) that limit-cycles on the real plant.
"""
from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from synthesis.errors import SynthesisError
from synthesis.lmi_blocks import bmat, he, sym
from synthesis.region import Region, default_controller_region, dual_region, in_region
from synthesis.scaling import ScaledModel, unscale_controller
from synthesis.solve import SolveInfo, solve

NAME = "Theorem 3 (step 1, controller)"
#: Indices of the controlled subsystem [w, Pa, wm].
CONTROLLED = (1, 2, 3)


@dataclass
class ControllerResult:
    """SI gains ``K (8, n_u, n_x)``, the Lyapunov matrix (scaled) and the certificate data."""

    K: np.ndarray
    Y: np.ndarray
    region: Region
    gain_bound: float
    info: SolveInfo
    spectra: list
    lmi_max_eig: float
    ok: bool


def design_controller(M: ScaledModel, region: Region | None = None, decay: float | None = None,
                      delta: float = 1e-6, margin: float = 1e-8) -> ControllerResult:
    """Solve step 1 and re-check it in numpy (Hurwitz, region, Lyapunov margin)."""
    n = M.A.shape[1]
    n_u = M.B.shape[1]
    region = default_controller_region(M.A) if region is None else region
    if decay is not None:
        region = Region(region.radius, decay, region.exempt_fixed)
    r_idx = np.asarray(CONTROLLED)
    n_r = len(r_idx)
    y_v = cp.Variable(nonneg=True)
    Y_r = cp.Variable((n_r, n_r), symmetric=True)
    Y = bmat([[cp.reshape(y_v, (1, 1), order="C"), np.zeros((1, n_r))],
              [np.zeros((n_r, 1)), Y_r]])
    Kb_r = [cp.Variable((n_u, n_r)) for _ in range(M.n_gains)]
    mu = cp.Variable(nonneg=True)
    cons = [y_v >= 1.0, Y_r >> np.eye(n_r)]
    for K_r in Kb_r:
        cons.append(sym(bmat([[mu * np.eye(n_u), K_r], [K_r.T, Y_r]])) >> 0)
    for q in range(M.n_rules):
        K_r = Kb_r[M.rule_of(q)]
        Kb = cp.hstack([np.zeros((n_u, 1)), K_r])
        XY = M.A[q] @ Y + M.B @ Kb
        cons.append(sym(he(XY)) << -delta * np.eye(n))
        cons += dual_region(Y, XY, region, delta, decay_index=r_idx)
    problem = cp.Problem(cp.Minimize(mu), cons)
    info = solve(problem, NAME)
    Yv = np.asarray(Y.value)
    K_s = np.stack([np.hstack([np.zeros((n_u, 1)), K.value]) @ np.linalg.inv(Yv) for K in Kb_r])
    K_s[:, :, 0] = 0.0          # exactly zero speed column (it is zero up to round-off)
    return certify_controller(M, K_s, Yv, region, info, float(mu.value), margin)


def certify_controller(M: ScaledModel, K_s, Y, region: Region, info: SolveInfo, gain_bound,
                       margin: float) -> ControllerResult:
    """Independent numpy check: Y > 0, ``He((A_q + B K_q) Y) <= -margin``, Hurwitz, region,
    at every vertex of ``M`` (of a polytope model: every corner's, each with its rule's gain)."""
    spectra, worst = [], -np.inf
    ok = bool(np.min(np.linalg.eigvalsh(Y)) > 0)
    for q in range(M.n_rules):
        X = M.A[q] + M.B @ K_s[M.rule_of(q)]
        lam = np.linalg.eigvals(X)
        spectra.append(lam)
        worst = max(worst, float(np.max(np.linalg.eigvalsh(he(X @ Y)))))
        # with Y block-diagonal the decay LMI bounds exactly the [w, Pa, wm] block of X
        sub = np.linalg.eigvals(X[np.ix_(CONTROLLED, CONTROLLED)])
        ok &= bool(np.all(lam.real < 0)) and in_region(
            sub, region, tol=1e-4) and in_region(lam, Region(region.radius, 0.0), tol=1e-4)
    ok &= worst <= -margin
    result = ControllerResult(unscale_controller(M.scaling, K_s), Y, region, gain_bound, info,
                              spectra, worst, ok)
    if not ok:
        raise SynthesisError(NAME, f"certificate failed: largest eigenvalue of He((A_q + B K_q) Y)"
                                   f" = {worst:.3g}, spectra {[np.round(s, 3) for s in spectra]}")
    return result
