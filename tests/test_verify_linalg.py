"""The LAPACK-free symmetric tests of the batch certificate (eabs_jax.verify.linalg) against
numpy's eigenvalues: positive definiteness and the largest eigenvalue."""
import jax
import numpy as np

from eabs_jax.verify.linalg import max_eigenvalue, positive_definite


def _symmetric_batch(k, n=500, seed=0):
    """Gram matrices shifted so that about 70 % are positive definite, with near-singular ones."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, k, k))
    S = A @ np.swapaxes(A, -1, -2)
    shift = rng.normal(size=n) * np.linalg.eigvalsh(S)[:, 0].mean()
    return S - shift[:, None, None] * np.eye(k)


def test_positive_definite_agrees_with_the_eigenvalues():
    for k in (1, 3, 11, 20):
        S = _symmetric_batch(k, seed=k)
        lowest = np.linalg.eigvalsh(S)[:, 0]
        clear = np.abs(lowest) > 1e-9 * np.abs(S).max(axis=(1, 2))   # not at rounding level
        pd = np.asarray(jax.jit(positive_definite)(S))
        assert 0.3 < pd.mean() < 0.95, k
        assert np.array_equal(pd[clear], lowest[clear] > 0), k
    assert not bool(positive_definite(np.array([[1.0, np.nan], [np.nan, 1.0]])))
    assert not bool(positive_definite(np.zeros((2, 2))))


def test_max_eigenvalue_matches_eigvalsh():
    for k in (1, 4, 16):
        S = _symmetric_batch(k, seed=10 + k)
        top = np.linalg.eigvalsh(S)[:, -1]
        got = np.asarray(jax.jit(max_eigenvalue)(S))
        scale = np.abs(S).max(axis=(1, 2))
        assert np.all(np.abs(got - top) <= 1e-13 * scale), k
