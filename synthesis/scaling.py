"""State / output / disturbance scaling and the scaled vertex data every theorem uses
(docs/method.md section 5).

The solver sees ``x_s = Tx x`` (default: Pa in kN, wm in units of 10 rad/s, which balances the
actuator block ``A34 ~ -A43 ~ 40``), ``y_s = Ty y`` (``Ty = Tx`` because ``C = I``), the sensor
fault in rad/s and the actuator fault in A unscaled, and a disturbance normalised to unit
level: ``w_d = Sw w_s`` with ``Sw = diag(sigma_tau, 1, 1, 1, 1)`` (the four noise channels of
``D`` are already unit-variance).  All ``eps`` values and H-infinity levels refer to these
scaled signals.  Gains are handed back in SI by :func:`unscale_gains`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from eabs_jax.gains import descriptor_matrices, output_equivalence
from eabs_jax.ts import ts_model

#: Default state scales (multiply SI values by these): v [m/s], w [rad/s], Pa [kN], wm [10 rad/s].
DEFAULT_STATE_SCALE = (1.0, 1.0, 1e-3, 1e-1)


@dataclass(frozen=True)
class Scaling:
    """Diagonal scalings ``x_s = Tx x``, ``y_s = Ty y``, ``f_s,s = Tfs f_s``, ``w_d = Sw w_s``."""

    Tx: np.ndarray
    Ty: np.ndarray
    Tfs: np.ndarray
    Tfa: np.ndarray
    Sw: np.ndarray

    @property
    def Txb(self) -> np.ndarray:
        """Scaling of the descriptor state ``xbar = [x; f_s]``."""
        n_x, n_fs = self.Tx.shape[0], self.Tfs.shape[0]
        out = np.zeros((n_x + n_fs, n_x + n_fs))
        out[:n_x, :n_x], out[n_x:, n_x:] = self.Tx, self.Tfs
        return out


@dataclass(frozen=True)
class ScaledModel:
    """Scaled vertex data: ``A (8,n,n)``, ``B, C, G, H, E, D`` and the descriptor matrices."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    G: np.ndarray
    H: np.ndarray
    E: np.ndarray
    D: np.ndarray
    S: np.ndarray
    Q: np.ndarray
    Tbar: np.ndarray
    Cbar: np.ndarray
    scaling: Scaling
    factorization: str
    S_si: np.ndarray
    Q_si: np.ndarray
    #: Gain rules: vertex ``i`` of ``A`` uses gain ``i % gain_rules`` (0: one gain per vertex).
    #: A polytope model (:func:`polytope_model`) stacks the 8 rule vertices of every corner.
    gain_rules: int = 0

    @property
    def n_rules(self) -> int:
        """Number of LMI vertices (rows of ``A``)."""
        return self.A.shape[0]

    @property
    def n_gains(self) -> int:
        """Number of distinct gain rules (8, also for a polytope model)."""
        return self.gain_rules or self.A.shape[0]

    def rule_of(self, vertex: int) -> int:
        """The gain rule vertex ``vertex`` uses."""
        return vertex % self.n_gains

    @property
    def Abar(self) -> np.ndarray:
        """``Abar_q = [A_q O]`` (section III-A), (8, n_x, n_xb)."""
        n_fs = self.G.shape[1]
        return np.concatenate([self.A, np.zeros(self.A.shape[:2] + (n_fs,))], axis=2)


def make_scaling(n_fs: int = 1, n_fa: int = 1, state_scale=DEFAULT_STATE_SCALE,
                 sigma_tau: float = 1.0, output_scale=None) -> Scaling:
    """``output_scale=None``: ``Ty = Tx`` (C = I)."""
    Tx = np.diag(np.asarray(state_scale, float))
    Ty = Tx.copy() if output_scale is None else np.diag(np.asarray(output_scale, float))
    Sw = np.eye(5)
    Sw[0, 0] = float(sigma_tau) if sigma_tau > 0 else 1.0
    return Scaling(Tx=Tx, Ty=Ty, Tfs=np.eye(n_fs), Tfa=np.eye(n_fa), Sw=Sw)


