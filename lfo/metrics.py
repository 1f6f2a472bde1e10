"""Scoring: confusion matrices and accuracies (paper section V-B-4)."""
from __future__ import annotations

from typing import Any

import numpy as np

from .controllers import CONTROLLERS


def confusion(true: np.ndarray, pred: np.ndarray, n: int = len(CONTROLLERS)) -> np.ndarray:
    """C[i, j] = number of instants with true class i predicted as j."""
    true, pred = np.asarray(true).ravel(), np.asarray(pred).ravel()
    return np.bincount(true * n + pred, minlength=n * n).reshape(n, n)


def accuracy_report(true: np.ndarray, pred: np.ndarray, names=CONTROLLERS) -> dict[str, Any]:
    """Overall accuracy, per-class accuracy (correct / occurrences) and the confusion matrix."""
    C = confusion(true, pred, len(names))
    occ = C.sum(axis=1)
    return {
        "accuracy": float(np.trace(C) / max(C.sum(), 1)),
        "per_controller": {name: (float(C[i, i] / occ[i]) if occ[i] else None) for i, name in enumerate(names)},
        "occurrences": {name: int(occ[i]) for i, name in enumerate(names)},
        "correct": {name: int(C[i, i]) for i, name in enumerate(names)},
        "confusion": C.tolist(),
    }


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95% by default)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (float(centre - half), float(centre + half))
