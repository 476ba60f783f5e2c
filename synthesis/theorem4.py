"""Theorem 4, LMIs (31)-(32): one-step design of K_q, W_q, V_q (typos fixed, docs/method.md §5).

For given ``(gamma, theta_1, theta_2)`` the conditions are jointly linear in
``Pb_d1 = P_d1^-1``, ``P_d2``, ``P_d3``, ``Kb_q``, ``Gb_q = [Wb_q; Vb_q]`` and ``eps_41``,
``eps_42``; ``eps_4 = eps_41 + eps_42`` is minimised.  The non-convex scalars are searched on a
log grid and every grid point's status and eps are reported.  Gains:
``K_q = Kb_q Pb_d1^-1``, ``[W_q; V_q] = P_d2^-1 Gb_q``.

Restrictions (docs/method.md §5), in the strongest form: the speed tracking error is eliminated.  With the
reference ``v_r = v_hat`` (docs/method.md §4), ``e_r,v = v - v_hat`` *is* the observer's speed error
``e_x,v``, so the tracking error is ``e_rr = [w, Pa, wm] - x_r,rr`` with
``d e_rr = (A_rr + B_r K_r) e_rr + N e_x + B_r H e_f + [E_r I] omega_breve``,
``N = [A_rv, -B_r K_r]`` on ``e_x = [e_v; e_x,rr]``; K has a zero speed column.  Posed with
the full 4-state ``e_r`` as printed, the uncontrollable speed mode (-0.005 1/s) coupled into the
wheel row by ``A21`` (up to ~500 1/s in scaled units) makes (31) numerically infeasible
(Clarabel fails at every grid point, SCS ends "inaccurate").  theta_1 has to be large
(:data:`DEFAULT_GRID`); with theta_1 <= 1 no grid point solves.  The e_x weight of the
decomposition (36) is ``Y_x = diag(y_v, P_d1,rr)`` (y_v a free scalar), so that the congruence
``diag(Pb_r, diag(1, Pb_r), I, I)`` keeps every block linear.  Pole regions: the controller
disk/decay (decay on [w, Pa, wm]) in the dual variables, the observer disk/decay in the
primal ones.
The certificate re-checks Theta_1, Theta_2 of (40)-(41), which (31)-(32) imply by congruence
and Schur complements, with the recovered gains, plus P > 0 and Hurwitz vertex matrices.

Numerics of the one-step solve (:func:`_solve_point`): eps_4 is a parameter lowered on a log
grid while the certificate passes (minimising it drives P to degenerate, as in Theorem 3, and
Clarabel stops with a numerical error), and the gain bound ``K_q Pb K_q' <= mu`` is minimised
(a gain-size objective; without it the solver returns an arbitrary, aggressive interior
controller).  Where the certificate fails on the solver's Lyapunov matrices, (40)-(41) are
re-solved for them at the one-step gains (:func:`solve_at_gains`) and certified again.  The
fixed-gain solve at the two-step Theorem 3 gains remains the fallback when no one-step point
certifies (``mode`` "at reference gains").
"""
from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import cvxpy as cp
import jax
import jax.numpy as jnp
import numpy as np

from synthesis.controller import CONTROLLED
from synthesis.errors import SynthesisError
from synthesis.lmi_blocks import (Thm4Data, _I_eps, blkdiag, bmat, he, sym, thm4_data,
                                  zeros)
from synthesis.region import (Region, default_controller_region, dual_region, fixed_subspace,
                              in_region, joint_region, observer_region, primal_region)
from synthesis.scaling import (ScaledModel, scale_controller, scale_observer,
                               unscale_controller, unscale_observer)
from synthesis.solve import solve

