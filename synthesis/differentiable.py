"""Differentiable observer synthesis: a barrier-regularised SDP whose solution is unique and
smooth in the LMI scalars, differentiated implicitly.

A feasibility problem has no derivative (its "solution" is whatever point the interior-point
method stops at), and a plain linear objective (``min tr P``) has a non-unique optimal face.
Here the bounded-real LMIs of Theorem 1 (18) or Theorem 2 (25) (the error systems of
:mod:`synthesis.lmi_blocks`, the same as :mod:`synthesis.observer_design`) are posed as the
strictly convex, smooth problem (the "analytic centre" form)::

    minimise  Phi(x; theta) = tr(P)/p_min + reg/p_min^2 sum_q ||Gbar_q||_F^2
                              - mu sum_i log det(-F_i(x; theta))

over ``x = (P, Gbar_1..8)``, with the constraint matrices ``F_i <= 0`` of the design:

    L_q(P, Gbar_q; eps) + delta I                       (18)/(25), every vertex q
    [[-r P, P X_q], [*, -r P]] + delta I                disk |lambda| <= r
    R'(He(P X_q) + 2 alpha P) R + delta I               decay (fixed modes exempt, R'P V0 = 0)
    p_min I - P                                         normalisation P >= p_min I

(``P X_q = P A0_q - Gbar_q Cm``; ``R'P V0 = 0`` is imposed by construction,
``P = V0 p0 V0' + R P_R R'``).  ``Phi`` is strictly convex on the interior of the LMI set and
bounded below, so its minimiser ``x*(theta)`` is unique, strictly feasible (every LMI holds
with a margin, so the independent certificate passes) and smooth in
``theta = (log eps, log r)``: ``dx*/dtheta = -(d2Phi/dx2)^-1 d2Phi/dx dtheta`` (implicit
function theorem on the stationarity condition, exact to Newton's tolerance).  ``mu -> 0``
recovers ``min tr P`` on the LMI set.  The minimiser is found by damped Newton from a
strictly feasible start: the previous solution (warm, a few steps), or a cvxpy + Clarabel
feasibility solve with a margin followed along the central path (``mu 10^k``, ``k = 4..0``:
from that start, damped Newton at the final ``mu`` alone needs O((Phi(x0) - Phi*) / mu)
steps, and for Theorem 2 stopped "inaccurate" after 200); if no feasible point exists the
scalars are infeasible and :class:`SynthesisError` is raised (the tuner rejects the step).
Gains are recomputed from ``x`` in JAX (``Gamma_q = P^-1 Gbar_q``, unscaled to SI), so the
chain rule reaches the simulation.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cvxpy as cp
import jax
import jax.numpy as jnp
import numpy as np

from synthesis.errors import SynthesisError
from synthesis.lmi_blocks import thm1_system, thm2_system
from synthesis.region import (Region, check_fixed_modes, complement, default_observer_region,
                              fixed_subspace)
from synthesis.scaling import ScaledModel

#: Scalars the layer differentiates in (log space), in this order.
SCALARS = ("eps", "radius")
THEOREMS = ("theorem1", "theorem2")


@dataclass(frozen=True)
class LayerSpec:
    """Static description of the regularised design.

    ``theorem``: ``theorem1`` (Observer 1, W1) or ``theorem2`` (Observer 2, W2/V2, f_a
    self-term ``rho``).  ``mu`` is the barrier weight, ``reg`` weighs the gain term,
    ``p_min`` the normalisation ``P >= p_min I``, ``decay`` the region's decay rate (1/s),
    ``delta`` the strictness margin of every LMI; ``continuation``: a cold solve follows the
    central path through the barrier weights ``mu 10^k``, ``k = continuation..0``.
    """

    theorem: str = "theorem2"
    rho: float = 1.0
    mu: float = 1e-2
    reg: float = 1e-6
    p_min: float = 1e-3
    decay: float = 10.0
    delta: float = 1e-6
    continuation: int = 4

    def validated(self) -> "LayerSpec":
        if self.theorem not in THEOREMS:
            raise ValueError(f"layer theorem must be one of {THEOREMS}, got {self.theorem!r}")
        for name in ("mu", "p_min", "delta"):
            if not getattr(self, name) > 0:
                raise ValueError(f"layer {name} must be > 0, got {getattr(self, name)}")
        if self.reg < 0 or self.decay < 0:
            raise ValueError("layer reg and decay must be >= 0")
        if not (isinstance(self.continuation, int) and self.continuation >= 0):
            raise ValueError(f"layer continuation must be an integer >= 0, got "
                             f"{self.continuation!r}")
        return self


@dataclass
class LayerSolution:
    """Solution at ``theta``: flat variables ``x``, ``dx/dtheta`` (n_x, 2), P, Gamma (scaled),
    SI gains, Newton's final decrement and iteration count."""

    theta: np.ndarray
    x: np.ndarray
    dx_dtheta: np.ndarray
    P: np.ndarray
    Gamma: np.ndarray
    W: np.ndarray
    V: np.ndarray | None
    status: str
    newton_decrement: float
    info: dict = field(default_factory=dict)

    @property
    def scalars(self) -> dict:
        return dict(zip(SCALARS, np.exp(self.theta).tolist()))


