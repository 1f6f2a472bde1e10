"""The label stage's work: infer the expert's controller at every step of every
mission from the imitator's observations (z, e_hat) with the IMM filter bank, and
label with every method: online MAP (the paper's: mu after z(k)), one-step-lag MAP
(mu after z(k+1)), forward-backward smoothed MAP and Viterbi."""
from __future__ import annotations

from functools import partial
from typing import Iterator, NamedTuple

import numpy as np

from . import fused, imm
from ..config import Config
from ..world.controllers import Library
from ..io.tables import MissionObservations, ObservationReader
from ..parallel import imap_ordered

METHODS = ("online", "lagged", "smoothed", "viterbi")
#: what each method's label is, for reports and figures
METHOD_NAMES = {"online": "online MAP (paper: mu after z(k))", "lagged": "one-step lag (mu after z(k+1))",
                "smoothed": "forward-backward smoothed", "viterbi": "Viterbi"}
#: the labels each IMM-trained policy learns from: the paper's method and ours
VARIANT_LABELS = {"imm": "online", "imm_smoothed": "smoothed"}


class MissionLabels(NamedTuple):
    mission: int
    episode: np.ndarray  # [time]
    mu: np.ndarray  # [time, mode] online posterior (after z(k)) of controller(k)
    mu_lagged: np.ndarray  # [time, mode] after z(k+1)
    mu_smoothed: np.ndarray  # [time, mode]
    labels: dict  # method -> [time] int8
    x_hat: np.ndarray  # [time, robot, 2]
    filter_counts: np.ndarray  # [3] mode predictions whose safety filter solved a QP / was infeasible / did not converge


def build_model(cfg: Config, sigma_z: float | None = None, pi: np.ndarray | None = None) -> imm.IMMModel:
    lib = Library.from_config(cfg)
    pi = imm.transition_matrix(len(lib), cfg.imm.stay_probability) if pi is None else pi
    return imm.make_model(lib, cfg.robot.dt, pi, cfg.imm.process_std,
                          cfg.noise.sigma_z if sigma_z is None else sigma_z,
                          cfg.barrier if cfg.imm.motion_model == "safety_filtered" else None)


def _pad(seqs: list[np.ndarray], fill: float, length: int | None = None) -> np.ndarray:
    T = max([len(s) for s in seqs] + ([] if length is None else [length]))
    out = np.full((len(seqs), T) + seqs[0].shape[1:], fill)
    for b, s in enumerate(seqs):
        out[b, :len(s)] = s
    return out


def label_batch(batch: list[MissionObservations], cfg: Config,
                padded: int | None = None) -> tuple[list[MissionLabels], np.ndarray]:
    """Filter a batch of missions together, padded to the longest (or to ``padded``
    steps: the length of the batch they were planned in, see :func:`label_missions`)."""
    model = build_model(cfg)
    n = 2 * cfg.team.n_robots
    lengths = np.array([len(o.z) for o in batch])
    z = _pad([o.z.reshape(len(o.z), n) for o in batch], np.nan, padded)
    # padding of e_hat repeats the last observation (finite, never used for valid steps)
    e = _pad([o.e_hat for o in batch], 0.0, padded)
    for b, T in enumerate(lengths):
        e[b, T:] = batch[b].e_hat[-1]
    lab = imm.label_sequence(z, e, model, cfg.imm.em_iterations, lengths)
    out = []
    for b, (o, T) in enumerate(zip(batch, lengths)):
        out.append(MissionLabels(
            o.mission, o.episode, lab.mu_online[b, :T], lab.mu_lagged[b, :T], lab.mu_smoothed[b, :T],
            {m: getattr(lab, m)[b, :T].astype(np.int8) for m in METHODS},
            lab.x_hat[b, :T].reshape(T, cfg.team.n_robots, 2), lab.filter_counts[b]))
    return out, np.exp(lab.log_pi)