NAME = "Theorem 4"
TRACKED = (1, 2, 3)
#: Default scalar grid (gamma, theta_1, theta_2): 1 x 2 x 1 points, each with its eps_4
#: grid.  theta_1 must cover the observer-error coupling ``-B K e_x`` of the tracking error in (31): by the Schur complement
#: ``theta_1 P_d1 > (P_d1 B K)' (-He(P_d1 A_cl))^-1 (P_d1 B K)``, about ``|B K|^2 / decay``
#: ~ 1e2 ... 1e3 in scaled units (README, Theorem 4: which points certify).  theta_2 only scales
#: the free P_d3 (theta_2 P_d3 is the only way P_d3 enters (31)-(32)): one value suffices.
DEFAULT_GRID = {"gamma": (1.0,), "theta1": (1e2, 1e3), "theta2": (1.0,)}
#: On a polytope model (the rule vertices of every corner) the paper factorisation's one-step
#: solve fails numerically on the nominal eps_4 grid and solves only at a looser eps_4 and
#: other theta_1 (docs/results/synthesis.md): a wider theta_1 grid and an eps_4 grid started
#: POLYTOPE_EPS_FACTOR higher.
POLYTOPE_GRID = {"gamma": (1.0,), "theta1": (3e2, 1e3, 1e4), "theta2": (1.0,)}
POLYTOPE_EPS_FACTOR = 10.0


@dataclass
class Theorem4Result:
    """Best certified grid point: SI gains, scalars, eps_4 and the grid table."""

    K: np.ndarray
    W: np.ndarray
    V: np.ndarray
    scalars: dict
    eps: float
    lmi_margin: float
    grid: list = field(default_factory=list)   # one dict per grid point
    spectra: dict = field(default_factory=dict)
    time_s: float = 0.0
    status: str = ""                            # solver status at the chosen point
    outcome: str = "solved"                     # or "feasible_at_reference"


R_IDX = np.asarray(CONTROLLED)


def _scalar_block(y):
    """A scalar (number, cvxpy or JAX scalar) as a 1 x 1 block."""
    if isinstance(y, cp.Expression):
        return cp.reshape(y, (1, 1), order="C")
    return jnp.reshape(y, (1, 1)) if isinstance(y, jax.Array) else np.atleast_2d(y)


def reduced_blocks(d: Thm4Data):
    """``A_rr, A_rv, B_r, E_breve_r`` of the speed-eliminated tracking error."""
    A_rr = d.A[np.ix_(R_IDX, R_IDX)]
    A_rv = d.A[R_IDX, :1]
    B_r = d.B[R_IDX]
    E_r = d.Ebr[R_IDX][:, :d.Ebr.shape[1] - d.n_x]
    n_r = len(R_IDX)
    Ebr = np.hstack([E_r, np.eye(n_r)])        # omega_breve = [omega, omega_x,rr]
    return A_rr, A_rv, B_r, Ebr


def lmi1_reduced(d: Thm4Data, Pb, Kb, y_v, P3, gamma, th1, th2, eps41):
    """(31) for the speed-eliminated tracking error (variables Pb = Pb_d1,rr, Kb = K_r Pb)."""
    A_rr, A_rv, B_r, Ebr = reduced_blocks(d)
    n_r, n_x, n_fa = len(R_IDX), d.n_x, d.n_fa
    n_br = Ebr.shape[1]
    C = np.eye(n_r)                             # tracked output = e_rr
    D1 = np.hstack([d.D1[:, :d.D1.shape[1] - n_x], zeros(n_r, n_r)])
    N = bmat([[A_rv, -B_r @ Kb]])
    Z = zeros
    Yx = blkdiag(_scalar_block(y_v), Pb)
    r1 = [he(A_rr @ Pb + B_r @ Kb), N, B_r @ d.H, Ebr + Pb @ C.T @ D1, Pb @ C.T]
    r2 = [N.T, -th1 * Yx, Z(n_x, n_fa), Z(n_x, n_br), Z(n_x, n_r)]
    r3 = [(B_r @ d.H).T, Z(n_fa, n_x), -th2 * P3, Z(n_fa, n_br), Z(n_fa, n_r)]
    r4 = [r1[3].T, Z(n_br, n_x), Z(n_br, n_fa), -eps41 * np.eye(n_br) + D1.T @ D1, Z(n_br, n_r)]
    r5 = [r1[4].T, Z(n_r, n_x), Z(n_r, n_fa), Z(n_r, n_br), -np.eye(n_r) / (gamma + 1.0)]
    return sym(bmat([r1, r2, r3, r4, r5]))


