"""The paper's IMM validation (section III-B, fig. 4): an expert that switches among
the five controllers at random instants, no mission.

Sojourn times are ``min_sojourn + Exp(rate)``; each switch picks uniformly one of the
other controllers.  The intruders only loiter (they give the goal rules an
environment to read).  The full robot model (barriers, unicycles, wheel limits,
process noise) moves the team; z and the imitator's e_hat are observed with the
params' noise (e_hat its own draw unless ``noise.imitator_view: shared``).

Every setting of a sweep uses the same sequences (common random numbers): sequence i
draws its start, switching instants, intruders and noise from the same seed in every
setting, so a sweep over sigma_z sees the same trajectories with the noise scaled,
and a sweep over the minimum sojourn the same draws; the curves then show the
setting's effect, not new samples.  Each score comes with its standard error over
the sequences (``*_sem``).
"""
from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import numpy as np

from . import imm
from ..world import intruders as intr
from .. import config
from ..config import MOTION_MODELS, Config
from ..world.controllers import N_CONTROLLERS
from .labelling import METHODS, build_model
from ..evaluation.metrics import accuracy_report
from ..world.mission import VALIDATION, World, initial_poses
from ..parallel import imap_ordered
from ..world.policies import redraw_other
from ..world.robot import projected_points


class Sequences(NamedTuple):
    z: np.ndarray  # [episode, time, 2N]
    e_hat: np.ndarray  # [episode, time, intruder, 2]
    controller: np.ndarray  # [episode, time]


def _one(i: int, cfg: Config, duration_s: float, min_sojourn_s: float, rate: float,
         sigma_z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ss = np.random.SeedSequence(cfg.seed, spawn_key=(VALIDATION, i))
    r_init, r_switch, r_way, r_proc, r_z, r_e, r_e_imitator = (np.random.default_rng(s) for s in ss.spawn(7))
    own_view = cfg.noise.imitator_view == "independent"
    world = World(cfg)
    dt, d, n = cfg.robot.dt, cfg.robot.projection_distance, cfg.team.n_robots
    T = int(round(duration_s / dt))
    pose = initial_poses(r_init, cfg)
    state = intr.init_intruders(r_init, cfg)
    z = np.empty((T, 2 * n))
    e_hat = np.empty((T, cfg.intruders.n_intruders, 2))
    ctrl = np.empty(T, np.int64)
    j = int(r_switch.integers(N_CONTROLLERS))
    next_switch = min_sojourn_s + r_switch.exponential(1.0 / rate)
    far = np.full((n, 2), 1e9)  # no captures: nobody attacks
    for k in range(T):
        if k * dt >= next_switch:
            j = redraw_other(j, r_switch)
            next_switch = k * dt + min_sojourn_s + r_switch.exponential(1.0 / rate)
        p = projected_points(pose, d)
        e_act = state.pos + r_e.normal(0.0, cfg.noise.sigma_e, state.pos.shape)
        e_hat[k] = state.pos + r_e_imitator.normal(0.0, cfg.noise.sigma_e, state.pos.shape) if own_view else e_act
        z[k] = (p + r_z.normal(0.0, sigma_z, p.shape)).reshape(-1)
        ctrl[k] = j
        pose, _ = world.team_step(pose, j, e_act, p)
        if cfg.noise.process_std > 0:
            pose[:, :2] += r_proc.normal(0.0, cfg.noise.process_std, (n, 2))
        state, _ = intr.step_intruders(state, far, cfg, r_way)
    return z, e_hat, ctrl


def switching_sequences(cfg: Config, n: int, duration_s: float, min_sojourn_s: float, rate: float,
                        sigma_z: float | None = None, workers: int | None = 1) -> Sequences:
    """Sequences 0..n-1 (the same draws whatever the other arguments)."""
    sigma = cfg.noise.sigma_z if sigma_z is None else sigma_z
    fn = partial(_one, cfg=cfg, duration_s=duration_s, min_sojourn_s=min_sojourn_s, rate=rate,
                 sigma_z=sigma)
    out = list(imap_ordered(fn, range(n), workers))
    return Sequences(np.stack([o[0] for o in out]), np.stack([o[1] for o in out]), np.stack([o[2] for o in out]))


def _score(cfg: Config, seq: Sequences, sigma_z: float | None = None) -> tuple[dict[str, Any], imm.Labels]:
    lab = imm.label_sequence(seq.z, seq.e_hat, build_model(cfg, sigma_z=sigma_z))
    scores: dict[str, Any] = {}
    for m in METHODS:
        per_seq = (getattr(lab, m) == seq.controller).mean(axis=1)
        rep = accuracy_report(seq.controller, getattr(lab, m))
        scores[m], scores[f"{m}_balanced"] = rep["accuracy"], rep["balanced_accuracy"]
        scores[f"{m}_sem"] = float(per_seq.std(ddof=1) / np.sqrt(len(per_seq))) if len(per_seq) > 1 else None
    return scores, lab


def validate(cfg: Config, workers: int | None = None) -> dict[str, Any]:
    """The fig. 4 experiment: the timeline setting scored with the configured motion
    model (``timeline``) and with each of the two (``timeline_motion_models``, the same
    sequences), then the sweeps with the configured model."""
    v = cfg.validation
    out: dict[str, Any] = {}
    seq = switching_sequences(cfg, v.n_sequences, v.duration_s, v.min_sojourn_s, v.switch_rate, None, workers)
    out["timeline_motion_models"], labels = {}, {}
    for mm in MOTION_MODELS:
        scores, labels[mm] = _score(config.replace(cfg, **{"imm.motion_model": mm}), seq)
        out["timeline_motion_models"][mm] = {
            "min_sojourn_s": v.min_sojourn_s, **scores,
            **{f"per_controller_{m}": accuracy_report(seq.controller, getattr(labels[mm], m))["per_controller"]
               for m in ("online", "smoothed")}}
    mine = cfg.imm.motion_model
    other = next(m for m in MOTION_MODELS if m != mine)
    out["timeline"] = out["timeline_motion_models"][mine]
    out["_timeline_arrays"] = {"truth": seq.controller[0], f"{mine}: online MAP": labels[mine].online[0],
                               f"{mine}: smoothed": labels[mine].smoothed[0],
                               f"{other}: online MAP": labels[other].online[0]}
    out["sweep_min_sojourn"] = []
    for s in v.sweep_min_sojourn_s:
        sq = switching_sequences(cfg, v.n_sequences, v.duration_s, s, v.switch_rate, None, workers)
        out["sweep_min_sojourn"].append({"min_sojourn_s": s, **_score(cfg, sq)[0]})
    out["sweep_sigma_z"] = []
    for sz in v.sweep_sigma_z:
        sq = switching_sequences(cfg, v.n_sequences, v.duration_s, v.min_sojourn_s, v.switch_rate, sz, workers)
        out["sweep_sigma_z"].append({"sigma_z": sz, **_score(cfg, sq, sigma_z=sz)[0]})
    return out