def _hsolve(H, b):
    """``H^-1 b`` with Jacobi equilibration (``D H D``, ``D = diag(H)^-1/2``): the same
    Newton step, computed without the rounding loss of variables on very different scales."""
    d = 1.0 / np.sqrt(np.maximum(np.abs(np.diagonal(H)), 1e-300))
    y = np.linalg.solve(d[:, None] * H * d[None, :], d[:, None] * b if b.ndim == 2 else d * b)
    return d[:, None] * y if b.ndim == 2 else d * y


def _interior(F0s, As, x) -> bool:
    """Every ``F0 + A x`` strictly negative definite (``x`` strictly feasible)."""
    return all(np.all(np.linalg.eigvalsh(-(F0 + A @ x)) > 0) for F0, A in zip(F0s, As))


def _sym_from_vec(v, n):
    iu = np.triu_indices(n)
    M = jnp.zeros((n, n), v.dtype).at[iu].set(v)
    return M + M.T - jnp.diag(jnp.diag(M))


class RegularisedObserverSDP:
    """The barrier-regularised SDP of one observer theorem on a :class:`ScaledModel`."""

    n_theta = len(SCALARS)

    def __init__(self, M: ScaledModel, spec: LayerSpec = LayerSpec()):
        self.M, self.spec = M, spec.validated()
        if spec.theorem == "theorem1":
            self.systems = [thm1_system(M, q) for q in range(M.n_rules)]
        else:
            self.systems = [thm2_system(M, q, spec.rho) for q in range(M.n_rules)]
        s0 = self.systems[0]
        self.n, self.n_y = s0.A0.shape[0], s0.Cm.shape[0]
        self.n_rules = len(self.systems)
        self.V0, self.fixed_modes = fixed_subspace([s.A0 for s in self.systems], s0.Cm)
        reason = check_fixed_modes(spec.theorem, Region(None, spec.decay), self.fixed_modes)
        if reason:
            raise SynthesisError(spec.theorem, reason)
        self.R = complement(self.V0)
        self.k0, self.kR = self.V0.shape[1], self.R.shape[1]
        self.n_P = self.k0 * (self.k0 + 1) // 2 + self.kR * (self.kR + 1) // 2
        self.n_x = self.n_P + self.n_rules * self.n * self.n_y
        self.floor = float(max(np.linalg.norm(s.Dz, 2) ** 2 for s in self.systems))
        self._fns = None
        self._stack = (np.stack([s.A0 for s in self.systems]), np.stack([s.E0 for s in self.systems]))
        for s in self.systems[1:]:
            for name in ("Cm", "Dm", "Cz", "Dz"):
                if not np.array_equal(getattr(s, name), getattr(s0, name)):
                    raise ValueError(f"vertex error systems differ in {name}")
        self.last: LayerSolution | None = None
        self._cache: dict = {}

    # ------------------------------------------------------------------ shared builder
    def _mats(self, P, Gs, eps, r, block):
        """Constraint matrices ``F_i`` (each must be <= 0); the same for cvxpy and JAX."""
        sp, n = self.spec, self.n
        out = []
        for s, G in zip(self.systems, Gs):
            PX = P @ s.A0 - G @ s.Cm
            t12 = P @ s.E0 - G @ s.Dm + s.Cz.T @ s.Dz
            n_w = s.E0.shape[1]
            L = block([[PX + PX.T + s.Cz.T @ s.Cz, t12],
                       [t12.T, -eps * np.eye(n_w) + s.Dz.T @ s.Dz]])
            out.append(L + sp.delta * np.eye(n + n_w))
            out.append(block([[-r * P, PX], [PX.T, -r * P]]) + sp.delta * np.eye(2 * n))
            if sp.decay > 0:
                R = self.R
                out.append(R.T @ (PX + PX.T + 2 * sp.decay * P) @ R + sp.delta * np.eye(self.kR))
        out.append(sp.p_min * np.eye(n) - P)
        return [0.5 * (F + F.T) for F in out]

    # ------------------------------------------------------------------ JAX side
    def unpack(self, x):
        k0, kR, n = self.k0, self.kR, self.n
        m0 = k0 * (k0 + 1) // 2
        P = (self.R @ _sym_from_vec(x[m0:self.n_P], kR) @ self.R.T)
        if k0:
            P = P + self.V0 @ _sym_from_vec(x[:m0], k0) @ self.V0.T
        G = x[self.n_P:].reshape(self.n_rules, n, self.n_y)
        return P, G

    def pack(self, P, G):
        m = [(self.V0.T @ P @ self.V0)[np.triu_indices(self.k0)]] if self.k0 else []
        m.append((self.R.T @ P @ self.R)[np.triu_indices(self.kR)])
        return np.concatenate(m + [np.asarray(G).ravel()])

    def constraint_mats(self, x, theta):
        P, G = self.unpack(x)
        return self._mats(P, list(G), jnp.exp(theta[0]), jnp.exp(theta[1]), jnp.block)

    def _vertex_mats(self, P, G, eps, r):
        """The vertex LMIs batched over q (vmap): (BRL, disk, decay) stacks."""
        sp, n = self.spec, self.n
        A0, E0 = self._stack

        def one(A0q, E0q, Gq):
            s = self.systems[0]
            PX = P @ A0q - Gq @ s.Cm
            t12 = P @ E0q - Gq @ s.Dm + s.Cz.T @ s.Dz
            n_w = E0q.shape[1]
            L = jnp.block([[PX + PX.T + s.Cz.T @ s.Cz, t12],
                           [t12.T, -eps * jnp.eye(n_w) + s.Dz.T @ s.Dz]]) + sp.delta * jnp.eye(n + n_w)
            D = jnp.block([[-r * P, PX], [PX.T, -r * P]]) + sp.delta * jnp.eye(2 * n)
            R = self.R
            Dc = R.T @ (PX + PX.T + 2 * sp.decay * P) @ R + sp.delta * jnp.eye(self.kR)
            sym = lambda F: 0.5 * (F + F.T)
            return sym(L), sym(D), sym(Dc)

        return jax.vmap(one)(A0, E0, G)

    def _families(self, x, theta):
        """Stacks ``F`` (k, m, m) of the constraint matrices (each must be negative definite)."""
        P, G = self.unpack(x)
        L, D, Dc = self._vertex_mats(P, G, jnp.exp(theta[0]), jnp.exp(theta[1]))
        fams = [L, D] + ([Dc] if self.spec.decay > 0 else [])
        return fams + [(self.spec.p_min * jnp.eye(self.n) - P)[None]]

    def _compiled(self):
        if self._fns is None:
            zero = jnp.zeros(self.n_x)
            fam0 = jax.jit(lambda th: self._families(zero, th))
            famA = jax.jit(lambda th: jax.jacfwd(self._families)(zero, th))
            dfam0 = jax.jit(jax.jacfwd(lambda th: self._families(zero, th)))
            dfamA = jax.jit(jax.jacfwd(lambda th: jax.jacfwd(self._families)(zero, th)))
            g0 = np.asarray(jax.grad(self._objective)(zero))
            H0 = np.asarray(jax.hessian(self._objective)(zero))
            self._fns = (fam0, famA, dfam0, dfamA, g0, H0)
        return self._fns

    def _objective(self, x):
        """The smooth part of Phi (quadratic in x)."""
        P, G = self.unpack(x)
        return jnp.trace(P) / self.spec.p_min + self.spec.reg / self.spec.p_min**2 * jnp.sum(G**2)

    def _affine(self, theta):
        """``F(x) = F0 + A x`` per family at ``theta`` (the LMIs are affine in x)."""
        fam0, famA = self._compiled()[:2]
        th = jnp.asarray(theta)
        return [np.asarray(F) for F in fam0(th)], [np.asarray(A) for A in famA(th)]

    def _barrier(self, x, F0s, As, order=2, mu=None):
        """Value, gradient and Hessian of Phi (value inf outside the interior) at barrier
        weight ``mu`` (default: the spec's)."""
        g0, H0 = self._compiled()[4:]
        mu = self.spec.mu if mu is None else mu
        val = float(g0 @ x + 0.5 * x @ H0 @ x)
        g = g0 + H0 @ x
        H = H0.copy()
        chols = []
        for F0, A in zip(F0s, As):
            S = -(F0 + A @ x)
            try:
                L = np.linalg.cholesky(S)
            except np.linalg.LinAlgError:
                return np.inf, None, None, None
            chols.append(L)
            val -= mu * 2.0 * float(np.sum(np.log(np.diagonal(L, axis1=1, axis2=2))))
            if order == 0:
                continue
            # T_j = L^-1 A_j L^-T; grad_j += mu tr(S^-1 A_j); hess_jk += mu <T_j, T_k>
            Am = np.moveaxis(A, -1, 1)                     # (k, n_x, m, m)
            Li = np.linalg.inv(L)[:, None]
            T = Li @ Am @ np.swapaxes(Li, -1, -2)
            g += mu * np.einsum("kjaa->j", T)
            Tf = np.moveaxis(T.reshape(T.shape[0], T.shape[1], -1), 1, 0).reshape(T.shape[1], -1)
            H += mu * (Tf @ Tf.T)                          # a BLAS product, not a naive einsum
        return val, g, H, chols

    def _cross(self, x, theta, F0s, As):
        """``d grad Phi / d theta`` (n_x, 2)."""
        dfam0, dfamA = self._compiled()[2:4]
        th = jnp.asarray(theta)
        dF0s, dAs = dfam0(th), dfamA(th)
        out = np.zeros((self.n_x, self.n_theta))
        for F0, A, dF0, dA in zip(F0s, As, dF0s, dAs):
            dF0, dA = np.asarray(dF0), np.asarray(dA)      # (k,m,m,2), (k,m,m,n_x,2)
            Si = np.linalg.inv(-(F0 + A @ x))
            dF = dF0 + np.einsum("kabjl,j->kabl", dA, x)
            # tr(S^-1 dA_j) + tr(S^-1 dF S^-1 A_j); contracted pairwise (BLAS), not naively
            SdS = np.einsum("kab,kbcl,kcd->kadl", Si, dF, Si, optimize=True)
            out += self.spec.mu * (np.einsum("kba,kabjl->jl", Si, dA, optimize=True)
                                   + np.einsum("kadl,kdaj->jl", SdS, A, optimize=True))
        return out

    # ------------------------------------------------------------------ feasible start
    def feasible_start(self, theta, margin: float = 1e-5) -> np.ndarray:
        """Strictly feasible ``x`` at ``theta`` from cvxpy + Clarabel (every ``F_i <= -margin I``)."""
        eps, r = np.exp(np.asarray(theta, float))
        n, n_y = self.n, self.n_y
        P = cp.Variable((n, n), symmetric=True)
        Gs = [cp.Variable((n, n_y)) for _ in range(self.n_rules)]
        cons = [F << -margin * np.eye(F.shape[0]) for F in self._mats(P, Gs, eps, r, cp.bmat)]
        if self.k0:
            cons.append(self.R.T @ P @ self.V0 == 0)
        prob = cp.Problem(cp.Minimize(0), cons)
        try:
            prob.solve(solver="CLARABEL")
            status = prob.status
        except cp.error.SolverError as err:
            status = f"solver_error ({err})"
        if status != "optimal" or P.value is None:
            raise SynthesisError(self.spec.theorem, f"no strictly feasible point at eps={eps:g}, "
                                                    f"r={r:g} (cvxpy/Clarabel status {status})")
        return self.pack(P.value, np.stack([G.value for G in Gs]))

    # ------------------------------------------------------------------ solve
    def solve(self, theta, x0=None, tol: float = 1e-18, max_iter: int = 200) -> LayerSolution:
        """Minimise ``Phi`` at ``theta = (log eps, log r)`` by damped Newton and differentiate."""
        theta = np.asarray(theta, float).reshape(len(SCALARS))
        eps, r = np.exp(theta)
        if not eps > self.floor:
            raise SynthesisError(self.spec.theorem, f"eps = {eps:g} is not above the "
                                                    f"feedthrough floor {self.floor:g}")
        F0s, As = self._affine(theta)
        warm = x0 is not None and _interior(F0s, As, np.asarray(x0))
        if not warm:
            x0 = self.feasible_start(theta)
        x = np.asarray(x0, float)
        # barrier continuation: damped Newton needs O((Phi(x0) - Phi*) / mu) steps from a
        # start far from the minimiser, so solve for mu_k = mu * 10^k, k = K..0, each from the
        # previous minimiser (a short central path); a warm start begins at the final mu
        stages = [self.spec.mu] if warm else [self.spec.mu * 10.0**k
                                               for k in range(self.spec.continuation, -1, -1)]
        iterations = []
        for k, mu in enumerate(stages):
            last = k == len(stages) - 1       # earlier stages only need to be near their minimiser
            x, f, g, H, dec, it = self._newton(x, F0s, As, mu, tol if last else 1e-8, max_iter)
            iterations.append(it)
        dx = -_hsolve(H, self._cross(x, theta, F0s, As))
        margin = min(float(np.linalg.eigvalsh(-(F0 + A @ x)).min()) for F0, A in zip(F0s, As))
        P, G = self.unpack(jnp.asarray(x))
        P, G = np.asarray(P), np.asarray(G)
        Gamma = np.stack([np.linalg.solve(P, Gq) for Gq in G])
        W, V = self.si_gains(jnp.asarray(x))
        status = "optimal" if dec < 1e-9 * max(1.0, abs(f)) else "inaccurate"
        return LayerSolution(theta, x, dx, P, Gamma, np.asarray(W),
                             None if V is None else np.asarray(V), status, dec,
                             {"iterations": int(sum(iterations)), "stages": iterations,
                              "potential": f, "min_margin": margin})

    def _newton(self, x, F0s, As, mu, tol, max_iter):
        """Damped Newton with Armijo backtracking on ``Phi`` at barrier weight ``mu``, full
        (feasible) steps in the quadratic region ``dec < 1e-2 mu``."""
        f, g, H, _ = self._barrier(x, F0s, As, mu=mu)
        dec, it, best, stalled = np.inf, 0, np.inf, 0
        for it in range(1, max_iter + 1):
            step = -_hsolve(H, g)
            dec = float(-g @ step)
            scale = max(1.0, abs(f))
            if dec < tol * scale:
                # the step is still taken: a small decrement bounds the error only in the
                # Hessian's norm, and a start this close (a warm start at the first-order
                # prediction) can lie along its flat directions
                if np.isfinite(self._barrier(x + step, F0s, As, order=0, mu=mu)[0]):
                    x = x + step
                    f, g, H, _ = self._barrier(x, F0s, As, mu=mu)
                break
            # at rounding level the decrement stops falling quadratically (Theorem 2: it sits
            # near 1e-16): stop after 3 steps that do not halve it
            stalled = stalled + 1 if dec > 0.5 * best and dec < 1e-12 * scale else 0
            best = min(best, dec)
            if stalled >= 3:
                break
            # Phi/mu is self-concordant: for lambda^2 = dec/mu < 1e-2 the full step stays
            # interior and converges quadratically, and near rounding level the Armijo test
            # compares values that differ in their last bits (it then failed and stopped
            # Newton early, leaving re-solves as far from x* as the rounding of Phi allows);
            # there only strict feasibility is required of a step
            quadratic = dec < 1e-2 * mu
            t = 1.0
            while t > 1e-14:
                fn = self._barrier(x + t * step, F0s, As, order=0, mu=mu)[0]
                if np.isfinite(fn) and (quadratic or fn <= f - 0.25 * t * dec):
                    break
                t *= 0.5
            else:
                break
            x = x + t * step
            f, g, H, _ = self._barrier(x, F0s, As, mu=mu)
        return x, f, g, H, dec, it

    def si_gains(self, x):
        """SI gains from the flat solution (JAX, differentiable): W (8, n_xb, n_y), V or None."""
        P, G = self.unpack(x)
        Gamma = jnp.linalg.solve(P[None], G)
        sc = self.M.scaling
        n_xb = self.M.S.shape[0]
        W = jnp.einsum("ij,qjk,kl->qil", np.linalg.inv(sc.Txb), Gamma[:, :n_xb, :], sc.Ty)
        if self.spec.theorem == "theorem1":
            return W, None
        V = jnp.einsum("ij,qjk,kl->qil", np.linalg.inv(sc.Tfa), Gamma[:, n_xb:, :], sc.Ty)
        return W, V

    # ------------------------------------------------------------------ the layer
    def warm_start(self, theta):
        """Start for a re-solve at ``theta`` after the last solution: its first-order
        prediction ``x* + dx*/dtheta (theta - theta_last)`` where that is strictly feasible,
        else ``x*`` itself (``solve`` falls back to a cold start if neither is)."""
        if self.last is None:
            return None
        theta = np.asarray(theta, float)
        guess = self.last.x + self.last.dx_dtheta @ (theta - self.last.theta)
        F0s, As = self._affine(theta)
        return guess if _interior(F0s, As, guess) else self.last.x

    def cached_solve(self, theta) -> LayerSolution:
        key = tuple(np.asarray(theta, float).tolist())
        if key not in self._cache:
            if len(self._cache) > 16:
                self._cache.clear()
            self._cache[key] = self.solve(theta, x0=self.warm_start(theta))
        self.last = self._cache[key]
        return self.last

    def layer(self):
        """``theta -> x*`` as a ``jax.custom_vjp`` (call outside ``jit``: the forward is a
        Newton solve on concrete values)."""
        sdp = self

        @jax.custom_vjp
        def f(theta):
            return jnp.asarray(sdp.cached_solve(np.asarray(theta)).x)

        def fwd(theta):
            sol = sdp.cached_solve(np.asarray(theta))
            return jnp.asarray(sol.x), jnp.asarray(sol.dx_dtheta)

        def bwd(dx, g):
            return (g @ dx,)

        f.defvjp(fwd, bwd)
        return f

    def gains_fn(self):
        """``theta -> (W, V)`` in SI, differentiable (the forward solves the SDP)."""
        layer = self.layer()
        return lambda theta: self.si_gains(layer(theta))