def lmi2_reduced(d: Thm4Data, P2, Gb, P3, Pb, y_v, gamma, th1, th2, eps41, eps42):
    """(32) with the e_x weight ``theta_1 Y_x``: ``theta_1 y_v`` on the speed coordinate, the
    ``[w, Pa, wm]`` part by the Schur block ``-theta_1 Pb`` (Phi^2_33 of docs/method.md §5)."""
    n_x, n_fs, n_fa = d.n_x, d.n_fs, d.n_fa
    n_e, n_o, n_r = d.At.shape[0], d.Et.shape[1], len(R_IDX)
    speed = np.zeros((n_e, n_e))
    speed[0, 0] = 1.0
    PX = P2 @ d.At - Gb @ d.Ct
    top11 = (he(PX) + (1.0 + 1.0 / gamma) * d.Ghat.T @ d.Ghat + d.Ct.T @ d.Ct
             + blkdiag(zeros(n_x + n_fs, n_x + n_fs), th2 * P3) + th1 * y_v * speed)
    top12 = P2 @ d.Et - Gb @ d.Dt + d.Ghat.T @ d.D2eta + d.Ct.T @ d.Dt
    sel = np.zeros((n_e, n_r))
    sel[R_IDX, np.arange(n_r)] = 1.0
    top13 = th1 * sel
    r1 = [top11, top12, top13]
    r2 = [top12.T, -_I_eps(d, eps41, eps42) + d.Dt.T @ d.Dt, zeros(n_o, n_r)]
    r3 = [top13.T, zeros(n_r, n_o), -th1 * Pb]
    return sym(bmat([r1, r2, r3]))


def gain_bound(Kb, Pb, mu):
    """Gain-size objective (not a paper equation): ``[[mu I, Kb_q], [Kb_q', Pb]] >= 0``, i.e.
    ``K_q Pb K_q' <= mu`` (the bound of Theorem 3 step 1, :mod:`synthesis.controller`)."""
    n_u = Kb.shape[0]
    return sym(bmat([[mu * np.eye(n_u), Kb], [Kb.T, Pb]])) >> 0


def _solve_point(M: ScaledModel, data, gamma, th1, th2, eps4, region_c: Region,
                 region_o: Region, delta: float, p_min: float = 1.0):
    """(31)-(32) at every vertex with ``eps_4`` fixed (``eps_41`` free, ``eps_42 = eps_4 -
    eps_41 >= 0``), the pole regions and the gain bound ``mu`` minimised.

    Minimising eps_4 itself is ill-conditioned (as in Theorem 3: the infimum is approached with
    a degenerating P, Clarabel stops with a numerical error at every grid point), so eps_4 is a
    parameter lowered on a log grid by :func:`solve_theorem4`; the gain objective makes the
    controller the gentlest one the conditions admit (a feasibility point is an arbitrary,
    possibly saturating one).  ``Pb_d1 >= p_min I`` normalises the dual variables."""
    n_u, n_r = M.B.shape[1], len(R_IDX)
    n_e = data[0].At.shape[0]
    n_y = data[0].Ct.shape[0]
    n_fa = M.H.shape[1]
    Pb = cp.Variable((n_r, n_r), symmetric=True)
    y_v = cp.Variable(nonneg=True)
    P2 = cp.Variable((n_e, n_e), symmetric=True)
    P3 = cp.Variable((n_fa, n_fa), symmetric=True)
    eps41 = cp.Variable(nonneg=True)
    eps42 = eps4 - eps41
    mu = cp.Variable(nonneg=True)
    Kb = [cp.Variable((n_u, n_r)) for _ in range(M.n_gains)]   # one gain per rule, also
    Gb = [cp.Variable((n_e, n_y)) for _ in range(M.n_gains)]   # at every polytope corner
    cons = [Pb >> p_min * np.eye(n_r), P2 >> 1e-3 * np.eye(n_e), P3 >> 1e-3 * np.eye(n_fa),
            eps42 >= 0]
    V0, _ = fixed_subspace([d.At for d in data], data[0].Ct)
    for q, d in enumerate(data):
        K, G = Kb[M.rule_of(q)], Gb[M.rule_of(q)]
        L1 = lmi1_reduced(d, Pb, K, y_v, P3, gamma, th1, th2, eps41)
        L2 = lmi2_reduced(d, P2, G, P3, Pb, y_v, gamma, th1, th2, eps41, eps42)
        cons += [L1 << -delta * np.eye(L1.shape[0]), L2 << -delta * np.eye(L2.shape[0])]
        A_rr, _, B_r, _ = reduced_blocks(d)
        cons += dual_region(Pb, A_rr @ Pb + B_r @ K, region_c, delta)
        cons += primal_region(P2, P2 @ d.At - G @ d.Ct, region_o, delta, V0)
        if q < M.n_gains:                       # each rule's gain once
            cons.append(gain_bound(K, Pb, mu))
    problem = cp.Problem(cp.Minimize(mu), cons)
    info = solve(problem, NAME, raise_on_fail=False, fallback=False)
    if problem.status not in ("optimal", "optimal_inaccurate"):
        return None, info
    Pbv = np.asarray(Pb.value)
    K_r = np.stack([np.asarray(K.value) @ np.linalg.inv(Pbv) for K in Kb])
    K_s = np.concatenate([np.zeros((len(Kb), n_u, 1)), K_r], axis=2)
    P2v = np.asarray(P2.value)
    Gamma = np.stack([np.linalg.solve(P2v, G.value) for G in Gb])
    e41 = float(eps41.value)
    solution = dict(Pb=Pbv, y_v=float(y_v.value), P2=P2v, P3=np.atleast_2d(P3.value), K_s=K_s,
                    Gamma=Gamma, eps41=e41, eps42=float(eps4) - e41, gain_bound=float(mu.value))
    return solution, info


