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
from .. import config
from ..config import MOTION_MODELS, Config
from .labelling import METHODS, build_model
from ..evaluation.metrics import accuracy_report
from ..world.mission import IMM_VALIDATION, ModelBackend, World, run_batch
from ..parallel import batches, imap_ordered
from ..world.controllers import names as controller_names
from ..world.policies import redraw_other


class Sequences(NamedTuple):
    z: np.ndarray  # [episode, time, 2N]
    e_hat: np.ndarray  # [episode, time, intruder, 2]
    controller: np.ndarray  # [episode, time]


class ScheduledSwitching:
    """The fig. 4 expert as a mission policy: sojourns of ``min_sojourn_s + Exp(rate)``,
    each switch to one of the other controllers uniformly (:func:`redraw_other`); the
    first controller uniform.  Draws from the policy stream it is given."""

    name = "scheduled_switching"

    def __init__(self, n_controllers: int, dt: float, min_sojourn_s: float, rate: float):
        self.n, self.dt, self.min_sojourn_s, self.rate = n_controllers, dt, min_sojourn_s, rate
        self.j: dict[int, int] = {}  # batch slot -> controller in use
        self.next_switch: dict[int, float] = {}  # batch slot -> time [s] of its next switch

    def __call__(self, inp, rngs) -> np.ndarray:
        out = np.empty(len(inp.rows), np.int64)
        t = inp.step * self.dt
        for i, (row, prev, rng) in enumerate(zip(inp.rows.tolist(), inp.previous.tolist(), rngs)):
            if prev < 0:
                self.j[row] = int(rng.integers(self.n))
                self.next_switch[row] = self.min_sojourn_s + rng.exponential(1.0 / self.rate)
            if t >= self.next_switch[row]:
                self.j[row] = redraw_other(self.j[row], rng, self.n)
                self.next_switch[row] = t + self.min_sojourn_s + rng.exponential(1.0 / self.rate)
            out[i] = self.j[row]
        return out


#: sequence i's streams: child c of SeedSequence(seed, spawn_key=(IMM_VALIDATION, i)) in this order
_STREAMS = ("init", "policy", "waypoints", "process", "z", "e", "e_imitator")


