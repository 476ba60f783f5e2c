"""Certificate robustness in batch: the *fixed* synthesised P, eps and gains checked against
vertex matrices recomputed for perturbed parameters (jitted, vmapped ``eigvalsh``).

The vertex data are rebuilt in JAX from ``eabs_jax.ts.ts_model`` for each parameter sample
and put in the solver's scaled coordinates (``synthesis.scaling``: ``A_s = Tx A Tx^-1``,
``E_s = Tx E Sw``, ``D_s = Ty D Sw``, fixed S, Q); the LMIs are the *unreduced* bounded-real
inequalities the numpy certificate (``synthesis.certificate``) checks:

* Theorem 1 (16)/(18): ``X = S Abar_q - W_q Cbar``, ``Z = E0 - W_q Dbar``,
  ``L = [[P X + X'P + Cbar'Cbar, P Z + Cbar'Dbar], [*, -eps I + Dbar'Dbar]]``;
* Theorem 2 (24)/(25): the same on ``Atilde_q``, ``Etilde``, ``Ctilde``, ``Dtilde`` with
  ``Gamma_q = [W_q; V_q]``;
* optionally the pole-region disk ``[[-r P, P X], [X'P, -r P]]``.

When synthesis projected the fixed (unobservable, gain-independent) mode out, the LMIs are
posed on ``range(R)`` exactly as ``synthesis.lmi_blocks.project``: ``R'A0 R``, ``R'E0``,
``Cm R``, gains ``R' Gamma`` (the fixed direction ``[-G; 1]`` is structural, so the same ``R``
serves every parameter sample).

``L <= -margin`` with ``P > 0`` implies every vertex error matrix is Hurwitz (its top-left
block is ``He(P X) + Cz'Cz < 0``), so the largest eigenvalue alone is the verdict.

Parameter samples are dicts ``name -> (N,)`` over ``Params`` fields and ``nominal.B/C/D/E``
(the reported curve sets the premise box: ``mu in [mu_L, D]`` in the paper factorisation; a
runway with higher peak friction than the box is modelled by a larger D).
"""
from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.params import Params
from eabs_jax.ts import disturbance_matrices, input_matrix, ts_model

THEOREMS = ("theorem1", "theorem2")


class LMIData(NamedTuple):
    """One certified observer: Lyapunov matrix and eps (scaled coordinates), scaled gains."""

    theorem: str            # "theorem1" | "theorem2" (static)
    P: np.ndarray           # (n, n)
    eps: float
    Gamma: np.ndarray       # (8, n, n_y) scaled gains ([W; V] for Theorem 2)
    rho: float              # f_a self-term (Theorem 2)
    radius: float | None    # pole-region disk radius (None: not checked)
    R: np.ndarray | None = None  # basis the LMIs are posed on (fixed modes projected out)


class Scaling(NamedTuple):
    Tx: np.ndarray
    Ty: np.ndarray
    Sw: np.ndarray
    S: np.ndarray           # scaled S, Q (fixed: they depend on C, G only)
    Q: np.ndarray


def scaling_of(M) -> Scaling:
    """From a ``synthesis.scaling.ScaledModel``."""
    sc = M.scaling
    return Scaling(np.asarray(sc.Tx), np.asarray(sc.Ty), np.asarray(sc.Sw), np.asarray(M.S),
                   np.asarray(M.Q))


def lmi_data_from_observer(M, result, theorem: str, rho: float = 1.0,
                           check_region: bool = True) -> LMIData:
    """From ``synthesis.theorem1/2.ObserverResult`` (SI gains are rescaled here)."""
    from synthesis.scaling import scale_observer

    if theorem == "theorem1":
        Gamma = scale_observer(M.scaling, result.W)
    else:
        W_s, V_s = scale_observer(M.scaling, result.W, result.V)
        Gamma = np.concatenate([W_s, V_s], axis=1)
    radius = getattr(result.region, "radius", None) if check_region else None
    R = getattr(result, "R", None)
    return LMIData(theorem, np.asarray(result.P), float(result.eps), np.asarray(Gamma),
                   float(rho), radius, None if R is None else np.asarray(R))


