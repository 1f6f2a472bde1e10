"""Baseline policies for the mission runner (the expert lives in :mod:`lfo.world.expert`)."""
from __future__ import annotations

import numpy as np

from .controllers import N_CONTROLLERS


def redraw_other(current: int, rng: np.random.Generator, n: int = N_CONTROLLERS) -> int:
    """A controller drawn uniformly among the ``n - 1`` others than ``current``: the
    project's one convention for a random switch (every switch changes the controller,
    so the visible switching rate is the rate the switches are drawn at)."""
    return int((current + 1 + rng.integers(n - 1)) % n)


class RandomPolicy:
    """Phi_RAND (paper section V-B): a uniformly random controller, switched at
    exponentially distributed intervals of rate ``rate`` [1/s].

    In discrete time a switch happens at each step with probability ``rate * dt``
    (memoryless: geometric intervals, the discrete-time exponential, whose mean is
    exactly 1 / rate, so the maximum-likelihood rate of the visible intervals, the
    estimator :func:`fit_switch_rate` applied to the expert, is ``rate`` in
    expectation); the new controller is uniform over the *other* controllers
    (:func:`redraw_other`), so the visible switching rate equals ``rate``.  The first
    step draws uniformly over all."""

    name = "phi_rand"

    def __init__(self, rate: float, dt: float, n_controllers: int = N_CONTROLLERS):
        if not rate > 0:
            raise ValueError(f"random policy: switching rate must be positive, got {rate!r}")
        if n_controllers < 2:
            raise ValueError(f"random policy: needs at least 2 controllers, got {n_controllers}")
        if rate * dt > 1:
            raise ValueError(f"random policy: switching rate {rate!r}/s exceeds one switch per step (dt {dt!r} s)")
        self.rate, self.dt, self.n = rate, dt, n_controllers
        self.p_switch = rate * dt

    def __call__(self, inp, rng: np.random.Generator) -> int:
        u = rng.random()
        if inp.previous < 0:
            return int(rng.integers(self.n))
        if u < self.p_switch:
            return redraw_other(inp.previous, rng, self.n)
        return inp.previous


class FixedPolicy:
    """One controller held for the whole mission (a baseline the expert must beat)."""

    def __init__(self, controller: int, name: str | None = None):
        from .controllers import CONTROLLERS
        if not 0 <= controller < N_CONTROLLERS:
            raise ValueError(f"fixed policy: controller {controller!r} is not in 0..{N_CONTROLLERS - 1}")
        self.controller = int(controller)
        self.name = name or f"held_{CONTROLLERS[controller]}"

    def __call__(self, inp, rng: np.random.Generator) -> int:
        return self.controller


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
