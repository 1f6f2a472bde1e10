"""The label stage's work: infer the expert's controller at every step of every
mission from the imitator's observations (z, e_hat) with the IMM filter bank, and
label with every method (online MAP, smoothed MAP, Viterbi)."""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import numpy as np

from . import imm
from .config import Config
from .controllers import N_CONTROLLERS, Library
from .io.tables import MissionObservations
from .parallel import imap_ordered

METHODS = ("online", "smoothed", "viterbi")


class MissionLabels(NamedTuple):
    mission: int
    episode: np.ndarray  # [time]
    mu: np.ndarray  # [time, mode] online posterior of controller(k)
    mu_smoothed: np.ndarray  # [time, mode]
    labels: dict  # method -> [time] int8
    x_hat: np.ndarray  # [time, robot, 2]


def build_model(cfg: Config, sigma_z: float | None = None, pi: np.ndarray | None = None) -> imm.IMMModel:
    lib = Library.from_config(cfg)
    pi = imm.transition_matrix(N_CONTROLLERS, cfg.imm.stay_probability) if pi is None else pi
    return imm.make_model(lib, cfg.robot.dt, pi, cfg.imm.process_std,
                          cfg.noise.sigma_z if sigma_z is None else sigma_z)


def _pad(seqs: list[np.ndarray], fill: float) -> np.ndarray:
    T = max(len(s) for s in seqs)
    out = np.full((len(seqs), T) + seqs[0].shape[1:], fill)
    for b, s in enumerate(seqs):
        out[b, :len(s)] = s
    return out


def label_batch(batch: list[MissionObservations], cfg: Config) -> tuple[list[MissionLabels], np.ndarray]:
    """Filter a batch of missions together (padded to the longest)."""
    model = build_model(cfg)
    n = 2 * cfg.team.n_robots
    lengths = np.array([len(o.z) for o in batch])
    z = _pad([o.z.reshape(len(o.z), n) for o in batch], np.nan)
    # padding of e_hat repeats the last observation (finite, never used for valid steps)
    e = _pad([o.e_hat for o in batch], 0.0)
    for b, T in enumerate(lengths):
        e[b, T:] = batch[b].e_hat[-1]
    lab = imm.label_sequence(z, e, model, cfg.imm.em_iterations, lengths)
    out = []
    for b, (o, T) in enumerate(zip(batch, lengths)):
        out.append(MissionLabels(
            o.mission, o.episode, lab.mu_online[b, :T], lab.mu_smoothed[b, :T],
            {"online": lab.online[b, :T].astype(np.int8), "smoothed": lab.smoothed[b, :T].astype(np.int8),
             "viterbi": lab.viterbi[b, :T].astype(np.int8)},
            lab.x_hat[b, :T].reshape(T, cfg.team.n_robots, 2)))
    return out, np.exp(lab.log_pi)


def label_missions(cfg: Config, observations: list[MissionObservations], workers: int | None = None):
    """Labels for every mission, in order; batches of ``imm.batch_missions``.
    Returns (labels, transition matrices used per batch)."""
    size = cfg.imm.batch_missions
    # batch missions of similar length together (less padding); the order is a
    # function of the data only, so the bytes do not depend on the worker count
    order = sorted(range(len(observations)), key=lambda i: (len(observations[i].z), i))
    batches = [[observations[i] for i in order[s:s + size]] for s in range(0, len(order), size)]
    by_mission, pis = {}, []
    for res, pi in imap_ordered(partial(label_batch, cfg=cfg), batches, workers, desc="label", unit="batch"):
        for lab in res:
            by_mission[lab.mission] = lab
        pis.append(pi)
    return [by_mission[o.mission] for o in observations], pis