def scaled_vertices(p: Params, sc: Scaling, factorization: str):
    """Scaled ``A (8,n,n), B, E, D, C, G, H`` of the T-S model at parameters ``p`` (JAX)."""
    A = ts_model(p, factorization).A
    iTx = jnp.linalg.inv(sc.Tx)
    E, D = disturbance_matrices(p)
    A_s = jnp.einsum("ij,qjk,kl->qil", sc.Tx, A, iTx)
    C = jnp.asarray(sc.Ty) @ jnp.eye(4) @ iTx
    G = jnp.asarray(sc.Ty) @ jnp.zeros((4, 1)).at[1, 0].set(1.0)
    return A_s, sc.Tx @ input_matrix(p), sc.Tx @ E @ sc.Sw, sc.Ty @ D @ sc.Sw, C, G, jnp.ones((1, 1))


def _brl(P, X, Z, Cz, Dz, eps):
    top = jnp.hstack([P @ X + X.T @ P + Cz.T @ Cz, P @ Z + Cz.T @ Dz])
    bot = jnp.hstack([(P @ Z + Cz.T @ Dz).T, -eps * jnp.eye(Z.shape[1]) + Dz.T @ Dz])
    L = jnp.vstack([top, bot])
    return 0.5 * (L + L.T)


def _lmis_at_vertex(d: LMIData, A_q, B, E, D, C, G, H, S, Q):
    n_x, n_fs, n_fa = 4, 1, 1
    n_xb, n_y, n_w = n_x + n_fs, C.shape[0], E.shape[1]
    Cbar = jnp.hstack([C, G])
    Abar = jnp.hstack([A_q, jnp.zeros((n_x, n_fs))])
    SBH = S @ B @ H
    if d.theorem == "theorem1":
        A0 = S @ Abar
        E0 = jnp.hstack([S @ E, -Q @ D, S, SBH])
        Cm = Cbar
        Dm = jnp.hstack([D, jnp.zeros((n_y, n_w + n_x + n_fa))])
    else:
        A0 = jnp.block([[S @ Abar, SBH], [jnp.zeros((n_fa, n_xb)), d.rho * jnp.eye(n_fa)]])
        Cm = jnp.hstack([Cbar, jnp.zeros((n_y, n_fa))])
        top = jnp.hstack([S @ E, -Q @ D, S, jnp.zeros((n_xb, n_fa)), jnp.zeros((n_xb, n_fa))])
        bot = jnp.hstack([jnp.zeros((n_fa, n_w)), jnp.zeros((n_fa, n_w)), jnp.zeros((n_fa, n_x)),
                          -d.rho * jnp.eye(n_fa), jnp.eye(n_fa)])
        E0 = jnp.vstack([top, bot])
        Dm = jnp.hstack([D, jnp.zeros((n_y, E0.shape[1] - n_w))])
    return A0, E0, Cm, Dm


def vertex_max_eigs(d: LMIData, p: Params, sc: Scaling, factorization: str):
    """(8, n_blocks) largest eigenvalue of each vertex LMI (BRL, and disk if ``radius``)."""
    A_s, B, E, D, C, G, H = scaled_vertices(p, sc, factorization)
    S, Q, P = jnp.asarray(sc.S), jnp.asarray(sc.Q), jnp.asarray(d.P)

    def one(A_q, Gamma_q):
        A0, E0, Cm, Dm = _lmis_at_vertex(d, A_q, B, E, D, C, G, H, S, Q)
        if d.R is not None:  # synthesis.lmi_blocks.project: the observable part range(R)
            R = jnp.asarray(d.R)
            A0, E0, Cm, Gamma_q = R.T @ A0 @ R, R.T @ E0, Cm @ R, R.T @ Gamma_q
        X = A0 - Gamma_q @ Cm
        Z = E0 - Gamma_q @ Dm
        blocks = [jnp.linalg.eigvalsh(_brl(P, X, Z, Cm, Dm, d.eps))[-1]]
        if d.radius is not None:
            PX = P @ X
            disk = jnp.block([[-d.radius * P, PX], [PX.T, -d.radius * P]])
            blocks.append(jnp.linalg.eigvalsh(0.5 * (disk + disk.T))[-1])
        return jnp.stack(blocks)

    return jax.vmap(one)(A_s, jnp.asarray(d.Gamma))