def separable(cfg: Config) -> bool:
    """Whether a batch's missions can be labelled apart, each padded to the batch's length,
    with the same results: with the fused kernel and a library of built-in controllers
    every step of the filter, the smoothing and the decoding is per episode (and the
    filter stops at an episode's end, imm.imm_filter's ``lengths``), unless Baum-Welch
    re-estimates Pi from the whole batch.  The numpy path keeps its batches (vectorised
    over them); so does a library with a user's controller (its numpy bank)."""
    return (cfg.imm.em_iterations == 0 and fused.resolve_kernel(None) == "fused"
            and fused.compiled_bank_spec(Library.from_config(cfg)) is not None)


def warm_up(cfg: Config) -> None:
    """Compile (or load from numba's cache) the kernels label_batch runs, on a tiny
    sequence: a pool forked afterwards inherits them, so a fresh clone compiles them
    once per stage, not once per worker (docs/performance.md)."""
    n = 2 * cfg.team.n_robots
    rng = np.random.default_rng(0)
    z = rng.uniform(-1.0, 1.0, (1, 3, n))
    z[0, 1:] = z[0, 0] + rng.normal(0.0, 1e-3, (2, n))
    e = rng.uniform(-1.0, 1.0, (1, 3, cfg.intruders.n_intruders, 2))
    imm.label_sequence(z, e, build_model(cfg), lengths=np.array([2]))


def label_missions(cfg: Config, observations: ObservationReader | list[MissionObservations],
                   workers: int | None = None) -> Iterator[tuple[MissionLabels, np.ndarray]]:
    """(labels, transition matrix used) for every mission, in order, streamed.

    Missions are taken in windows of ``4 * imm.batch_missions`` (in order); inside a
    window they are sorted by length and filtered in batches of ``imm.batch_missions``
    (less padding).  Batching is a function of the data and params only, so the
    labels do not depend on the executor or the worker count; at most one window of
    labels (and the executor's in-flight batches of observations) is in memory.

    Where the batch's missions are :func:`separable`, each is one task (padded to its
    batch's length, so its labels are the same bytes as in the batch), in mission
    order: the workers' loads even out, and each mission is handed on as soon as it
    and those before it are done, so the stage writes while the workers filter
    (docs/performance.md)."""
    if isinstance(observations, ObservationReader):
        missions, lengths, fetch = observations.missions, observations.lengths, observations.read
    else:
        by_id = {o.mission: o for o in observations}
        missions, lengths = list(by_id), {o.mission: len(o.z) for o in observations}
        fetch = lambda ids: [by_id[i] for i in ids]  # noqa: E731
    size = cfg.imm.batch_missions
    windows = [missions[s:s + 4 * size] for s in range(0, len(missions), 4 * size)]
    position = {m: k for k, m in enumerate(missions)}
    apart = separable(cfg)
    plan = []  # (window, mission ids of a task, the length its batch is padded to)
    for w, ids in enumerate(windows):
        order = sorted(ids, key=lambda i: (lengths[i], position[i]))
        work = []
        for s in range(0, len(order), size):
            batch = order[s:s + size]
            padded = max(lengths[i] for i in batch)
            work += [([i], padded) for i in batch] if apart else [(batch, padded)]
        if apart:
            work.sort(key=lambda t: position[t[0][0]])
        plan += [(w, ids_, padded) for ids_, padded in work]

    def tasks():
        for _, ids, padded in plan:
            yield fetch(ids), padded

    if apart and len(plan) > 1 and (workers is None or workers > 1):
        warm_up(cfg)  # compiled here, before the pool forks its workers: once, not once per worker

    done: dict[int, tuple[MissionLabels, np.ndarray]] = {}
    order = iter([i for ids in windows for i in ids])  # the missions, in the order handed on
    nxt = next(order, None)
    results = imap_ordered(partial(_label_task, cfg=cfg), tasks(), workers, desc="label", unit="batch",
                           total=len(plan))
    for res, pi in results:
        for lab in res:
            done[lab.mission] = (lab, pi)
        while nxt is not None and nxt in done:  # hand on every mission whose predecessors are done
            yield done.pop(nxt)
            nxt = next(order, None)
    assert nxt is None and not done


def _label_task(task: tuple[list[MissionObservations], int], cfg: Config) -> tuple[list[MissionLabels], np.ndarray]:
    batch, padded = task
    return label_batch(batch, cfg, padded)
