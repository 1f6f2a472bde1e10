"""Scoring: confusion matrices and accuracies (paper section V-B-4)."""
from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

def confusion(true: np.ndarray, pred: np.ndarray, n: int) -> np.ndarray:
    """C[i, j] = number of instants with true class i predicted as j."""
    true, pred = np.asarray(true).ravel(), np.asarray(pred).ravel()
    return np.bincount(true * n + pred, minlength=n * n).reshape(n, n)


def accuracy_report(true: np.ndarray, pred: np.ndarray, names: tuple) -> dict[str, Any]:
    """Pooled accuracy (the paper's: correct instants / instants), class-balanced
    accuracy (the mean per-controller recall over the controllers that occur, so that a
    frequent controller cannot carry it), per-controller recall (correct / occurrences)
    and the confusion matrix; ``names``: the library's controllers in index order."""
    C = confusion(true, pred, len(names))
    occ = C.sum(axis=1)
    present = occ > 0
    return {
        "accuracy": float(np.trace(C) / max(C.sum(), 1)),
        "balanced_accuracy": float(np.mean(np.diag(C)[present] / occ[present])) if present.any() else float("nan"),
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


# ------------------------------------------------------------- mission statistics
class Interval(NamedTuple):
    """A point estimate and its 95% interval."""

    estimate: float
    lo: float
    hi: float

    def as_list(self) -> list[float]:
        return [self.estimate, self.lo, self.hi]


def thwart_rate(thwarted: np.ndarray, decided: np.ndarray) -> float:
    """Pooled mission performance: sum(thwarted) / sum(decided) over missions
    (decided = thwarted + breached; censored attacks are not decided)."""
    d = int(np.sum(decided))
    return float(np.sum(thwarted) / d) if d else float("nan")


def _resample(n_missions: int, samples: int, seed: int) -> np.ndarray:
    """[sample, mission] indices of a mission-level (cluster) bootstrap, seeded."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(n_missions,)))
    return rng.integers(0, n_missions, (samples, n_missions))


def _ratio(th: np.ndarray, dec: np.ndarray, idx: np.ndarray) -> np.ndarray:
    num, den = th[idx].sum(axis=1), dec[idx].sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.maximum(den, 1), np.nan)


def _percentiles(values: np.ndarray) -> tuple[float, float]:
    v = values[np.isfinite(values)]
    if not len(v):
        return float("nan"), float("nan")
    lo, hi = np.percentile(v, [2.5, 97.5])
    return float(lo), float(hi)


def mission_bootstrap(thwarted, decided, samples: int = 10000, seed: int = 0) -> Interval:
    """Thwart rate with a 95% percentile interval from a mission-level (cluster)
    bootstrap: whole missions are resampled with replacement, because attacks within a
    mission share its state and are not independent.  ``thwarted``, ``decided``: per
    mission.  Deterministic given ``seed``."""
    th, dec = np.asarray(thwarted, np.int64), np.asarray(decided, np.int64)
    if th.shape != dec.shape or th.ndim != 1:
        raise ValueError(f"mission_bootstrap: thwarted {th.shape} and decided {dec.shape} must be equal 1-d shapes")
    est = thwart_rate(th, dec)
    if not len(th):
        return Interval(est, float("nan"), float("nan"))
    return Interval(est, *_percentiles(_ratio(th, dec, _resample(len(th), samples, seed))))


def paired_bootstrap(thwarted_a, decided_a, thwarted_b, decided_b, samples: int = 10000,
                     seed: int = 0) -> Interval:
    """Difference of thwart rates a - b of two policies run on the *same* missions
    (common random numbers), with a 95% percentile interval from resampling the
    missions jointly (the same mission indices for both policies in each sample), so
    the interval reflects the pairing.  Deterministic given ``seed``."""
    arrs = [np.asarray(x, np.int64) for x in (thwarted_a, decided_a, thwarted_b, decided_b)]
    if len({a.shape for a in arrs}) != 1 or arrs[0].ndim != 1:
        raise ValueError("paired_bootstrap: both policies need per-mission counts over the same missions")
    th_a, dec_a, th_b, dec_b = arrs
    est = thwart_rate(th_a, dec_a) - thwart_rate(th_b, dec_b)
    if not len(th_a):
        return Interval(est, float("nan"), float("nan"))
    return Interval(est, *_percentiles(paired_resamples(th_a, dec_a, th_b, dec_b, samples, seed)))


def paired_resamples(th_a, dec_a, th_b, dec_b, samples: int, seed: int) -> np.ndarray:
    """[sample] the difference a - b of thwart rates in each mission-level resample, the
    same missions drawn for both policies (the bootstrap :func:`paired_bootstrap` takes
    its interval from)."""
    idx = _resample(len(th_a), samples, seed)
    return _ratio(th_a, dec_a, idx) - _ratio(th_b, dec_b, idx)


def mission_performance(thwarted, breached, censored, samples: int = 10000, seed: int = 0) -> dict[str, Any]:
    """The paper's mission performance, thwarted / (thwarted + breached) attacks (censored
    attacks, still open when a mission ends, counted apart), with both 95% intervals:
    Wilson's on the pooled attacks and the mission-level bootstrap's.  Per-mission counts
    in; the one definition that ``evaluate`` and ``scenario-check`` report."""
    th, br, ce = (np.asarray(x, np.int64) for x in (thwarted, breached, censored))
    boot = mission_bootstrap(th, th + br, samples, seed)
    return {
        "attacks": int(th.sum() + br.sum() + ce.sum()), "thwarted": int(th.sum()), "breached": int(br.sum()),
        "censored": int(ce.sum()), "decided": int(th.sum() + br.sum()),
        "mission_performance": boot.estimate,
        "ci95_wilson": list(wilson_interval(int(th.sum()), int(th.sum() + br.sum()))),
        "ci95_bootstrap": [boot.lo, boot.hi],
        "per_mission": {"thwarted": th.tolist(), "breached": br.tolist(), "censored": ce.tolist()},
    }


def versus_expert(policy: dict[str, Any], expert: dict[str, Any], samples: int = 10000,
                  seed: int = 0) -> dict[str, Any]:
    """Paired difference policy - F of two :func:`mission_performance` results over the
    same missions, with its bootstrap interval (negative: the policy thwarts less)."""
    p, f = policy["per_mission"], expert["per_mission"]
    d = paired_bootstrap(p["thwarted"], np.add(p["thwarted"], p["breached"]),
                         f["thwarted"], np.add(f["thwarted"], f["breached"]), samples, seed)
    return {"difference": d.estimate, "ci95_bootstrap": [d.lo, d.hi]}
