"""Differentiable one-step Theorem 4: the barrier-regularised form of (31)-(32) (the one-step
problem of :func:`synthesis.theorem4._solve_point`), differentiated implicitly in
``theta = (log gamma, log theta_1, log theta_2, log eps_4)``.

As the Theorem 1/2 layer (:mod:`synthesis.differentiable`): a feasibility or linear-objective
SDP has no derivative, so the design is posed as the strictly convex problem::

    minimise  Phi(x; theta) = mu_K + c (tr Pb + tr P2 + tr P3 + y_v) + reg |x_gains|^2
                              - b sum_i log det(-F_i(x; theta))

over ``x = (Pb, y_v, P2, P3, eps_41, mu_K, Kb_q, Gb_q)`` with the constraint matrices of the
one-step solve (every ``F_i <= 0``): (31) and (32) at every vertex (speed-eliminated form,
``+ delta I``), the controller disk/decay (dual form in ``Pb``), the observer disk/decay
(primal form in ``P2``, fixed modes exempt, ``P2 = V0 p0 V0' + R P_R R'`` by construction),
the gain bound ``[[mu_K I, Kb_q], [Kb_q', Pb]] >= 0``, ``Pb >= p_min I``, ``P2, P3 >= 1e-3 I``,
``y_v, eps_41, eps_42 = eps_4 - eps_41 > 0``.  Its minimiser is unique, strictly feasible and
smooth in ``theta``; ``dx/dtheta = -(d2Phi/dx2)^-1 d2Phi/dx dtheta``.  Central-path
continuation from a cvxpy + Clarabel start and the rounding-level Newton stop are those of
:class:`synthesis.differentiable.RegularisedObserverSDP`.  Gains ``K_q = Kb_q Pb^-1`` (zero
speed column), ``[W_q; V_q] = P2^-1 Gb_q`` are recomputed in JAX and unscaled to SI.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from synthesis.differentiable import (LayerSolution, RegularisedObserverSDP, TunedObserver,
                                      _hsolve, _interior, _sym_from_vec)
from synthesis.errors import SynthesisError
from synthesis.lmi_blocks import thm4_data
from synthesis.region import (Region, complement, default_controller_region, fixed_subspace,
                              joint_region, observer_region)
from synthesis.scaling import ScaledModel
from synthesis.theorem4 import (R_IDX, TRACKED, certify_theorem4, lmi1_reduced, lmi2_reduced,
                                reduced_blocks, _solve_point)

#: Scalars of the Theorem 4 layer (log space), in this order.
SCALARS4 = ("gamma", "theta1", "theta2", "eps")
#: The one-step point of the ``paper`` factorisation (:func:`synthesis.theorem4.solve_theorem4`):
#: gamma, vartheta_1, vartheta_2, eps_4 (scaled).
PAPER_POINT = (1.0, 100.0, 1.0, 1e6)


@dataclass(frozen=True)
class Theorem4Spec:
    """Barrier weight ``mu``, trace weight ``c``, gain regulariser ``reg``, strictness
    ``delta``, normalisation ``p_min`` (``Pb >= p_min I``), continuation stages, f_a self-term
    ``rho`` and the regions (``None``: the defaults of :func:`synthesis.theorem4.solve_theorem4`
    with the controller decay ``controller_decay``)."""

    rho: float = 1.0
    mu: float = 1e-3
    c: float = 1e-3
    reg: float = 1e-12
    delta: float = 1e-6
    p_min: float = 1.0
    continuation: int = 4
    controller_decay: float = 20.0
    region_c: Region | None = None
    region_o: Region | None = None


class Theorem4SDP(RegularisedObserverSDP):
    """The barrier-regularised one-step Theorem 4 design on a :class:`ScaledModel`."""

    n_theta = len(SCALARS4)

    def __init__(self, M: ScaledModel, spec: Theorem4Spec = Theorem4Spec()):
        if M.n_gains != M.n_rules:
            raise ValueError("the differentiable Theorem 4 layer takes a model with one gain "
                             "per vertex, not a polytope model")
        self.M, self.spec = M, spec
        self.data = [thm4_data(M, q, spec.rho, TRACKED) for q in range(M.n_rules)]
        base_c = default_controller_region(M.A)
        self.region_c = spec.region_c or Region(base_c.radius, spec.controller_decay)
        self.region_o = spec.region_o or joint_region(M, observer_region(M))
        d0 = self.data[0]
        self.n_r, self.n_u = len(R_IDX), M.B.shape[1]
        self.n_e, self.n_y, self.n_fa = d0.At.shape[0], d0.Ct.shape[0], d0.n_fa
        self.n_rules = M.n_rules
        self.V0, self.fixed_modes = fixed_subspace([d.At for d in self.data], d0.Ct)
        self.R = complement(self.V0)
        self.k0, self.kR = self.V0.shape[1], self.R.shape[1]
        tri = lambda n: n * (n + 1) // 2
        sizes = [("Pb", tri(self.n_r)), ("y_v", 1), ("P2", tri(self.k0) + tri(self.kR)),
                 ("P3", tri(self.n_fa)), ("eps41", 1), ("mu", 1),
                 ("Kb", self.n_rules * self.n_u * self.n_r),
                 ("Gb", self.n_rules * self.n_e * self.n_y)]
        self.slices, start = {}, 0
        for name, size in sizes:
            self.slices[name] = slice(start, start + size)
            start += size
        self.n_x = start
        self._A = np.stack([d.A for d in self.data])
        self._At = np.stack([d.At for d in self.data])
        self._fns, self.last, self._cache = None, None, {}

    # ------------------------------------------------------------------ variables
    def unpack(self, x):
        """``(Pb, y_v, P2, P3, eps41, mu, Kb (q, n_u, n_r), Gb (q, n_e, n_y))``."""
        s = self.slices
        Pb = _sym_from_vec(x[s["Pb"]], self.n_r)
        m0 = self.k0 * (self.k0 + 1) // 2
        p2 = x[s["P2"]]
        P2 = self.R @ _sym_from_vec(p2[m0:], self.kR) @ self.R.T
        if self.k0:
            P2 = P2 + self.V0 @ _sym_from_vec(p2[:m0], self.k0) @ self.V0.T
        P3 = _sym_from_vec(x[s["P3"]], self.n_fa)
        Kb = x[s["Kb"]].reshape(self.n_rules, self.n_u, self.n_r)
        Gb = x[s["Gb"]].reshape(self.n_rules, self.n_e, self.n_y)
        return Pb, x[s["y_v"]][0], P2, P3, x[s["eps41"]][0], x[s["mu"]][0], Kb, Gb

    def pack(self, sol: dict, mu: float) -> np.ndarray:
        tri = lambda M: np.asarray(M)[np.triu_indices(M.shape[0])]
        Pb = np.asarray(sol["Pb"])
        P2 = np.asarray(sol["P2"])
        p2 = [tri(self.V0.T @ P2 @ self.V0)] if self.k0 else []
        p2.append(tri(self.R.T @ P2 @ self.R))
        Kb = np.einsum("qij,jk->qik", np.asarray(sol["K_s"])[:, :, 1:], Pb)
        Gb = np.einsum("ij,qjk->qik", P2, np.asarray(sol["Gamma"]))
        return np.concatenate([tri(Pb), [sol["y_v"]], *p2, tri(np.atleast_2d(sol["P3"])),
                               [sol["eps41"]], [mu], Kb.ravel(), Gb.ravel()])

    # ------------------------------------------------------------------ constraints
    def _families(self, x, theta):
        """Stacks of constraint matrices (each must be negative definite)."""
        sp = self.spec
        gamma, th1, th2, eps4 = (jnp.exp(theta[i]) for i in range(4))
        Pb, y_v, P2, P3, e41, mu, Kb, Gb = self.unpack(x)
        e42 = eps4 - e41
        d0, rc, ro = self.data[0], self.region_c, self.region_o
        R = self.R
        sym = lambda F: 0.5 * (F + F.T)
        eye = lambda n: jnp.eye(n) * sp.delta

        def one(A, At, K, G):
            d = d0._replace(A=A, At=At)
            L1 = lmi1_reduced(d, Pb, K, y_v, P3, gamma, th1, th2, e41)
            L2 = lmi2_reduced(d, P2, G, P3, Pb, y_v, gamma, th1, th2, e41, e42)
            A_rr, _, B_r, _ = reduced_blocks(d)
            XY = A_rr @ Pb + B_r @ K
            PX = P2 @ At - G @ d.Ct
            out = [sym(L1) + eye(L1.shape[0]), sym(L2) + eye(L2.shape[0])]
            if rc.radius is not None:
                out.append(sym(jnp.block([[-rc.radius * Pb, XY], [XY.T, -rc.radius * Pb]]))
                           + eye(2 * self.n_r))
            if rc.decay > 0:
                out.append(sym(XY + XY.T + 2 * rc.decay * Pb) + eye(self.n_r))
            if ro.radius is not None:
                out.append(sym(jnp.block([[-ro.radius * P2, PX], [PX.T, -ro.radius * P2]]))
                           + eye(2 * self.n_e))
            if ro.decay > 0:
                out.append(sym(R.T @ (PX + PX.T + 2 * ro.decay * P2) @ R) + eye(self.kR))
            out.append(-sym(jnp.block([[mu * jnp.eye(self.n_u), K], [K.T, Pb]])))
            return tuple(out)

        fams = list(jax.vmap(one)(jnp.asarray(self._A), jnp.asarray(self._At), Kb, Gb))
        scalars = jnp.stack([-y_v, -e41, -e42]).reshape(3, 1, 1)
        return fams + [(sp.p_min * jnp.eye(self.n_r) - Pb)[None],
                       (1e-3 * jnp.eye(self.n_e) - P2)[None],
                       (1e-3 * jnp.eye(self.n_fa) - P3)[None], scalars]

    def _objective(self, x):
        Pb, y_v, P2, P3, _, mu, Kb, Gb = self.unpack(x)
        sp = self.spec
        return (mu + sp.c * (jnp.trace(Pb) + jnp.trace(P2) + jnp.trace(P3) + y_v)
                + sp.reg * (jnp.sum(Kb ** 2) + jnp.sum(Gb ** 2)))

    # ------------------------------------------------------------------ feasible start
    def feasible_start(self, theta, margin: float = 1e-4) -> np.ndarray:
        """Strictly feasible ``x`` from the cvxpy one-step solve with a margin (``mu_K`` at
        twice its minimum plus one, so the gain bound holds strictly)."""
        gamma, th1, th2, eps4 = np.exp(np.asarray(theta, float))
        sol, info = _solve_point(self.M, self.data, gamma, th1, th2, eps4, self.region_c,
                                 self.region_o, margin, p_min=self.spec.p_min + margin)
        if sol is None:
            raise SynthesisError("Theorem 4", f"no strictly feasible point at gamma={gamma:g}, "
                                              f"theta1={th1:g}, theta2={th2:g}, eps4={eps4:g} "
                                              f"(cvxpy/Clarabel status {info.status})")
        return self.pack(sol, 2.0 * sol["gain_bound"] + 1.0)

    # ------------------------------------------------------------------ solve
    def solve(self, theta, x0=None, tol: float = 1e-18, max_iter: int = 200) -> LayerSolution:
        theta = np.asarray(theta, float).reshape(self.n_theta)
        F0s, As = self._affine(theta)
        warm = x0 is not None and _interior(F0s, As, np.asarray(x0))
        x = np.asarray(x0 if warm else self.feasible_start(theta), float)
        if not _interior(F0s, As, x):
            raise SynthesisError("Theorem 4", "the cvxpy start is not strictly feasible for "
                                              "the layer's constraints")
        stages = [self.spec.mu] if warm else [self.spec.mu * 10.0**k
                                               for k in range(self.spec.continuation, -1, -1)]
        iterations = []
        for k, mu in enumerate(stages):
            last = k == len(stages) - 1
            x, f, g, H, dec, it = self._newton(x, F0s, As, mu, tol if last else 1e-8, max_iter)
            iterations.append(it)
        dx = -_hsolve(H, self._cross(x, theta, F0s, As))
        margin = min(float(np.linalg.eigvalsh(-(F0 + A @ x)).min()) for F0, A in zip(F0s, As))
        K, W, V = (np.asarray(a) for a in self.si_gains(jnp.asarray(x)))
        status = "optimal" if dec < 1e-9 * max(1.0, abs(f)) else "inaccurate"
        sol = LayerSolution(theta, x, dx, None, None, W, V, status, dec,
                            {"iterations": int(sum(iterations)), "stages": iterations,
                             "potential": f, "min_margin": margin})
        sol.K = K
        return sol

    def scaled_solution(self, x) -> dict:
        """The solution in the format of :func:`synthesis.theorem4.certify_theorem4`."""
        Pb, y_v, P2, P3, e41, mu, Kb, Gb = (np.asarray(a) for a in self.unpack(jnp.asarray(x)))
        K_r = np.einsum("qij,jk->qik", Kb, np.linalg.inv(Pb))
        K_s = np.concatenate([np.zeros((self.n_rules, self.n_u, 1)), K_r], axis=2)
        Gamma = np.linalg.solve(P2[None], Gb)
        return dict(Pb=Pb, y_v=float(y_v), P2=P2, P3=np.atleast_2d(P3), K_s=K_s, Gamma=Gamma,
                    eps41=float(e41), gain_bound=float(mu))

    def si_gains(self, x):
        """SI gains ``(K, W, V)`` from the flat solution (JAX, differentiable)."""
        Pb, _, P2, _, _, _, Kb, Gb = self.unpack(x)
        sc = self.M.scaling
        K_r = jnp.einsum("qij,jk->qik", Kb, jnp.linalg.inv(Pb))
        K_s = jnp.concatenate([jnp.zeros((self.n_rules, self.n_u, 1)), K_r], axis=2)
        K = jnp.einsum("qij,jk->qik", K_s, sc.Tx)
        Gamma = jnp.linalg.solve(P2[None], Gb)
        n_xb = self.M.S.shape[0]
        W = jnp.einsum("ij,qjk,kl->qil", np.linalg.inv(sc.Txb), Gamma[:, :n_xb, :], sc.Ty)
        V = jnp.einsum("ij,qjk,kl->qil", np.linalg.inv(sc.Tfa), Gamma[:, n_xb:, :], sc.Ty)
        return K, W, V

    def gains_fn(self):
        """``theta -> (K, W, V)`` in SI, differentiable (the forward solves the SDP)."""
        layer = self.layer()
        return lambda theta: self.si_gains(layer(theta))


def certify_layer(sdp: Theorem4SDP, sol: LayerSolution, margin: float = 1e-7):
    """Independent certificate (:func:`synthesis.theorem4.certify_theorem4`) of a layer
    solution: ``(margin, spectra, failures)``."""
    gamma, th1, th2, eps4 = np.exp(sol.theta)
    s = sdp.scaled_solution(sol.x)
    s["eps42"] = float(eps4) - s["eps41"]
    return certify_theorem4(sdp.M, sdp.data, s, gamma, th1, th2, sdp.region_c, sdp.region_o,
                            margin)


def sub_model(M: ScaledModel, rules) -> ScaledModel:
    """``M`` restricted to the vertices ``rules`` (small problems for checks)."""
    return dataclasses.replace(M, A=np.asarray(M.A)[list(rules)])


class TunedTheorem4(TunedObserver):
    """The Theorem 4 layer as the tuner's scalar synthesis: the tuned subset ``names`` of
    :data:`SCALARS4` (log gamma, log vartheta_1, log vartheta_2, log eps_4 of (31)-(32); the
    others stay at ``theta_full0``) -> the base ``GainSet`` with the layer's controller ``K``
    and Observer 2 gains ``W2, V2``.  ``check`` rejects (reason string) an infeasible point, a
    Newton solve short of its optimum, or a solution failing the independent certificate of
    (40)-(41) and the pole regions (:func:`certify_layer`)."""

    scalars = SCALARS4
    observer = "theorem4"

    @staticmethod
    def _layer_rho(sdp):
        return sdp.spec.rho

    @staticmethod
    def _default_theta():
        return np.log(PAPER_POINT)

    def _with_gains(self, gains):
        K, W, V = gains
        return self.base._replace(K=K, W2=W, V2=V)

    def _failures(self, sol) -> list:
        _, _, failures = certify_layer(self.sdp, sol, self.margin)
        return list(failures)

    def theorem4_result(self, theta):
        """The certified :class:`synthesis.theorem4.Theorem4Result` at ``theta`` (for a
        ``DesignResult`` and its gains artifact)."""
        from synthesis.theorem4 import Theorem4Result

        sol = self.solution(theta)
        margin, spectra, failures = certify_layer(self.sdp, sol, self.margin)
        if failures:
            raise SynthesisError("Theorem 4", f"layer solution not certified: {failures}")
        gamma, th1, th2, eps4 = np.exp(sol.theta).tolist()
        s = self.sdp.scaled_solution(sol.x)
        scalars = {"gamma": gamma, "theta1": th1, "theta2": th2, "eps41": s["eps41"],
                   "eps42": eps4 - s["eps41"], "mode": "differentiable layer",
                   "lyapunov": "one-step", "gain_bound": s["gain_bound"]}
        return Theorem4Result(sol.K, sol.W, sol.V, scalars, eps4, float(margin), [], spectra,
                              0.0, sol.status, "solved")


def certify_gains(sdp: Theorem4SDP, K, W, V, gamma, th1, th2, margin: float = 1e-7):
    """Independent certificate of SI gains ``(K, W, V)`` alone (e.g. read from a file): (40)-(41)
    re-solved for the Lyapunov matrices at these gains (:func:`synthesis.theorem4.
    solve_at_gains`) and checked with the layer's regions by
    :func:`synthesis.theorem4.certify_theorem4`.  Returns ``(margin, failures)``."""
    from synthesis.scaling import scale_controller, scale_observer
    from synthesis.theorem4 import solve_at_gains

    M = sdp.M
    K_s = scale_controller(M.scaling, np.asarray(K))
    Gamma = np.concatenate(scale_observer(M.scaling, np.asarray(W), np.asarray(V)), axis=1)
    sol, info = solve_at_gains(sdp.data, K_s, Gamma, gamma, th1, th2)
    if sol is None:
        return float("-inf"), [f"(40)-(41) at the gains: no solution ({info.status})"]
    found, _, failures = certify_theorem4(M, sdp.data, sol, gamma, th1, th2, sdp.region_c,
                                          sdp.region_o, margin)
    return float(found), list(failures)
