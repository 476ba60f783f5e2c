"""Error systems and LMI blocks of Theorems 1-4, for numpy arrays and cvxpy expressions alike.

Every theorem's inequality is a bounded-real (H-infinity) inequality on an error system
``de = X e + Z w``, ``z = Cz e + Dz w`` with ``X = A0 - Gamma Cm``, ``Z = E0 - Gamma Dm``:

* Theorem 1 (16)/(18): e = e_xbar, w = [omega, d omega, omega_xbar, f_a], ``A0 = S Abar_q``,
  ``E0 = [S E, -Q D, S, S B H]``, ``Cm = Cz = Cbar``, ``Dm = Dz = Dbar = [D O O O]``.
* Theorem 2 (24)/(25): e = [e_xbar; e_f], w = [omega, d omega, omega_xbar, f_a, d f_a],
  ``A0 = Atilde_q = [[S Abar_q, S B H], [O, rho I]]``,
  ``E0 = Etilde = [[S E, -Q D, S, O, O], [O, O, O, -rho I, I]]`` (rho = 1 as printed).
* Theorem 3 (29)/(30): e = [e_r; e_xbar; e_f], w = [omega, omega_x, d omega, omega_xbar, f_a,
  d f_a], ``A0 = Ahat_q`` (with K_q fixed), ``Cm = Ccheck = [O Cbar O]``, performance
  ``q = [e_eta; e_y]`` with ``Chat = [[C_eta, Ghat], [O, Ctilde]]``.

The reduced LMI uses ``Gbar = P Gamma`` (Theorems 1-3): ``P X = P A0 - Gbar Cm``.  The paper
drops ``- Gbar Dm`` from Psi_12 of (25) and (30) (it keeps it in (18) as ``- W_q D``); it is
restored here (it follows from ``Z = E0 - Gamma Dm``).

Theorem 4 (31)-(32) has its own blocks below (:func:`thm4_lmi1`, :func:`thm4_lmi2`) and their
unreduced parents (:func:`thm4_theta1`, :func:`thm4_theta2`, the Theta_1, Theta_2 of (40)-(41)).
"""
from __future__ import annotations

from typing import NamedTuple

import cvxpy as cp
import jax
import jax.numpy as jnp
import numpy as np


def _is_expr(x) -> bool:
    return isinstance(x, cp.Expression)


def _is_jax(x) -> bool:
    return isinstance(x, jax.Array)


def bmat(rows):
    """``np.block``, ``cp.bmat`` or ``jnp.block``, whichever the blocks need."""
    if any(_is_expr(b) for row in rows for b in row):
        return cp.bmat(rows)
    if any(_is_jax(b) for row in rows for b in row):
        return jnp.block([[jnp.asarray(b) for b in row] for row in rows])
    return np.block(rows)


def he(X):
    """``X + X^T`` (the symmetric part times two)."""
    return X + X.T


def sym(M):
    """Exactly symmetric version of an (already symmetric by construction) block matrix."""
    return 0.5 * (M + M.T)


def zeros(r, c):
    return np.zeros((r, c))


def blkdiag(*blocks):
    """Block diagonal of numpy blocks or cvxpy expressions."""
    sizes = [b.shape for b in blocks]
    rows = []
    for i, b in enumerate(blocks):
        rows.append([b if i == j else zeros(sizes[i][0], sizes[j][1]) for j in range(len(blocks))])
    return bmat(rows)


class ErrorSystem(NamedTuple):
    """``X = A0 - Gamma Cm``, ``Z = E0 - Gamma Dm``, ``z = Cz e + Dz w`` for one vertex."""

    A0: np.ndarray
    E0: np.ndarray
    Cm: np.ndarray
    Dm: np.ndarray
    Cz: np.ndarray
    Dz: np.ndarray


def _dims(M):
    n_x, n_fs, n_fa = M.A.shape[1], M.G.shape[1], M.H.shape[1]
    return n_x, n_fs, n_fa, n_x + n_fs, M.C.shape[0], M.E.shape[1]


def thm1_system(M, q: int) -> ErrorSystem:
    """Error system (16) of Observer 1 (14)-(15) at vertex q (premises matched)."""
    n_x, _, n_fa, n_xb, n_y, n_w = _dims(M)
    SB_H = M.S @ M.B @ M.H
    E0 = np.hstack([M.S @ M.E, -M.Q @ M.D, M.S, SB_H])
    Dbar = np.hstack([M.D, zeros(n_y, n_w + n_x + n_fa)])
    return ErrorSystem(M.S @ M.Abar[q], E0, M.Cbar, Dbar, M.Cbar, Dbar)