def theta1_reduced(d: Thm4Data, P1, K_r, y_v, P3, gamma, th1, th2, eps41):
    """Unreduced Theta_1 (before congruence and Schur) for the speed-eliminated error.

    Linear in ``P1, y_v, P3, eps41`` for a fixed gain (numpy or cvxpy variables)."""
    A_rr, A_rv, B_r, Ebr = reduced_blocks(d)
    n_r, n_x, n_fa = len(R_IDX), d.n_x, d.n_fa
    D1 = np.hstack([d.D1[:, :d.D1.shape[1] - n_x], zeros(n_r, n_r)])
    Acl = A_rr + B_r @ K_r
    N = np.hstack([A_rv, -B_r @ K_r])
    Yx = blkdiag(_scalar_block(y_v), P1)
    Z = zeros
    n_br = Ebr.shape[1]
    r1 = [he(P1 @ Acl) + (gamma + 1.0) * np.eye(n_r), P1 @ N, P1 @ B_r @ d.H, P1 @ Ebr + D1]
    r2 = [r1[1].T, -th1 * Yx, Z(n_x, n_fa), Z(n_x, n_br)]
    r3 = [r1[2].T, Z(n_fa, n_x), -th2 * P3, Z(n_fa, n_br)]
    r4 = [r1[3].T, Z(n_br, n_x), Z(n_br, n_fa), -eps41 * np.eye(n_br) + D1.T @ D1]
    return sym(bmat([r1, r2, r3, r4]))


def theta2_reduced(d: Thm4Data, P2, Gamma, P3, P1, y_v, gamma, th1, th2, eps41, eps42):
    """Unreduced Theta_2 with ``Ybar = diag(theta_1 Y_x, O, theta_2 P3)``."""
    n_fs = d.n_fs
    X = d.At - Gamma @ d.Ct
    Zm = d.Et - Gamma @ d.Dt
    Y = blkdiag(th1 * blkdiag(_scalar_block(y_v), P1), zeros(n_fs, n_fs), th2 * P3)
    t11 = he(P2 @ X) + (1.0 + 1.0 / gamma) * d.Ghat.T @ d.Ghat + d.Ct.T @ d.Ct + Y
    t12 = P2 @ Zm + d.Ghat.T @ d.D2eta + d.Ct.T @ d.Dt
    return sym(bmat([[t11, t12], [t12.T, -_I_eps(d, eps41, eps42) + d.Dt.T @ d.Dt]]))


