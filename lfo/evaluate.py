"""The evaluate stage's work: the imitator team in closed loop under F (the expert),
Phi_GT, Phi_IMM and Phi_RAND, on the same evaluation missions (purpose EVALUATION:
seeds never used for demonstrations; common random numbers across policies).

Mission performance = thwarted / (thwarted + breached) attacks with a Wilson 95%
interval; censored attacks (still open at the end) are counted apart.  Imitation
accuracy = fraction of instants where the policy's choice equals F's choice in the
same state (recorded at every step), overall and per controller of F's choice.
"""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from .config import Config, replace
from .controllers import CONTROLLERS
from .expert import Expert
from .imitator import MLPPolicy, PolicyFileError, layout_from_config
from .intruders import BREACHED, CENSORED, THWARTED
from .io.atomic import write_bytes
from .io.episodes import encode_mission
from .metrics import accuracy_report, wilson_interval
from .mission import EVALUATION, MissionRecord, run_mission, summarize
from .parallel import imap_ordered
from .policies import RandomPolicy, fit_switch_rate, switching_intervals
from .simulate import mission_path

POLICIES = ("expert", "phi_gt", "phi_imm", "phi_rand")


def evaluation_config(cfg: Config) -> Config:
    """The mission params of evaluation runs (episodes per mission from ``evaluate``)."""
    return replace(cfg, **{"mission.episodes_per_mission": cfg.evaluate.episodes_per_mission})


def random_rate(controllers_by_mission: list[np.ndarray], dt: float) -> float:
    """MLE of the exponential switching rate on the expert's complete sojourns."""
    intervals = [switching_intervals(c, dt)[0] for c in controllers_by_mission]
    return fit_switch_rate(np.concatenate(intervals))


def make_policy(name: str, cfg: Config, models: dict[str, tuple[str, bytes]], rate: float):
    """``models``: variant -> (policy file name, its bytes)."""
    if name == "expert":
        return Expert(cfg)
    if name == "phi_rand":
        return RandomPolicy(rate, cfg.robot.dt)
    path, data = models[name.split("_", 1)[1]]
    return MLPPolicy(path, layout_from_config(cfg), name=name, data=data)


def _run(task: tuple[str, int], cfg: Config, models: dict[str, tuple[str, bytes]], rate: float, record: bool):
    """Pure task: one policy on one evaluation mission -> (record, MCAP bytes or None)."""
    name, mission = task
    ecfg = evaluation_config(cfg)
    policy = make_policy(name, ecfg, models, rate)
    rec = run_mission(ecfg, mission, policy, EVALUATION)
    if not record:
        return rec, None
    label = lambda k: f"F: {CONTROLLERS[rec.expert_choice[k]]}   {name}: {CONTROLLERS[rec.controller[k]]}"  # noqa
    return rec, encode_mission(rec, ecfg, name, cfg.recording.scene_every, label)


def evaluate(cfg: Config, model_paths: dict[str, str], rate: float, out_dir: str | None = None,
             workers: int | None = None, keep: tuple[str, int] | None = None) -> tuple[dict[str, Any], Any]:
    """Run every policy on every evaluation mission; return (metrics, kept record).
    ``model_paths``: variant (gt, imm) -> policy file."""
    models = {}
    for v, p in model_paths.items():
        try:
            models[v] = (str(p), Path(p).read_bytes())
        except OSError as exc:
            raise PolicyFileError(f"{p}: cannot read policy: {exc}") from exc
    for v, (p, data) in models.items():  # fail here, naming the file, not in a worker
        MLPPolicy(p, layout_from_config(cfg), data=data)
    tasks = [(p, m) for p in POLICIES for m in range(cfg.evaluate.n_missions)]
    summaries: dict[str, list] = {p: [] for p in POLICIES}
    choices: dict[str, list] = {p: [] for p in POLICIES}
    kept = None
    ecfg = evaluation_config(cfg)
    run = partial(_run, cfg=cfg, models=models, rate=rate, record=out_dir is not None)
    for (name, mission), (rec, data) in zip(tasks, imap_ordered(run, tasks, workers, desc="evaluate")):
        if data is not None:
            write_bytes(mission_path(Path(out_dir) / name, mission), data)
        summaries[name].append(summarize(rec, ecfg))
        choices[name].append((rec.expert_choice.astype(np.int64), rec.controller.astype(np.int64),
                              int(rec.barrier_intervened.sum())))
        if keep == (name, mission):
            kept = rec
    out: dict[str, Any] = {"random_switch_rate": rate, "episodes_per_policy":
                           cfg.evaluate.n_missions * cfg.evaluate.episodes_per_mission, "policies": {}}
    for name in POLICIES:
        s = summaries[name]
        th, br, ce = (sum(getattr(x, f) for x in s) for f in ("thwarted", "breached", "censored"))
        lo, hi = wilson_interval(th, th + br)
        f_choice = np.concatenate([c[0] for c in choices[name]])
        used = np.concatenate([c[1] for c in choices[name]])
        imitation = accuracy_report(f_choice, used)
        out["policies"][name] = {
            "attacks": th + br + ce, "thwarted": th, "breached": br, "censored": ce,
            "mission_performance": th / (th + br) if th + br else float("nan"), "ci95": [lo, hi],
            "episodes": sum(x.episodes for x in s), "steps": sum(x.steps for x in s),
            "collisions": sum(x.collisions for x in s), "arena_exits": sum(x.arena_exits for x in s),
            "qp_infeasible": sum(x.qp_infeasible for x in s),
            "barrier_interventions": sum(c[2] for c in choices[name]),
            "imitation_accuracy": imitation["accuracy"], "imitation": imitation,
        }
    return out, kept