def observer2_matrices(M, q: int, rho: float, with_omega_x: bool = False):
    """``Atilde_q``, ``Ctilde``, ``Etilde``, ``Dtilde`` of (24) (f_a self-term rho).

    ``with_omega_x`` inserts the (zero) omega_x column block after omega, i.e. the ordering
    of omega-hat in (29).
    """
    n_x, n_fs, n_fa, n_xb, n_y, n_w = _dims(M)
    SB_H = M.S @ M.B @ M.H
    At = np.block([[M.S @ M.Abar[q], SB_H], [zeros(n_fa, n_xb), rho * np.eye(n_fa)]])
    Ct = np.hstack([M.Cbar, zeros(n_y, n_fa)])
    cols_top = [M.S @ M.E] + ([zeros(n_xb, n_x)] if with_omega_x else []) + [
        -M.Q @ M.D, M.S, zeros(n_xb, n_fa), zeros(n_xb, n_fa)]
    cols_bot = [zeros(n_fa, n_w)] + ([zeros(n_fa, n_x)] if with_omega_x else []) + [
        zeros(n_fa, n_w), zeros(n_fa, n_x), -rho * np.eye(n_fa), np.eye(n_fa)]
    Et = np.block([cols_top, cols_bot])
    Dt = np.hstack([M.D, zeros(n_y, Et.shape[1] - n_w)])
    return At, Ct, Et, Dt


def thm2_system(M, q: int, rho: float) -> ErrorSystem:
    """Error system (24) of Observer 2 (22) at vertex q."""
    At, Ct, Et, Dt = observer2_matrices(M, q, rho)
    return ErrorSystem(At, Et, Ct, Dt, Ct, Dt)


def tracking_output(M, rows):
    """``C_eta`` (tracked rows of C), ``Ghat = G_eta That`` on e_xtilde, ``D_eta`` (29)."""
    n_x, n_fs, n_fa, n_xb, n_y, n_w = _dims(M)
    rows = list(rows)
    That = np.hstack([zeros(n_fs, n_x), np.eye(n_fs), zeros(n_fs, n_fa)])
    return M.C[rows], M.G[rows] @ That, M.D[rows]


def thm3_system(M, q: int, K_q, rho: float, rows=(1, 2, 3)) -> ErrorSystem:
    """Closed-loop tracking + estimation error system (29) with K_q fixed (Theorem 3, (30)).

    ``Ahat_q = [[A_q + B K_q, -B K_q Tbar, B H], [O, S Abar_q, S B H], [O, O, rho I]]``,
    ``Ehat`` as printed with its duplicated second row removed and the f_a column ``-rho``.
    """
    n_x, n_fs, n_fa, n_xb, n_y, n_w = _dims(M)
    At, Ct, Et, Dt = observer2_matrices(M, q, rho, with_omega_x=True)
    n_e, n_o = n_x + n_xb + n_fa, Et.shape[1]
    BK = M.B @ K_q
    A0 = np.block([[M.A[q] + BK, -BK @ M.Tbar, M.B @ M.H], [zeros(n_xb + n_fa, n_x), At]])
    E_top = np.hstack([M.E, np.eye(n_x), zeros(n_x, n_o - n_w - n_x)])
    E0 = np.vstack([E_top, Et])
    Cm = np.hstack([zeros(n_y, n_x), Ct])
    Dm = Dt
    C_eta, Ghat, D_eta = tracking_output(M, rows)
    Cz = np.block([[C_eta, Ghat], [zeros(n_y, n_x), Ct]])
    Dz = np.vstack([np.hstack([D_eta, zeros(len(list(rows)), n_o - n_w)]), Dt])
    assert A0.shape == (n_e, n_e)
    return ErrorSystem(A0, E0, Cm, Dm, Cz, Dz)


def brl_reduced(P, Gbar, sys: ErrorSystem, eps):
    """Reduced LMI (18)/(25)/(30): ``[[He(P A0 - Gbar Cm) + Cz'Cz, P E0 - Gbar Dm + Cz'Dz],
    [*, -eps I + Dz'Dz]]`` (Gbar = P Gamma)."""
    PX = P @ sys.A0 - Gbar @ sys.Cm
    PZ = P @ sys.E0 - Gbar @ sys.Dm
    n_w = sys.E0.shape[1]
    top = [he(PX) + sys.Cz.T @ sys.Cz, PZ + sys.Cz.T @ sys.Dz]
    bottom = [(PZ + sys.Cz.T @ sys.Dz).T, -eps * np.eye(n_w) + sys.Dz.T @ sys.Dz]
    return sym(bmat([top, bottom]))