#: Slip-factorisation state scales: as the default, but v in cm/s.  There the wheel speed
#: enters the speed row (``A12 ~ 0.005 ... 7``) and the sensor-fault/wheel-speed separation
#: is observable only through it; with v in m/s the observer LMIs with the decay bound are
#: ill-conditioned (P eigenvalues 1 ... 1e5, Clarabel fails, SCS "inaccurate" above a decay of
#: 1.9 1/s), with v in cm/s they solve "optimal" at 2.6 1/s.  (Speed in units of 1/30 m/s,
#: the ``sqrt(A21/A12)`` balance, and 1/10 m/s stay inaccurate; 1/300 m/s works too.)
SLIP_STATE_SCALE = (1e2, 1.0, 1e-3, 1e-1)


def default_state_scale(params, factorization: str):
    """:data:`DEFAULT_STATE_SCALE` (paper) or :data:`SLIP_STATE_SCALE` (slip)."""
    return SLIP_STATE_SCALE if factorization == "slip" else DEFAULT_STATE_SCALE


def scaled_model(params, factorization: str = "paper", G=None, H=None,
                 state_scale=None, normalise_disturbance: bool = True,
                 output_scale=None) -> ScaledModel:
    """Vertex matrices of ``eabs_jax.ts.ts_model`` in the solver's scaled coordinates.

    ``S, Q`` come from :func:`eabs_jax.gains.output_equivalence` in SI and are transformed
    (``S_s = Txb S Tx^-1``, ``Q_s = Txb Q Ty^-1``), so ``S_s Tbar + Q_s Cbar_s = I`` still holds.
    """
    m = ts_model(params, factorization, G=G, H=H)
    if state_scale is None:
        state_scale = default_state_scale(params, factorization)
    A, B, C = (np.asarray(a, float) for a in (m.A, m.B, m.C))
    Gm, Hm, E, D = (np.asarray(a, float) for a in (m.G, m.H, m.E, m.D))
    sc = make_scaling(Gm.shape[1], Hm.shape[1], state_scale,
                      float(params.sigma_tau) if normalise_disturbance else 1.0, output_scale)
    Tx, Ty, Txb = sc.Tx, sc.Ty, sc.Txb
    iTx, iTy, iTxb = (np.linalg.inv(T) for T in (Tx, Ty, Txb))
    S_si, Q_si = output_equivalence(C, Gm)
    Cs, Gs = Ty @ C @ iTx, Ty @ Gm @ np.linalg.inv(sc.Tfs)
    Tbar, Cbar = descriptor_matrices(Cs, Gs)
    return ScaledModel(
        A=np.einsum("ij,qjk,kl->qil", Tx, A, iTx), B=Tx @ B,
        C=Cs, G=Gs, H=Hm @ np.linalg.inv(sc.Tfa), E=Tx @ E @ sc.Sw, D=Ty @ D @ sc.Sw,
        S=Txb @ S_si @ iTx, Q=Txb @ Q_si @ iTy, Tbar=Tbar, Cbar=Cbar, scaling=sc,
        factorization=factorization, S_si=np.asarray(S_si), Q_si=np.asarray(Q_si))


def unscale_observer(sc: Scaling, W_s, V_s=None):
    """SI gains ``W = Txb^-1 W_s Ty`` (rule axis first) and ``V = Tfa^-1 V_s Ty``."""
    W = np.einsum("ij,qjk,kl->qil", np.linalg.inv(sc.Txb), W_s, sc.Ty)
    if V_s is None:
        return W
    return W, np.einsum("ij,qjk,kl->qil", np.linalg.inv(sc.Tfa), V_s, sc.Ty)


def scale_observer(sc: Scaling, W, V=None):
    """Inverse of :func:`unscale_observer` (used by the certificate)."""
    W_s = np.einsum("ij,qjk,kl->qil", sc.Txb, np.asarray(W), np.linalg.inv(sc.Ty))
    if V is None:
        return W_s
    return W_s, np.einsum("ij,qjk,kl->qil", sc.Tfa, np.asarray(V), np.linalg.inv(sc.Ty))


def unscale_controller(sc: Scaling, K_s):
    """``u = K_s x_s = K_s Tx x``: SI gain ``K = K_s Tx`` (u is not scaled)."""
    return np.einsum("qij,jk->qik", K_s, sc.Tx)


def scale_controller(sc: Scaling, K):
    return np.einsum("qij,jk->qik", np.asarray(K), np.linalg.inv(sc.Tx))