def default_theta(eps: float, region: Region | None = None) -> np.ndarray:
    """``(log eps, log r)`` from an eps and the default observer disk radius."""
    region = default_observer_region() if region is None else region
    return np.log([eps, region.radius])


def certify(sdp: RegularisedObserverSDP, sol: LayerSolution, margin: float = 1e-7):
    """Independent certificate of the layer's SI gains (:mod:`synthesis.certificate`, via the
    synthesis issue's ``certify_theorem1`` / ``certify_theorem2``), region = the layer's."""
    eps, r = np.exp(sol.theta)
    region = Region(radius=float(r), decay=sdp.spec.decay)
    if sdp.spec.theorem == "theorem1":
        from synthesis.theorem1 import certify_theorem1
        return certify_theorem1(sdp.M, sol.W, sol.P, float(eps), region, margin)
    from synthesis.theorem2 import certify_theorem2
    return certify_theorem2(sdp.M, sol.W, sol.V, sol.P, float(eps), region, sdp.spec.rho, margin)


class TunedObserver:
    """The layer as the tuner's :class:`eabs_jax.tuning.optimize.ScalarSynthesis`: the tuned
    subset ``names`` of the layer's scalars (:data:`SCALARS`, log space; the others stay at
    ``theta_full0``) -> a ``GainSet`` with the layer's gains in place of the base ones.

    ``check`` solves the SDP and runs the independent certificate; any failure (no strictly
    feasible point, eps at the floor, Newton inaccurate, certificate failed) is a reason string
    (the tuner then rejects the step), never an accepted step.
    """

    scalars = SCALARS

    def __init__(self, sdp, base_gains, names=None, theta_full0=None, margin: float = 1e-7):
        names = self.scalars if names is None else names
        unknown = [n for n in names if n not in self.scalars]
        if unknown or not names:
            raise ValueError(f"[lmi] tune: unknown scalar(s) {unknown or names}; choose from "
                             f"{self.scalars}")
        rho = self._layer_rho(sdp)
        if rho is not None and float(base_gains.rho) != rho:
            raise ValueError(f"layer rho {rho} differs from the gains' rho {base_gains.rho}")
        self.sdp, self.base, self.margin = sdp, base_gains, margin
        self.names = tuple(names)
        self.index = np.array([self.scalars.index(n) for n in self.names])
        self.theta_full0 = np.asarray(self._default_theta() if theta_full0 is None
                                      else theta_full0, float)
        self._gains = sdp.gains_fn()
        self._verdicts: dict = {}

    @property
    def observer(self) -> str:
        """The design whose gains the layer replaces (``[lmi] observer``)."""
        return self.sdp.spec.theorem

    @staticmethod
    def _layer_rho(sdp):
        """The f_a self-term the layer's gains are designed for (None: no V gain)."""
        return sdp.spec.rho if sdp.spec.theorem == "theorem2" else None

    @staticmethod
    def _default_theta():
        return default_theta(1.0)

    def _with_gains(self, gains):
        """The base ``GainSet`` with the layer's gains ``gains`` in place."""
        W, V = gains
        if self.sdp.spec.theorem == "theorem1":
            return self.base._replace(W1=W)
        return self.base._replace(W2=W, V2=V)

    def _failures(self, sol) -> list:
        """The independent certificate's failures at ``sol`` (empty: certified)."""
        cert = certify(self.sdp, sol, self.margin)
        return [] if cert.passed else list(cert.failures)

    def full(self, theta):
        """The full scalar vector (log) from the tuned subset (JAX, differentiable)."""
        return jnp.asarray(self.theta_full0).at[self.index].set(theta)

    def initial(self) -> np.ndarray:
        return self.theta_full0[self.index]

    def gains(self, theta):
        return self._with_gains(self._gains(self.full(theta)))

    def solution(self, theta) -> LayerSolution:
        return self.sdp.cached_solve(np.asarray(self.full(jnp.asarray(theta, float))))

    def check(self, theta) -> str | None:
        key = tuple(np.asarray(theta, float).tolist())
        if key not in self._verdicts:
            self._verdicts[key] = self._verdict(theta)
        return self._verdicts[key]

    def _verdict(self, theta) -> str | None:
        try:
            sol = self.solution(theta)
        except SynthesisError as err:
            return str(err)
        if sol.status != "optimal":
            return f"Newton {sol.status} (decrement {sol.newton_decrement:.3g})"
        failures = self._failures(sol)
        return f"certificate failed: {failures}" if failures else None

    def observer_result(self, theta):
        """The certified :class:`synthesis.observer_design.ObserverResult` at ``theta`` (for a
        ``DesignResult`` and its gains artifact)."""
        from synthesis.solve import SolveInfo
        from synthesis.observer_design import ObserverResult

        sol = self.solution(theta)
        cert = certify(self.sdp, sol, self.margin)
        eps, r = np.exp(sol.theta)
        info = SolveInfo(sol.status, "barrier-Newton (differentiable layer)", float("nan"),
                         float(sol.info["potential"]), [])
        name = "Theorem 1" if self.sdp.spec.theorem == "theorem1" else "Theorem 2"
        return ObserverResult(name, sol.W, sol.V, sol.P, float(eps),
                              Region(float(r), self.sdp.spec.decay), info, cert,
                              list(self.sdp.fixed_modes))
