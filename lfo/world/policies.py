"""The policies a mission runs, behind one interface, and their one registry (docs/policies.md).

A policy maps :class:`PolicyInput` (the team's SI points, the acting team's view of the
intruders, the previous controller) and its own random stream to a controller index:
``policy(inp, rng) -> int``.  The registry (:func:`registry`) names every policy lfo
runs -- the expert F, the learned Phi (one per training variant), Phi_RAND and each
held controller of the library -- with its display label, figure colour and how to
build it (:func:`build`); nothing else in lfo lists policy names.
"""
from __future__ import annotations

from typing import Any, NamedTuple, Protocol, Sequence

import numpy as np

from .controllers import names as controller_names


class PolicyInput(NamedTuple):
    """One step of a batch of missions (the engine steps them together); axis 0 is the
    mission, over the missions still running."""

    step: int  # k, the same for every mission of the batch
    p: np.ndarray  # [mission, robot, 2] each team's SI points (the policy's own team)
    e_hat: np.ndarray  # [mission, intruder, 2] the acting team's own view of the intruders
    previous: np.ndarray  # [mission] int, controller of the previous step, -1 at the first step
    rows: np.ndarray  # [mission] int, each mission's slot in the batch (constant over its steps)


class Policy(Protocol):
    """``policy(inp, rngs) -> controllers [mission]``: ``rngs`` holds each mission's own
    policy stream, aligned with ``inp``'s mission axis.  A policy's choice for a mission
    may depend only on that mission's input and stream (whatever the batch)."""

    name: str

    def __call__(self, inp: PolicyInput, rngs: Sequence[np.random.Generator]) -> np.ndarray: ...


def one(policy: "Policy", step: int, p: np.ndarray, e_hat: np.ndarray, previous: int,
        rng: np.random.Generator) -> int:
    """The controller ``policy`` picks for one team's state (a batch of one)."""
    return int(policy(PolicyInput(step, p[None], e_hat[None], np.array([previous]), np.array([0])), [rng])[0])


class PolicyEntry(NamedTuple):
    """One policy of the registry."""

    name: str  # as in metrics, MCAP files, MLflow and the command line
    label: str  # as figures and reports show it
    kind: str  # "expert", "learned", "random" or "held"
    colour: str = "tab:olive"  # in the figures
    variant: str | None = None  # learned: the training variant (data/models/<variant>)
    labels: str | None = None  # learned: what it was trained on ("truth" or "imm")
    controller: str | None = None  # held: the controller's name
    note: str = ""  # said after the label where a report describes the policy


#: the policies that do not depend on the library, in report order
_POLICIES = (
    PolicyEntry("expert", "F", "expert", "tab:gray"),
    PolicyEntry("phi_gt", "Phi_GT", "learned", "tab:green", variant="gt", labels="truth"),
    PolicyEntry("phi_imm", "Phi_IMM", "learned", "tab:blue", variant="imm", labels="imm",
                note=" (online labels, the paper's)"),
    PolicyEntry("phi_imm_smoothed", "Phi_IMM-smoothed", "learned", "tab:cyan", variant="imm_smoothed", labels="imm"),
    PolicyEntry("phi_rand", "Phi_RAND", "random", "tab:red"),
)
EXPERT = _POLICIES[0].name


def registry(cfg: Any = None) -> dict[str, PolicyEntry]:
    """Every policy by name, in report order: F, the learned ones, Phi_RAND, then one held
    controller per controller of ``cfg``'s library (the default library without cfg)."""
    from ..config import DEFAULT_LIBRARY
    ctrl = controller_names(cfg) if cfg is not None else DEFAULT_LIBRARY
    held = tuple(PolicyEntry(f"held_{c}", f"held {c}", "held", controller=c) for c in ctrl)
    return {e.name: e for e in _POLICIES + held}


def entry(name: str, cfg: Any = None) -> PolicyEntry:
    reg = registry(cfg)
    if name not in reg:
        raise ValueError(f"unknown policy {name!r} (known: {', '.join(reg)})")
    return reg[name]


def of_kind(*kinds: str, cfg: Any = None) -> tuple[PolicyEntry, ...]:
    """The registry's policies of these kinds, in report order."""
    return tuple(e for e in registry(cfg).values() if e.kind in kinds)


