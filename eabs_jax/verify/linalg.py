"""Positive definiteness and the largest eigenvalue of small symmetric matrices in plain jnp.

Why not ``jnp.linalg.cholesky`` / ``eigvalsh``: on CPU they call LAPACK through an FFI kernel
that splits the batch over XLA's intra-op thread pool and blocks a worker until the pieces
finish (``jax::ParallelBatchMap``).  When two such calls run at once in one program, they can
hold every worker and each wait for tasks that no thread is left to run.  This happened on the
project's 2-core machine: the batch certificate check hung in about half of its runs, and gdb
showed both pool workers in ``BlockingCounter::Wait`` under ``lapack_dpotrf_ffi``, with every
other thread idle.  ``--xla_cpu_multi_thread_eigen=false`` and ``OPENBLAS_NUM_THREADS=1`` did
not help.  The functions here are eliminations unrolled over the (static) matrix size, with
batched elementwise ops and no custom call.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def elimination_pivots(S):
    """Pivots ``d_1..d_k`` of ``S = L D L^T`` (Gaussian elimination without pivoting) for a
    batch ``(..., k, k)`` of symmetric matrices; returns ``(..., k)``.

    ``S`` is positive definite iff every pivot is > 0 (Sylvester; ``d_j = L_jj^2`` of the
    Cholesky factor).  After a zero pivot the later ones are meaningless, but the first
    non-positive pivot already decides the answer."""
    pivots = []
    for _ in range(S.shape[-1]):
        d = S[..., 0, 0]
        pivots.append(d)
        column = S[..., 1:, 0] / jnp.where(d != 0, d, 1.0)[..., None]
        S = S[..., 1:, 1:] - column[..., :, None] * S[..., None, 0, 1:]   # Schur complement
    return jnp.stack(pivots, axis=-1)


def positive_definite(S):
    """``S > 0`` for each matrix of the batch ``(..., k, k)`` (NaN entries: False)."""
    return jnp.all(elimination_pivots(S) > 0, axis=-1)


def max_eigenvalue(S, iterations: int = 64):
    """Largest eigenvalue of each symmetric matrix of the batch ``(..., k, k)``.

    This is bisection on ``t``: ``t I - S`` is positive definite iff ``t > lambda_max``.  The
    search starts from ``[max_i S_ii, max_i (S_ii + sum_j |S_ij|)]`` (the largest diagonal
    entry and the Gershgorin bound).  ``iterations`` halvings shrink that interval by
    ``2^-iterations``.  The returned upper end is never below ``lambda_max`` by more than
    rounding."""
    diag = jnp.diagonal(S, axis1=-2, axis2=-1)
    radius = jnp.sum(jnp.abs(S), axis=-1) - jnp.abs(diag)
    lo, hi = jnp.max(diag, axis=-1), jnp.max(diag + radius, axis=-1)
    eye = jnp.eye(S.shape[-1], dtype=S.dtype)

    def halve(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        above = positive_definite(mid[..., None, None] * eye - S)
        return jnp.where(above, lo, mid), jnp.where(above, mid, hi)

    return jax.lax.fori_loop(0, iterations, halve, (lo, hi))[1]