#: Parameters a design polytope may span, with the functions of each that the state matrices
#: of eq. (11) are affine in: the mass as the wheel load (``n1 N1``, row 2: ``m``) and as the
#: aircraft's inertia (row 1: ``1/m``), the brake stiffness in ``A34`` (``c_b``).
POLYTOPE_FEATURES = {"m": (lambda m: m, lambda m: 1.0 / m), "c_b": (lambda c: c,)}
POLYTOPE_FIELDS = tuple(POLYTOPE_FEATURES)


def _check_ranges(ranges: dict) -> dict:
    for name, (low, high) in ranges.items():
        if name not in POLYTOPE_FEATURES:
            raise ValueError(f"polytope: unknown field {name!r}; choose from {POLYTOPE_FIELDS}")
        if not 0 < float(low) <= float(high):
            raise ValueError(f"polytope: {name} range must satisfy 0 < low <= high, got "
                             f"({low}, {high})")
    return {k: (float(lo), float(hi)) for k, (lo, hi) in ranges.items()}


def _features(values: dict, ranges: dict) -> np.ndarray:
    return np.array([1.0] + [f(values[k]) for k in ranges for f in POLYTOPE_FEATURES[k]])


def polytope_vertices(params, factorization: str, ranges: dict, **kwargs) -> np.ndarray:
    """Scaled vertex matrices ``(8 x 2^K, n, n)`` at every corner of the feature box.

    ``A_q = A0_q + sum_j phi_j X_jq`` with the features ``phi`` of :data:`POLYTOPE_FEATURES`
    (``m``, ``1/m``, ``c_b``: ``K`` of them): the coefficients are fitted from ``1 + 3F``
    models (``F`` fields at low, middle and high), the fit is checked on a model it never saw
    (``ValueError`` unless exact to rounding), and the corners are the products of every
    feature's extremes over its range.  The curve ``(m, 1/m)`` lies inside its rectangle, so
    the convex hull of the corners holds every model of the box.
    """
    ranges = _check_ranges(ranges)
    nominal = {k: float(getattr(params, k)) for k in ranges}
    points = [dict(nominal)]
    for k, (lo, hi) in ranges.items():
        points += [{**nominal, k: v} for v in (lo, 0.5 * (lo + hi), hi)]
    A_at = lambda v: scaled_model(params._replace(**v), factorization, **kwargs).A
    shape = A_at(points[0]).shape
    Phi = np.stack([_features(v, ranges) for v in points])
    Y = np.stack([A_at(v).ravel() for v in points])
    coef = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    probe = {k: lo + 0.37 * (hi - lo) for k, (lo, hi) in ranges.items()}
    error = np.max(np.abs(_features(probe, ranges) @ coef - A_at(probe).ravel()))
    if error > 1e-9 * max(1.0, np.max(np.abs(Y))):
        raise ValueError(f"polytope: the state matrices are not affine in the features of "
                         f"{tuple(ranges)} (fit error {error:.3g})")
    bounds = [(f(lo), f(hi)) for k, (lo, hi) in ranges.items() for f in POLYTOPE_FEATURES[k]]
    corners = np.array(np.meshgrid(*bounds, indexing="ij")).reshape(len(bounds), -1).T
    return np.concatenate([(np.r_[1.0, c] @ coef).reshape(shape) for c in corners])


def polytope_model(params, factorization: str = "paper", ranges: dict | None = None,
                   **kwargs) -> ScaledModel:
    """One ``ScaledModel`` whose vertices are the 8 rule vertices of every corner of the
    feature box of ``ranges = {field: (low, high)}`` (:func:`polytope_vertices`).

    LMIs that hold at every such vertex with one P and one gain per rule (``gain_rules = 8``)
    hold for every mass and brake stiffness in the box: each LMI is affine in ``A_q``, and
    ``A_q`` is affine in the features.  Scaling and the constant matrices are the nominal
    model's (they do not depend on ``m`` or ``c_b``).
    """
    nominal = scaled_model(params, factorization, **kwargs)
    if not ranges:
        return nominal
    A = polytope_vertices(params, factorization, ranges, **kwargs)
    return dataclasses.replace(nominal, A=A, gain_rules=nominal.n_rules)
