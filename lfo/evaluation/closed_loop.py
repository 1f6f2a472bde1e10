"""The evaluate stage's work: the imitator team in closed loop under F (the expert),
Phi_GT, Phi_IMM (online IMM labels, the paper's method), Phi_IMM-smoothed (smoothed
labels, ours) and Phi_RAND, on the same evaluation missions (purpose EVALUATION: seeds
never used for demonstrations; common random numbers across policies).

Mission performance = thwarted / (thwarted + breached) attacks (the paper's
"thwarted / initiated" with the censored attacks, still open when a mission ends,
counted apart), with two 95% intervals: Wilson's on the pooled attacks (which
assumes independent attacks) and a mission-level (cluster) bootstrap (attacks within
a mission are not independent).  Every policy is compared with F by the paired
difference over the same missions, with its bootstrap interval.  Imitation accuracy
= fraction of instants where the policy's choice equals F's choice in the same state
(recorded at every step), overall, class-balanced and per controller of F's choice.

The equivalence test of the paper's claim (Phi_IMM comparable to F) runs F and Phi_IMM
on ``evaluate.equivalence_missions`` missions: the shared ``n_missions`` and further
evaluation missions after them (counted, not recorded), as many as 90% power of the test
needs (docs/results.md, :mod:`lfo.evaluation.sizing`).
"""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..config import Config, replace
from ..world import policies
from ..world.controllers import names
from ..learning.imitator import MLPPolicy, PolicyFileError, layout_from_config
from ..io.policy_file import read_policy_bytes
from ..world.intruders import BREACHED, THWARTED
from ..io.atomic import write_bytes
from ..io.episodes import encode_mission
from .metrics import accuracy_report, mission_performance, paired_bootstrap, thwart_rate, versus_expert
from ..world.mission import EVALUATION, run_missions, summarize
from ..parallel import batches, imap_ordered
from ..world.policies import fit_switch_rate, switching_intervals
from ..io.catalog import mission_path

#: what evaluate runs: F, every learned policy and Phi_RAND (the registry's, in its order)
EVALUATED = ("expert", "learned", "random")


def evaluated() -> tuple[str, ...]:
    """The names of the policies evaluate runs, in report order."""
    return tuple(e.name for e in policies.of_kind(*EVALUATED))


def evaluation_config(cfg: Config) -> Config:
    """The mission params of evaluation runs (episodes per mission from ``evaluate``)."""
    return replace(cfg, **{"mission.episodes_per_mission": cfg.evaluate.episodes_per_mission})


def visible_switch_rate(controllers_by_mission: list[np.ndarray], dt: float) -> float:
    """MLE of the exponential switching rate on the complete sojourns of controller
    sequences (what Phi_RAND's rate is fitted to on the expert's demonstrations)."""
    intervals = [switching_intervals(c, dt)[0] for c in controllers_by_mission]
    return fit_switch_rate(np.concatenate(intervals))


def make_policy(name: str, cfg: Config, models: dict[str, tuple[str, bytes]], rate: float):
    """``models``: variant -> (policy file name, its bytes)."""
    e = policies.entry(name, cfg)
    model = None
    if e.kind == "learned":
        path, data = models[e.variant]
        model = MLPPolicy(path, layout_from_config(cfg), name=name, data=data)
    return policies.build(name, cfg, rate=rate, model=model)


class RunResult(NamedTuple):
    """What evaluate keeps of one (policy, mission) run: the workers send only this back."""

    summary: Any  # lfo.world.mission.MissionSummary
    expert_choice: np.ndarray  # [time] int64, F's choice in each state
    controller: np.ndarray  # [time] int64, the policy's
    interventions: int  # steps the barrier changed the command
    mcap: bytes | None  # the run's episode file (None: not recorded)
    record: Any  # the whole MissionRecord for the run asked for (the animation), else None


def _run(runs: list[tuple[str, int]], cfg: Config, models: dict[str, tuple[str, bytes]], rate: float,
         record: bool, keep: tuple[str, int] | None = None) -> list[RunResult]:
    """Pure task: (policy, evaluation mission) runs, stepped together as one batch (each
    policy on its own rows, :class:`lfo.world.policies.Mixed`) -> each run's result."""
    ecfg = evaluation_config(cfg)
    built = {name: make_policy(name, ecfg, models, rate) for name in dict.fromkeys(n for n, _ in runs)}
    policy = policies.Mixed([built[name] for name, _ in runs])
    out = []
    lib = names(ecfg)
    for (name, mission), rec in zip(runs, run_missions(ecfg, [m for _, m in runs], policy, EVALUATION)):
        data = None
        if record and mission < cfg.evaluate.n_missions:  # the equivalence test's further missions: counts only
            label = lambda k, rec=rec, name=name: f"F: {lib[rec.expert_choice[k]]}   {name}: {lib[rec.controller[k]]}"  # noqa
            data = encode_mission(rec, ecfg, name, cfg.recording.scene_every, label)
        out.append(RunResult(summarize(rec, ecfg), rec.expert_choice.astype(np.int64), rec.controller.astype(np.int64),
                             int(rec.barrier_intervened.sum()), data, rec if keep == (name, mission) else None))
    return out