def solve_at_gains(data, K_s, Gamma, gamma, th1, th2, delta: float = 1e-3,
                   p_min: float = 1.0):
    """Theta_1, Theta_2 of (40)-(41) at *fixed* gains (scaled ``K_s``, ``Gamma``, one per
    rule: vertex ``q`` uses ``q % len(K_s)``): an LMI in ``P_d1, P_d2, P_d3, y_v, eps_41,
    eps_42`` (``P >= p_min I``).

    A point found here satisfies (31)-(32) by the same congruence and Schur complements, so
    it shows that Theorem 4's conditions are feasible at known gains (e.g. the two-step
    Theorem 3 design) where the one-step solve fails numerically.

    eps_4 is minimised first.  That infimum is approached with degenerating Lyapunov matrices
    (as in :func:`_solve_point`), and whether Clarabel converges there or stops with a
    numerical error depends on the machine's floating point; on such a failure the same
    LMIs are solved as a feasibility problem (eps_4 free, no objective: Clarabel returns a
    well-centred point instead of the degenerate infimum).  Either solve's infeasibility
    certificate (status ``infeasible``) holds for every eps_4.  Returns ``(solution or None, SolveInfo)``, never
    raises on a solver failure (``info.status`` says why there is no point; ``info.attempts``
    lists both solves); the solution's ``"eps4_objective"`` says which solve produced it.
    """
    n_r, n_e, n_fa = len(R_IDX), data[0].At.shape[0], data[0].n_fa
    P1 = cp.Variable((n_r, n_r), symmetric=True)
    P2 = cp.Variable((n_e, n_e), symmetric=True)
    P3 = cp.Variable((n_fa, n_fa), symmetric=True)
    y_v, eps41, eps42 = (cp.Variable(nonneg=True) for _ in range(3))
    cons = [P1 >> p_min * np.eye(n_r), P2 >> p_min * np.eye(n_e), P3 >> p_min * np.eye(n_fa)]
    for q, d in enumerate(data):                 # vertex q uses rule gain q % len(K_s)
        r = q % len(K_s)
        T1 = theta1_reduced(d, P1, K_s[r][:, 1:], y_v, P3, gamma, th1, th2, eps41)
        T2 = theta2_reduced(d, P2, Gamma[r], P3, P1, y_v, gamma, th1, th2, eps41, eps42)
        cons += [T1 << -delta * np.eye(T1.shape[0]), T2 << -delta * np.eye(T2.shape[0])]
    attempts, t0 = [], time.perf_counter()
    for how, objective in (("minimised", eps41 + eps42), ("free (feasibility)", 0)):
        problem = cp.Problem(cp.Minimize(objective), cons)
        info = solve(problem, NAME + " (at fixed gains)", raise_on_fail=False, fallback=False)
        attempts += [(f"{solver}, eps_4 {how}", status) for solver, status in info.attempts]
        solved = problem.status in ("optimal", "optimal_inaccurate") and P1.value is not None
        if solved or info.status == "infeasible":
            break
    info.attempts, info.time_s = attempts, time.perf_counter() - t0
    if not solved:
        return None, info
    return dict(Pb=np.linalg.inv(P1.value), y_v=float(y_v.value), P2=np.asarray(P2.value),
                P3=np.atleast_2d(P3.value), K_s=np.asarray(K_s), Gamma=np.asarray(Gamma),
                eps41=float(eps41.value), eps42=float(eps42.value),
                eps4_objective=how), info


def certify_theorem4(M: ScaledModel, data, sol, gamma, th1, th2, region_c, region_o,
                     margin: float = 1e-7):
    """Independent check of Theta_1, Theta_2 and the vertex spectra; (margin, spectra, failures)."""
    failures, worst, spectra = [], -np.inf, {"controller": [], "observer": []}
    P1 = np.linalg.inv(sol["Pb"])
    for name, P in (("P_d1", P1), ("P_d2", sol["P2"]), ("P_d3", sol["P3"])):
        if np.min(np.linalg.eigvalsh((P + P.T) / 2)) <= 0:
            failures.append(f"{name} is not positive definite")
    if sol["y_v"] <= 0:
        failures.append("y_v is not positive")
    _, lambdas = fixed_subspace([d.At for d in data], data[0].Ct)
    for q, d in enumerate(data):
        K_s, G = sol["K_s"][M.rule_of(q)], sol["Gamma"][M.rule_of(q)]
        K_r = K_s[:, 1:]
        t1 = theta1_reduced(d, P1, K_r, sol["y_v"], sol["P3"], gamma, th1, th2, sol["eps41"])
        t2 = theta2_reduced(d, sol["P2"], G, sol["P3"], P1, sol["y_v"], gamma, th1, th2,
                            sol["eps41"], sol["eps42"])
        for block, T in (("Theta_1", t1), ("Theta_2", t2)):
            top = float(np.max(np.linalg.eigvalsh((T + T.T) / 2)))
            worst = max(worst, top)
            if top > -margin:
                failures.append(f"vertex {q}, {block}: largest eigenvalue {top:.3g} > -{margin:g}")
        lam_c = np.linalg.eigvals(d.A + d.B @ K_s)
        lam_o = np.linalg.eigvals(d.At - G @ d.Ct)
        spectra["controller"].append(lam_c)
        spectra["observer"].append(lam_o)
        if np.any(lam_c.real >= 0) or np.any(lam_o.real >= 0):
            failures.append(f"vertex {q}: closed-loop or observer matrix not Hurwitz")
        A_rr, _, B_r, _ = reduced_blocks(d)
        sub = np.linalg.eigvals(A_rr + B_r @ K_r)
        if not in_region(sub, region_c, tol=1e-4) or not in_region(lam_o, region_o, lambdas[q],
                                                                   tol=1e-4):
            failures.append(f"vertex {q}: spectrum outside the pole region")
    return -worst, spectra, failures


