"""Batched small dense linear algebra for the filter bank.

numpy's stacked ``inv`` / ``solve`` cost a few microseconds per matrix; for the IMM's
hundreds of 10x10 triangular factors per step, forward substitution vectorised over
the batch is 2-3x faster (numpy's stacked ``cholesky`` is already fast and is used
as is).  Tested against numpy.linalg."""
from __future__ import annotations

import numpy as np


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