def _batch(seqs: list[int], cfg: Config, duration_s: float, min_sojourn_s: float, rate: float,
           sigma_z: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Sequences ``seqs``, stepped together by the mission engine on lfo's robot model: no
    attacks (the intruders only loiter), no dropped frames, z observed with ``sigma_z``.
    Sequence i draws from SeedSequence(seed, spawn_key=(IMM_VALIDATION, i)) alone."""
    streams = []
    for i in seqs:
        ss = np.random.SeedSequence(cfg.seed, spawn_key=(IMM_VALIDATION, i))
        streams.append({name: np.random.default_rng(s) for name, s in zip(_STREAMS, ss.spawn(len(_STREAMS)))})
    vcfg = config.replace(cfg, **{"noise.sigma_z": sigma_z, "noise.dropout_rate": 0.0})
    world = World(vcfg)
    T = int(round(duration_s / cfg.robot.dt))
    policy = ScheduledSwitching(len(world.library), cfg.robot.dt, min_sojourn_s, rate)
    recs = run_batch(vcfg, streams, policy, ModelBackend(world, [rs["process"] for rs in streams]),
                     own_view=cfg.noise.imitator_view == "independent", max_steps=T, episodes=None,
                     seeds=[(cfg.seed, IMM_VALIDATION, i) for i in seqs], missions=list(seqs),
                     library=world.library)
    return [(rec.z.reshape(T, -1), rec.e_hat, rec.controller.astype(np.int64)) for rec in recs]


def switching_sequences(cfg: Config, n: int, duration_s: float, min_sojourn_s: float, rate: float,
                        sigma_z: float | None = None, workers: int | None = 1) -> Sequences:
    """Sequences 0..n-1 (the same draws whatever the other arguments)."""
    sigma = cfg.noise.sigma_z if sigma_z is None else sigma_z
    fn = partial(_batch, cfg=cfg, duration_s=duration_s, min_sojourn_s=min_sojourn_s, rate=rate,
                 sigma_z=sigma)
    out = [o for batch in imap_ordered(fn, batches(list(range(n)), workers), workers) for o in batch]
    return Sequences(np.stack([o[0] for o in out]), np.stack([o[1] for o in out]), np.stack([o[2] for o in out]))


def _score(cfg: Config, seq: Sequences, sigma_z: float | None = None) -> tuple[dict[str, Any], imm.Labels]:
    lab = imm.label_sequence(seq.z, seq.e_hat, build_model(cfg, sigma_z=sigma_z))
    scores: dict[str, Any] = {}
    for m in METHODS:
        per_seq = (getattr(lab, m) == seq.controller).mean(axis=1)
        rep = accuracy_report(seq.controller, getattr(lab, m), controller_names(cfg))
        scores[m], scores[f"{m}_balanced"] = rep["accuracy"], rep["balanced_accuracy"]
        scores[f"{m}_sem"] = float(per_seq.std(ddof=1) / np.sqrt(len(per_seq))) if len(per_seq) > 1 else None
    return scores, lab


def _setting(task: tuple[str, float, float | None], cfg: Config) -> dict[str, Any]:
    """Pure task: one setting of the experiment -- its sequences, stepped as one batch, and
    their scores (the timeline setting with each motion model, and its first sequence's
    labels for the figure)."""
    kind, min_sojourn_s, sigma_z = task
    v = cfg.validation
    sigma = cfg.noise.sigma_z if sigma_z is None else sigma_z
    out = _batch(list(range(v.n_sequences)), cfg, v.duration_s, min_sojourn_s, v.switch_rate, sigma)
    seq = Sequences(np.stack([o[0] for o in out]), np.stack([o[1] for o in out]), np.stack([o[2] for o in out]))
    if kind != "timeline":
        return _score(cfg, seq, sigma_z=sigma_z)[0]
    res: dict[str, Any] = {"models": {}, "labels": {}, "truth": seq.controller[0]}
    for mm in MOTION_MODELS:
        scores, lab = _score(config.replace(cfg, **{"imm.motion_model": mm}), seq)
        res["models"][mm] = {
            "min_sojourn_s": min_sojourn_s, **scores,
            **{f"per_controller_{m}": accuracy_report(seq.controller, getattr(lab, m), controller_names(cfg))["per_controller"]
               for m in ("online", "smoothed")}}
        res["labels"][mm] = (lab.online[0], lab.smoothed[0])
    return res


def validate(cfg: Config, workers: int | None = None) -> dict[str, Any]:
    """The fig. 4 experiment: the timeline setting scored with the configured motion
    model (``timeline``) and with each of the two (``timeline_motion_models``, the same
    sequences), then the sweeps with the configured model.  Each setting is one task (its
    sequences one batch of the mission engine, then the IMM), the settings in parallel."""
    v = cfg.validation
    tasks = ([("timeline", v.min_sojourn_s, None)] + [("sojourn", s, None) for s in v.sweep_min_sojourn_s]
             + [("sigma_z", v.min_sojourn_s, sz) for sz in v.sweep_sigma_z])
    results = list(imap_ordered(partial(_setting, cfg=cfg), tasks, workers, desc="validate", unit="setting"))
    timeline = results[0]
    mine = cfg.imm.motion_model
    other = next(m for m in MOTION_MODELS if m != mine)
    out: dict[str, Any] = {"timeline_motion_models": timeline["models"], "timeline": timeline["models"][mine]}
    out["_timeline_arrays"] = {"truth": timeline["truth"], f"{mine}: online MAP": timeline["labels"][mine][0],
                               f"{mine}: smoothed": timeline["labels"][mine][1],
                               f"{other}: online MAP": timeline["labels"][other][0]}
    out["sweep_min_sojourn"] = [{"min_sojourn_s": sojourn, **r}
                                for (kind, sojourn, _sz), r in zip(tasks, results) if kind == "sojourn"]
    out["sweep_sigma_z"] = [{"sigma_z": sz, **r} for (kind, _sojourn, sz), r in zip(tasks, results) if kind == "sigma_z"]
    return out
