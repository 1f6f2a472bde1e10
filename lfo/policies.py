"""Baseline policies for the mission runner (the expert lives in :mod:`lfo.expert`)."""
from __future__ import annotations

import numpy as np

from .controllers import N_CONTROLLERS


class RandomPolicy:
    """Phi_RAND: a uniformly random controller, switched at exponentially distributed
    intervals of rate ``rate`` [1/s].  In discrete time the switch happens at each
    step with probability 1 - exp(-rate dt) (memoryless, so the intervals are the
    geometric discretisation of Exp(rate)); the new controller is uniform over the
    library (it may equal the old one).  The first step draws uniformly."""

    name = "random"

    def __init__(self, rate: float, dt: float, n_controllers: int = N_CONTROLLERS):
        if not rate > 0:
            raise ValueError(f"random policy: switching rate must be positive, got {rate!r}")
        self.rate, self.dt, self.n = rate, dt, n_controllers
        self.p_switch = -np.expm1(-rate * dt)

    def __call__(self, inp, rng: np.random.Generator) -> int:
        u = rng.random()
        if inp.previous < 0 or u < self.p_switch:
            return int(rng.integers(self.n))
        return inp.previous


def switching_intervals(controller: np.ndarray, dt: float) -> tuple[np.ndarray, int]:
    """Complete sojourn times [s] of a controller sequence, and the number of steps of
    the censored first and last sojourns (excluded from the intervals)."""
    c = np.asarray(controller)
    change = np.flatnonzero(np.diff(c) != 0) + 1
    if len(change) < 2:
        return np.zeros(0), len(c)
    lengths = np.diff(change)
    return lengths * dt, int(change[0] + len(c) - change[-1])


def fit_switch_rate(intervals: np.ndarray) -> float:
    """Maximum-likelihood rate of an exponential fitted to complete intervals:
    lambda = n / sum(intervals)."""
    intervals = np.asarray(intervals, float)
    if len(intervals) == 0 or intervals.sum() <= 0:
        raise ValueError("cannot fit a switching rate: no complete switching interval")
    return len(intervals) / intervals.sum()