def policy_metrics(summaries: list, expert_choice: np.ndarray, used: np.ndarray, interventions: int,
                   samples: int, seed: int, controllers: tuple) -> dict[str, Any]:
    """One policy's mission performance (both intervals) and imitation accuracy."""
    perf = mission_performance([x.thwarted for x in summaries], [x.breached for x in summaries],
                               [x.censored for x in summaries], samples, seed)
    imitation = accuracy_report(expert_choice, used, controllers)
    return {
        **perf,
        "episodes": sum(x.episodes for x in summaries), "steps": sum(x.steps for x in summaries),
        "collisions": sum(x.collisions for x in summaries), "arena_exits": sum(x.arena_exits for x in summaries),
        "qp_infeasible": sum(x.qp_infeasible for x in summaries),
        "min_separation": min(x.min_separation for x in summaries),
        "barrier_interventions": interventions,
        "imitation_accuracy": imitation["accuracy"], "imitation_balanced_accuracy": imitation["balanced_accuracy"],
        "imitation": imitation,
    }


def equivalence(policy: list, expert: list, margin: float, samples: int, seed: int) -> dict[str, Any]:
    """The equivalence test of a policy with F: two one-sided tests at 2.5% each in their
    interval-inclusion form, i.e. whether the paired 95% interval of policy - F (the
    mission-level bootstrap over the same missions) lies inside ±margin.  ``policy``,
    ``expert``: MissionSummary per mission, the same missions in the same order."""
    th = [np.array([x.thwarted for x in runs], np.int64) for runs in (policy, expert)]
    dec = [np.array([x.thwarted + x.breached for x in runs], np.int64) for runs in (policy, expert)]
    d = paired_bootstrap(th[0], dec[0], th[1], dec[1], samples, seed)
    return {"missions": len(policy), "margin": margin, "difference": d.estimate, "ci95_bootstrap": [d.lo, d.hi],
            "policy_rate": thwart_rate(th[0], dec[0]), "expert_rate": thwart_rate(th[1], dec[1]),
            "equivalent": bool(-margin < d.lo and d.hi < margin)}


def compare_with_expert(policies: dict[str, dict[str, Any]], samples: int, seed: int) -> dict[str, Any]:
    """Paired difference of each policy's thwart rate minus F's, over the same missions."""
    return {name: versus_expert(pol, policies["expert"], samples, seed)
            for name, pol in policies.items() if name != "expert"}


def evaluate(cfg: Config, model_paths: dict[str, str], rate: float, out_dir: str | None = None,
             workers: int | None = None, keep: tuple[str, int] | None = None) -> tuple[dict[str, Any], Any]:
    """Run every policy on every evaluation mission; return (metrics, kept record).
    ``model_paths``: variant (gt, imm, imm_smoothed) -> policy file."""
    models = {v: (str(p), read_policy_bytes(p)) for v, p in model_paths.items()}
    for v, (p, data) in models.items():  # fail here, naming the file, not in a worker
        MLPPolicy(p, layout_from_config(cfg), data=data)
    missing = sorted({e.variant for e in policies.learned()} - set(models))
    if missing:
        raise PolicyFileError(f"evaluate: no policy file given for variant {missing[0]!r}")
    run_names = evaluated()
    ev = cfg.evaluate
    tested = policies.entry("phi_imm").name  # the paper's claim: Phi_IMM comparable to F
    # every (policy, mission) run, policy-major, then F's and Phi_IMM's further missions of the
    # equivalence test, in batches that mix policies (one engine step for them all; each run's
    # record is the one it has alone)
    runs = [(p, m) for p in run_names for m in range(ev.n_missions)]
    runs += [(p, m) for p in (policies.EXPERT, tested) for m in range(ev.n_missions, ev.equivalence_missions)]
    tasks = batches(runs, workers)
    further: dict[str, list] = {policies.EXPERT: [], tested: []}
    summaries: dict[str, list] = {p: [] for p in run_names}
    choices: dict[str, list] = {p: [] for p in run_names}
    kept = None
    run = partial(_run, cfg=cfg, models=models, rate=rate, record=out_dir is not None, keep=keep)
    for batch, results in zip(tasks, imap_ordered(run, tasks, workers, desc="evaluate", size=len)):
        for (name, mission), res in zip(batch, results):
            if mission >= ev.n_missions:
                further[name].append(res.summary)
                continue
            if res.mcap is not None:
                write_bytes(mission_path(Path(out_dir) / name, mission), res.mcap)
            summaries[name].append(res.summary)
            choices[name].append((res.expert_choice, res.controller, res.interventions))
            if res.record is not None:
                kept = res.record
    out: dict[str, Any] = {"episodes_per_policy": ev.n_missions * ev.episodes_per_mission,
                           "missions_per_policy": ev.n_missions, "bootstrap_samples": ev.bootstrap_samples,
                           "policies": {}}
    for name in run_names:
        c = choices[name]
        out["policies"][name] = policy_metrics(summaries[name], np.concatenate([x[0] for x in c]),
                                               np.concatenate([x[1] for x in c]), sum(x[2] for x in c),
                                               ev.bootstrap_samples, ev.bootstrap_seed, names(cfg))
        try:
            visible = visible_switch_rate([x[1] for x in c], cfg.robot.dt)
        except ValueError:  # a policy that never switched twice
            visible = 0.0
        out["policies"][name]["switch_rate"] = visible
    out["vs_expert"] = compare_with_expert(out["policies"], ev.bootstrap_samples, ev.bootstrap_seed)
    out["equivalence"] = {tested: equivalence(summaries[tested] + further[tested],
                                              summaries[policies.EXPERT] + further[policies.EXPERT],
                                              ev.equivalence_margin, ev.bootstrap_samples, ev.bootstrap_seed)}
    out["switch_rates"] = {"phi_rand_fitted": rate, "phi_rand_visible": out["policies"]["phi_rand"]["switch_rate"],
                           "expert_visible": out["policies"]["expert"]["switch_rate"]}
    return out, kept