ONE_STEP, AT_REFERENCE = "one-step", "at reference gains"


def grid_outcome(table) -> str:
    """``"solved"`` (a certified one-step point), ``"feasible_at_reference"`` (no one-step
    point, but (31)-(32) certified at the reference gains), ``"infeasible"`` (the solver's
    infeasibility certificate at every one-step point) or ``"unsolved"`` (none of these)."""
    def certified(mode):
        return any(r["certified"] for r in table if r.get("mode", ONE_STEP) == mode)

    if certified(ONE_STEP):
        return "solved"
    if certified(AT_REFERENCE):
        return "feasible_at_reference"
    one_step = [r for r in table if r.get("mode", ONE_STEP) == ONE_STEP]
    return "infeasible" if all(r["status"] == "infeasible" for r in one_step) else "unsolved"


def _short(status: str) -> str:
    return "solver_error" if status.startswith("solver_error") else status


#: eps_4 grid (scaled units): lowered by EPS_STEP from EPS_START[factorisation] while the
#: certificate passes, at most EPS_TRIES points per (gamma, theta_1, theta_2).
EPS_START = {"paper": 1e8, "slip": 1e5}
EPS_STEP, EPS_TRIES = 10.0, 4


def _certified_point(M, data, scalars, solve_point, region_c, region_o):
    """Solve one point and certify it; where the certificate fails on the solver's Lyapunov
    matrices (round-off of ``K = Kb Pb^-1``, ``Gamma = P2^-1 Gb``), (40)-(41) are re-solved
    for the Lyapunov matrices at the same gains (:func:`solve_at_gains`, the gain-fixed step
    of an alternation over the bilinear coupling) and certified again.
    Returns ``(row fields, solution or None, spectra)``."""
    gamma, th1, th2 = scalars
    start = time.perf_counter()
    sol, info = solve_point()
    row = {"status": _short(info.status), "eps4": None, "certified": False,
           "lyapunov": "one-step"}
    spectra = None
    if sol is not None:
        row["eps4"] = sol["eps41"] + sol["eps42"]
        row["gain_bound"] = sol.get("gain_bound")
        margin, spectra, failures = certify_theorem4(M, data, sol, gamma, th1, th2,
                                                     region_c, region_o)
        if failures:
            again, _ = solve_at_gains(data, sol["K_s"], sol["Gamma"], gamma, th1, th2)
            if again is not None:
                m2, s2, f2 = certify_theorem4(M, data, again, gamma, th1, th2, region_c,
                                              region_o)
                if not f2:
                    sol, margin, spectra, failures = again, m2, s2, f2
                    row.update(lyapunov="re-solved at the one-step gains",
                               eps4=again["eps41"] + again["eps42"])
        row.update(certified=not failures, lmi_margin=margin, failures=failures[:3])
    row["solve_s"] = time.perf_counter() - start
    return row, (sol if row["certified"] else None), spectra


def _better(row, best) -> bool:
    """Least eps_4, then the smaller gain bound."""
    if best is None:
        return True
    key = lambda r: (round(np.log10(r["eps4"]), 6), r.get("gain_bound") or 0.0)
    return key(row) < key(best[0])


def _grid_pass(M, data, points, mode, solve_point, region_c, region_o, table,
               eps_grid=(None,)):
    """Solve and certify every grid point (and, for the one-step solve, every eps_4 of
    ``eps_grid`` from the largest down, until one fails); append the rows; the best certified
    point."""
    best = None
    for gamma, th1, th2 in points:
        for eps4 in eps_grid:
            row, sol, spectra = _certified_point(
                M, data, (gamma, th1, th2), lambda: solve_point(gamma, th1, th2, eps4),
                region_c, region_o)
            row = {"mode": mode, "gamma": gamma, "theta1": th1, "theta2": th2,
                   "eps4_grid": eps4, **row}
            table.append(row)
            if sol is None:
                break
            if _better(row, best):
                best = (row, sol, spectra)
    return best