def brl_unreduced(P, Gamma, sys: ErrorSystem, eps):
    """The inequality it came from (Lambda of (21)): bounded-real lemma on X, Z with P."""
    X = sys.A0 - Gamma @ sys.Cm
    Z = sys.E0 - Gamma @ sys.Dm
    n_w = Z.shape[1]
    top = np.hstack([P @ X + X.T @ P + sys.Cz.T @ sys.Cz, P @ Z + sys.Cz.T @ sys.Dz])
    bot = np.hstack([(P @ Z + sys.Cz.T @ sys.Dz).T, -eps * np.eye(n_w) + sys.Dz.T @ sys.Dz])
    return np.vstack([top, bot])


def project(sys: ErrorSystem, R) -> ErrorSystem:
    """The error system on ``range(R)`` (``R`` orthonormal, its complement unobservable and
    invariant for every gain): ``(R' A0 R, R' E0, Cm R, Dm, Cz R, Dz)``; gains ``R' Gamma``."""
    return ErrorSystem(R.T @ sys.A0 @ R, R.T @ sys.E0, sys.Cm @ R, sys.Dm, sys.Cz @ R, sys.Dz)


def closed_loop(sys: ErrorSystem, Gamma):
    """``(X, Z, Cz, Dz)`` of a vertex error system with the gains substituted."""
    return sys.A0 - Gamma @ sys.Cm, sys.E0 - Gamma @ sys.Dm, sys.Cz, sys.Dz


# --------------------------------------------------------------------------- Theorem 4
class Thm4Data(NamedTuple):
    """Constant matrices of (31)-(32) at one vertex (omega-hat ordering of (29))."""

    A: np.ndarray       # A_q (n_x, n_x)
    B: np.ndarray
    H: np.ndarray
    Ebr: np.ndarray     # E-breve = [E I]
    C_eta: np.ndarray   # tracked rows of C
    D1: np.ndarray      # D-breve_1 = [D_eta O] on omega-breve = [omega, omega_x]
    At: np.ndarray      # A-tilde_q
    Ct: np.ndarray      # C-tilde
    Et: np.ndarray      # E-tilde in omega-hat ordering
    Dt: np.ndarray      # D-tilde in omega-hat ordering
    Ghat: np.ndarray    # G-hat on e_xtilde
    D2eta: np.ndarray   # D-breve_2 of e_eta rows on omega-hat
    n_x: int
    n_fs: int
    n_fa: int


def thm4_data(M, q: int, rho: float, rows=(1, 2, 3)) -> Thm4Data:
    n_x, n_fs, n_fa, n_xb, n_y, n_w = _dims(M)
    At, Ct, Et, Dt = observer2_matrices(M, q, rho, with_omega_x=True)
    C_eta, Ghat, D_eta = tracking_output(M, rows)
    D1 = np.hstack([D_eta, zeros(D_eta.shape[0], n_x)])
    D2eta = np.hstack([D_eta, zeros(D_eta.shape[0], Et.shape[1] - n_w)])
    return Thm4Data(M.A[q], M.B, M.H, np.hstack([M.E, np.eye(n_x)]), C_eta, D1, At, Ct, Et, Dt,
                    Ghat, D2eta, n_x, n_fs, n_fa)


def _I_eps(d: Thm4Data, eps41, eps42):
    """``I_eps = diag(eps42 I, eps4 I)``: omega-breve = [omega, omega_x] gets eps42 here
    (eps41 in (31)), every other omega-hat entry the full eps4 = eps41 + eps42."""
    n_br = d.Ebr.shape[1]
    n_rest = d.Et.shape[1] - n_br
    if _is_expr(eps41) or _is_expr(eps42) or _is_jax(eps41) or _is_jax(eps42):
        return blkdiag(eps42 * np.eye(n_br), (eps41 + eps42) * np.eye(n_rest))
    return np.diag(np.r_[np.full(n_br, eps42), np.full(n_rest, eps41 + eps42)])


def thm4_lmi1(d: Thm4Data, Pb1, Kb, P3, gamma, th1, th2, eps41):
    """(31) with the typos fixed (docs/method.md §5): Phi_22 = -th1 Pb1, Phi_44 = -eps41 I + D1'D1,
    Phi_55 = -(gamma+1)^-1 I (Schur form of (gamma+1) Pb1 C' C Pb1 with Phi_15 = Pb1 C')."""
    n_x, n_fa = d.n_x, d.n_fa
    n_br, n_eta = d.Ebr.shape[1], d.C_eta.shape[0]
    BK = d.B @ Kb
    Z = zeros
    r1 = [he(d.A @ Pb1 + BK), -BK, d.B @ d.H, d.Ebr + Pb1 @ d.C_eta.T @ d.D1, Pb1 @ d.C_eta.T]
    r2 = [(-BK).T, -th1 * Pb1, Z(n_x, n_fa), Z(n_x, n_br), Z(n_x, n_eta)]
    r3 = [(d.B @ d.H).T, Z(n_fa, n_x), -th2 * P3, Z(n_fa, n_br), Z(n_fa, n_eta)]
    r4 = [r1[3].T, Z(n_br, n_x), Z(n_br, n_fa), -eps41 * np.eye(n_br) + d.D1.T @ d.D1,
          Z(n_br, n_eta)]
    r5 = [r1[4].T, Z(n_eta, n_x), Z(n_eta, n_fa), Z(n_eta, n_br), -np.eye(n_eta) / (gamma + 1.0)]
    return sym(bmat([r1, r2, r3, r4, r5]))