def learned(labels: str | None = None) -> tuple[PolicyEntry, ...]:
    """The learned policies (those trained on ``labels`` when given)."""
    return tuple(e for e in of_kind("learned") if labels is None or e.labels == labels)


def by_variant(variant: str) -> PolicyEntry:
    """The learned policy of a training variant."""
    for e in learned():
        if e.variant == variant:
            return e
    raise ValueError(f"no learned policy for training variant {variant!r} "
                     f"(known: {', '.join(e.variant for e in learned())})")


def labels() -> dict[str, str]:
    """Policy name -> display label, for every policy of the default registry."""
    return {e.name: e.label for e in registry().values()}


def build(name: str, cfg: Any, rate: float | None = None, model: Any = None) -> Policy:
    """The policy ``name`` for ``cfg``: ``rate`` [1/s] is Phi_RAND's switching rate;
    ``model`` a learned policy's loaded model (a mission policy, e.g.
    :class:`lfo.learning.imitator.MLPPolicy`), returned as it is."""
    e = entry(name, cfg)
    if e.kind == "expert":
        from .expert import Expert
        return Expert(cfg)
    if e.kind == "random":
        if rate is None:
            raise ValueError("policy phi_rand needs its switching rate")
        return RandomPolicy(rate, cfg.robot.dt, len(controller_names(cfg)))
    if e.kind == "held":
        lib = controller_names(cfg)
        return FixedPolicy(lib.index(e.controller), e.name, len(lib))
    if model is None:
        raise ValueError(f"policy {name} needs its trained model (variant {e.variant})")
    return model


def redraw_other(current: int, rng: np.random.Generator, n: int) -> int:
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

    def __init__(self, rate: float, dt: float, n_controllers: int):
        if not rate > 0:
            raise ValueError(f"random policy: switching rate must be positive, got {rate!r}")
        if n_controllers < 2:
            raise ValueError(f"random policy: needs at least 2 controllers, got {n_controllers}")
        if rate * dt > 1:
            raise ValueError(f"random policy: switching rate {rate!r}/s exceeds one switch per step (dt {dt!r} s)")
        self.rate, self.dt, self.n = rate, dt, n_controllers
        self.p_switch = rate * dt

    def __call__(self, inp, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        out = np.empty(len(inp.previous), np.int64)
        for i, (prev, rng) in enumerate(zip(inp.previous.tolist(), rngs)):
            u = rng.random()
            if prev < 0:
                out[i] = rng.integers(self.n)
            elif u < self.p_switch:
                out[i] = redraw_other(prev, rng, self.n)
            else:
                out[i] = prev
        return out


class FixedPolicy:
    """One controller held for the whole mission (a baseline the expert must beat)."""

    def __init__(self, controller: int, name: str, n_controllers: int):
        if not 0 <= controller < n_controllers:
            raise ValueError(f"fixed policy: controller {controller!r} is not in 0..{n_controllers - 1}")
        self.controller, self.name = int(controller), name

    def __call__(self, inp, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        return np.full(len(inp.previous), self.controller, np.int64)


class Mixed:
    """Several policies in one batch: row i of the batch runs ``per_row[i]`` (the same
    object for the rows that share a policy).  Each policy is called on its own rows, with
    their slots and streams, so each mission runs as it would in a batch of its policy
    alone (the engine's results do not depend on the batch).  The slots a policy sees are
    the whole batch's (``PolicyInput.rows``), not 0..n-1: a policy keeping per-mission state
    keys it by slot (as :class:`lfo.inference.validation.ScheduledSwitching` does)."""

    name = "mixed"

    def __init__(self, per_row: Sequence[Policy]):
        self.per_row = list(per_row)
        groups: dict[int, list[int]] = {}
        for i, pol in enumerate(self.per_row):
            groups.setdefault(id(pol), []).append(i)
        self._groups = [(self.per_row[ix[0]], np.array(ix)) for ix in groups.values()]

    def __call__(self, inp, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        out = np.empty(len(inp.rows), np.int64)
        for pol, slots in self._groups:
            sel = np.flatnonzero(np.isin(inp.rows, slots))
            if len(sel):
                sub = PolicyInput(inp.step, inp.p[sel], inp.e_hat[sel], inp.previous[sel], inp.rows[sel])
                out[sel] = pol(sub, [rngs[i] for i in sel.tolist()])
        return out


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