def solve_theorem4(M: ScaledModel, rho: float = 1.0, grid: dict | None = None,
                   region_c: Region | None = None, region_o: Region | None = None,
                   delta: float = 1e-6, reference=None, eps_grid=None) -> Theorem4Result:
    """Grid search over (gamma, theta_1, theta_2) and eps_4; the certified point of least
    eps_4 (then least gain bound) wins.

    One-step solve first (:func:`_solve_point`, eps_4 lowered on ``eps_grid``, default
    ``EPS_START / EPS_STEP^k``).  If no point certifies and ``reference`` is given (a callable
    returning SI gains ``(K, W, V)``, e.g. the two-step Theorem 3 design), (40)-(41) are solved
    at those fixed gains over the same grid (:func:`solve_at_gains`): a certified point there
    shows that Theorem 4's conditions hold at the reference gains, which are then returned
    (``mode`` says which).  Raises ``SynthesisError`` (``outcome`` "infeasible" or
    "unsolved", the grid table in ``details``) when nothing certifies.

    On a polytope model (:func:`synthesis.scaling.polytope_model`) (31)-(32) are posed at the
    rule vertices of every corner with one gain per rule and one set of Lyapunov matrices,
    so the certificate holds on the whole box.
    """

    polytope = M.n_gains != M.n_rules
    if grid is None:
        grid = POLYTOPE_GRID if polytope else DEFAULT_GRID
    if eps_grid is None:
        start = EPS_START[M.factorization] * (POLYTOPE_EPS_FACTOR if polytope else 1.0)
        eps_grid = tuple(start / EPS_STEP**k for k in range(EPS_TRIES))
    data = [thm4_data(M, q, rho, TRACKED) for q in range(M.n_rules)]
    region_c = default_controller_region(M.A) if region_c is None else region_c
    region_o = joint_region(M, observer_region(M)) if region_o is None else region_o
    points = list(itertools.product(grid["gamma"], grid["theta1"], grid["theta2"]))
    table = []
    t0 = time.perf_counter()
    best = _grid_pass(M, data, points, ONE_STEP, lambda g, t1, t2, e: _solve_point(
        M, data, g, t1, t2, e, region_c, region_o, delta), region_c, region_o, table,
        tuple(eps_grid))
    if best is None and reference is not None:
        K_si, W_si, V_si = reference()
        K_s = scale_controller(M.scaling, K_si)
        Gamma = np.concatenate(scale_observer(M.scaling, W_si, V_si), axis=1)
        best = _grid_pass(M, data, points, AT_REFERENCE, lambda g, t1, t2, e: solve_at_gains(
            data, K_s, Gamma, g, t1, t2), region_c, region_o, table)
    if best is None:
        outcome = grid_outcome(table)
        verdict = ("shown infeasible: Clarabel returned an infeasibility certificate at every "
                   "grid point" if outcome == "infeasible" else
                   "neither solved nor shown infeasible: no grid point certified")
        points = [(r["mode"], r["gamma"], r["theta1"], r["theta2"], r["eps4_grid"],
                   r["status"]) for r in table]
        raise SynthesisError(NAME, f"{verdict}; grid (mode, gamma, theta1, theta2, eps4, "
                                   f"status): {points}", outcome=outcome, details=table)
    row, sol, spectra = best
    W_s, V_s = sol["Gamma"][:, :M.S.shape[0]], sol["Gamma"][:, M.S.shape[0]:]
    W, V = unscale_observer(M.scaling, W_s, V_s)
    return Theorem4Result(unscale_controller(M.scaling, sol["K_s"]), W, V,
                          {"gamma": row["gamma"], "theta1": row["theta1"],
                           "theta2": row["theta2"], "eps41": sol["eps41"],
                           "eps42": sol["eps42"], "mode": row["mode"],
                           "lyapunov": row["lyapunov"], "gain_bound": row.get("gain_bound")},
                          row["eps4"], row["lmi_margin"], table, spectra,
                          time.perf_counter() - t0, row["status"], grid_outcome(table))