def thm4_lmi2(d: Thm4Data, P2, Gb, P3, Pb1, gamma, th1, th2, eps41, eps42):
    """(32): Psi^2_11 = He(P2 At - Gb Ct) + (1 + 1/gamma) Ghat'Ghat + Ct'Ct + diag(O, th2 P3),
    Phi^2_12 = P2 Et - Gb Dt + Ghat' D2eta + Ct' Dt, Phi^2_13 = [th1 I; O],
    Phi^2_22 = -I_eps + Dt'Dt, Phi^2_33 = -th1 Pb1 (Schur of th1 Tbar' Pb1^-1 Tbar).

    The paper's ``gamma^-1 Ghat'Ghat`` misses the ``|Ghat e|^2`` term of the expansion of
    ``|C e_r + Ghat e + D omega|^2``; the derivation gives ``(1 + 1/gamma)``.
    """
    n_x, n_fs, n_fa = d.n_x, d.n_fs, d.n_fa
    n_e, n_o = d.At.shape[0], d.Et.shape[1]
    P3_block = blkdiag(zeros(n_x + n_fs, n_x + n_fs), th2 * P3)
    PX = P2 @ d.At - Gb @ d.Ct
    top11 = he(PX) + (1.0 + 1.0 / gamma) * d.Ghat.T @ d.Ghat + d.Ct.T @ d.Ct + P3_block
    top12 = P2 @ d.Et - Gb @ d.Dt + d.Ghat.T @ d.D2eta + d.Ct.T @ d.Dt
    top13 = th1 * np.vstack([np.eye(n_x), zeros(n_fs + n_fa, n_x)])
    r1 = [top11, top12, top13]
    r2 = [top12.T, -_I_eps(d, eps41, eps42) + d.Dt.T @ d.Dt, zeros(n_o, n_x)]
    r3 = [top13.T, zeros(n_x, n_o), -th1 * Pb1]
    assert n_e == n_x + n_fs + n_fa
    return sym(bmat([r1, r2, r3]))


def thm4_theta1(d: Thm4Data, P1, K, P3, gamma, th1, th2, eps41):
    """Theta_1 of (40) (numpy): the inequality (31) comes from by congruence with
    ``U = diag(Pb1, Pb1, I, I)`` and a Schur complement."""
    n_x, n_fa = d.n_x, d.n_fa
    n_br = d.Ebr.shape[1]
    Acl = d.A + d.B @ K
    Z = zeros
    r1 = [P1 @ Acl + Acl.T @ P1 + (gamma + 1.0) * d.C_eta.T @ d.C_eta, -P1 @ d.B @ K,
          P1 @ d.B @ d.H, P1 @ d.Ebr + d.C_eta.T @ d.D1]
    r2 = [r1[1].T, -th1 * P1, Z(n_x, n_fa), Z(n_x, n_br)]
    r3 = [r1[2].T, Z(n_fa, n_x), -th2 * np.atleast_2d(P3), Z(n_fa, n_br)]
    r4 = [r1[3].T, Z(n_br, n_x), Z(n_br, n_fa), -eps41 * np.eye(n_br) + d.D1.T @ d.D1]
    return np.block([r1, r2, r3, r4])


def thm4_theta2(d: Thm4Data, P2, Gamma, P3, P1, gamma, th1, th2, eps41, eps42):
    """Theta_2 of (41) (numpy), with ``Ybar = diag(th1 P1, O, th2 P3)``."""
    n_x, n_fs = d.n_x, d.n_fs
    X = d.At - Gamma @ d.Ct
    Zm = d.Et - Gamma @ d.Dt
    Y = blkdiag(th1 * P1, zeros(n_fs, n_fs), th2 * np.atleast_2d(P3))
    t11 = P2 @ X + X.T @ P2 + (1.0 + 1.0 / gamma) * d.Ghat.T @ d.Ghat + d.Ct.T @ d.Ct + Y
    t12 = P2 @ Zm + d.Ghat.T @ d.D2eta + d.Ct.T @ d.Dt
    return np.block([[t11, t12], [t12.T, -_I_eps(d, eps41, eps42) + d.Dt.T @ d.Dt]])
