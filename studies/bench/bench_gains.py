"""Gains for the benchmark: the project's synthesis (Theorem 3, paper factorisation) when it is
importable, else an LQR stand-in of the same shapes (performance does not depend on the gain
values; the stand-in is recorded in bench.json so the numbers say what they ran)."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def _lqr(A, B, Q, R):
    import scipy.linalg as sl

    P = sl.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def standin_gains(params, factorization: str = "paper", rho: float = 1.0):
    """Per-vertex LQR (dual LQR for the observers, [w, Pa, wm] LQR for the controller)."""
    from eabs_jax.gains import GainSet, descriptor_matrices, output_equivalence
    from eabs_jax.ts import ts_model

    m = ts_model(params, factorization)
    A, B, C, G, H = (np.asarray(a) for a in (m.A, m.B, m.C, m.G, m.H))
    S, Q = output_equivalence(C, G)
    _, Cb = descriptor_matrices(C, G)
    meas = np.diag([1, 1, 1e6, 1]) * 1e-2
    W1, W2, V2, K = [], [], [], []
    for q in range(8):
        SA = S @ np.hstack([A[q], np.zeros((4, 1))])
        W1.append(_lqr(SA.T, Cb.T, np.eye(5) * 100, meas).T)
        At = np.block([[SA, S @ B @ H], [np.zeros((1, 5)), rho * np.eye(1)]])
        L2 = _lqr(At.T, np.hstack([Cb, np.zeros((4, 1))]).T, np.eye(6) * 100, meas).T
        W2.append(L2[:5])
        V2.append(L2[5:])
        Kr = -_lqr(A[q][1:, 1:], B[1:], np.diag([1, 1e-8, 1e-4]), np.eye(1))
        K.append(np.hstack([np.zeros((1, 1)), Kr]))
    return GainSet(*(jnp.asarray(a) for a in (S, Q, np.stack(W1), np.stack(W2), np.stack(V2),
                                              np.stack(K))), rho)


def bench_gains(params, source: str = "design"):
    """(gains, source) where source names what produced them.

    ``source="design"``: ``synthesis.design_gains(paper, theorem3)``, falling back to the
    stand-in (with the reason recorded) when synthesis is missing or fails;
    ``source="standin"``: the LQR stand-in directly (tests: fast, no LMI solve).
    """
    if source == "standin":
        return standin_gains(params), "standin_lqr"
    try:
        from synthesis import design_gains
    except ImportError:
        return standin_gains(params), "standin_lqr (synthesis.design_gains not importable)"
    try:
        result = design_gains(params, factorization="paper", design="theorem3", polytope=None)
    except Exception as err:  # noqa: BLE001 - record why, keep benchmarking
        return standin_gains(params), f"standin_lqr (design_gains failed: {err!r:.200})"
    return result.gains, "synthesis.design_gains(paper, theorem3)"


def save_gains(gains, path) -> None:
    np.savez(path, **{f: np.asarray(getattr(gains, f)) for f in gains._fields})


def load_gains(path):
    from eabs_jax.gains import GainSet

    data = np.load(path)
    return GainSet(*(jnp.asarray(data[f]) if f != "rho" else float(data[f])
                     for f in GainSet._fields))
