"""Batched small dense linear algebra for the filter bank.

numpy's stacked LAPACK calls cost a few microseconds per matrix; for the IMM's
thousands of 10x10 matrices per step, a column loop vectorised over the batch is
several times faster.  Tested against numpy.linalg."""
from __future__ import annotations

import numpy as np


def cholesky(S: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of each symmetric positive-definite matrix in ``S [..., n, n]``.
    Raises numpy.linalg.LinAlgError if a pivot is not positive."""
    n = S.shape[-1]
    L = np.zeros_like(S)
    for j in range(n):
        row = L[..., j, :j]
        d = S[..., j, j] - (row * row).sum(-1)
        if not (d > 0).all():
            raise np.linalg.LinAlgError("matrix is not positive definite")
        ljj = np.sqrt(d)
        L[..., j, j] = ljj
        if j + 1 < n:
            L[..., j + 1:, j] = (S[..., j + 1:, j] - (L[..., j + 1:, :j] @ row[..., :, None])[..., 0]) / ljj[..., None]
    return L


def lower_inverse(L: np.ndarray) -> np.ndarray:
    """Inverse of each lower-triangular matrix in ``L [..., n, n]`` (forward substitution)."""
    n = L.shape[-1]
    X = np.zeros_like(L)
    diag = np.diagonal(L, axis1=-2, axis2=-1)
    for i in range(n):
        # row i of X: X[i, :] = (e_i - L[i, :i] X[:i, :]) / L[i, i]
        acc = -(L[..., i:i + 1, :i] @ X[..., :i, :])[..., 0, :]
        acc[..., i] += 1.0
        X[..., i, :] = acc / diag[..., i, None]
    return X