PARAM_FIELDS = tuple(Params._fields)


def perturbed(base: Params, values: dict) -> Params:
    """``base`` with ``Params`` fields and ``nominal.<coef>`` replaced (JAX, differentiable)."""
    fields = {k: v for k, v in values.items() if not k.startswith("nominal.")}
    unknown = [k for k in fields if k not in PARAM_FIELDS]
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} for the certificate check")
    p = base._replace(**fields)
    curve = {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("nominal.")}
    if curve:
        p = p._replace(nominal=p.nominal._replace(**curve))
    return p


class BatchCertificate(NamedTuple):
    max_eig: np.ndarray       # (N,) largest eigenvalue over vertices, blocks and LMIs
    per_lmi: np.ndarray       # (N, n_lmis) largest over vertices and blocks
    holds: np.ndarray         # (N,) max_eig <= -margin
    seconds: float            # wall time of the batched evaluation (compilation excluded)
    compile_seconds: float


def make_checker(lmis: list[LMIData], base: Params, sc: Scaling, factorization: str):
    """Jitted ``values dict of (N,) -> (N, n_lmis)`` largest eigenvalues."""
    def one(values):
        p = perturbed(base, values)
        return jnp.stack([jnp.max(vertex_max_eigs(d, p, sc, factorization)) for d in lmis])
    return jax.jit(jax.vmap(one))


def batch_certificate(lmis: list[LMIData], base: Params, sc: Scaling, factorization: str,
                      values: dict, margin: float = 1e-7, chunk: int = 20000) -> BatchCertificate:
    """Check every vertex LMI of ``lmis`` for every sample of ``values`` (name -> (N,))."""
    values = {k: np.asarray(v, float) for k, v in values.items()}
    n = len(next(iter(values.values())))
    fn = make_checker(lmis, base, sc, factorization)
    chunk = min(chunk, n)
    t0 = time.perf_counter()
    first = {k: jnp.asarray(v[:chunk]) for k, v in values.items()}
    jax.block_until_ready(fn(first))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    parts = []
    for start in range(0, n, chunk):
        part = {k: v[start:start + chunk] for k, v in values.items()}
        m = len(next(iter(part.values())))
        if m < chunk:  # pad to the compiled size
            part = {k: np.concatenate([v, np.repeat(v[-1:], chunk - m)]) for k, v in part.items()}
        parts.append(np.asarray(fn({k: jnp.asarray(v) for k, v in part.items()}))[:m])
    per = np.concatenate(parts)
    seconds = time.perf_counter() - t0
    worst = per.max(axis=1)
    return BatchCertificate(worst, per, worst <= -margin, seconds, compile_s)


def boundary_1d(lmis, base, sc, factorization, name: str, grid, margin: float = 1e-7) -> dict:
    """Sweep one parameter (others nominal): largest eigenvalue and the first crossings of
    ``-margin`` on either side of the nominal value (linear interpolation)."""
    grid = np.asarray(grid, float)
    fn = make_checker(lmis, base, sc, factorization)
    worst = np.asarray(fn({name: jnp.asarray(grid)})).max(axis=1)
    nominal = float(np.asarray(perturbed_value(base, name)))
    ok = worst <= -margin
    crossings = []
    for i in range(len(grid) - 1):
        if ok[i] != ok[i + 1]:
            a, b = worst[i] + margin, worst[i + 1] + margin
            crossings.append(float(grid[i] + (grid[i + 1] - grid[i]) * (-a) / (b - a)))
    below = [c for c in crossings if c < nominal]
    above = [c for c in crossings if c > nominal]
    return {"parameter": name, "nominal": nominal, "grid": grid.tolist(),
            "max_eig": worst.tolist(), "holds": ok.tolist(),
            "lower_boundary": max(below) if below else None,
            "upper_boundary": min(above) if above else None}


def perturbed_value(base: Params, name: str):
    if name.startswith("nominal."):
        return getattr(base.nominal, name.split(".", 1)[1])
    return getattr(base, name)
