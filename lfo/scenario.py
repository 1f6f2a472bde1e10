"""``lfo scenario-check``: does the mission measure policy quality at these params?

Runs, on the same missions (common random numbers: every policy meets the same
initial poses, attack instants and attacker choices), the expert F, Phi_RAND (a
uniformly random switching policy whose rate is the maximum-likelihood fit to F's
switching intervals on these missions) and each of the five controllers held for
the whole mission.  Reports per policy: thwart rate with its Wilson interval (attacks
as independent trials) and its mission-level bootstrap interval (missions as
clusters), the paired difference F - policy over the same missions with its
interval, and the safety counts (collisions, arena exits, infeasible barrier QPs,
smallest centre distance); and F's share of time in each controller.

The verdict applies the criteria of issue 16 (:data:`CRITERIA`), each reported on
its own; numbers are evidence only on seeds never used for choosing the params
(``--seed``).
"""
from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import numpy as np

from . import config
from .config import Config
from .controllers import CONTROLLERS
from .expert import Expert
from .metrics import mission_bootstrap, paired_bootstrap, wilson_interval
from .mission import DEMONSTRATION, aggregate, run_mission, summarize
from .parallel import imap_ordered
from .policies import FixedPolicy, RandomPolicy, fit_switch_rate, switching_intervals

EXPERT, RANDOM = "expert", "phi_rand"
HELD = tuple(f"held_{name}" for name in CONTROLLERS)
POLICIES = (EXPERT, RANDOM) + HELD


class Criteria(NamedTuple):
    """The issue-16 criteria a meaningful mission meets (on held-out seeds)."""

    expert_min: float = 0.85  # F's thwart rate at least this
    held_gap: float = 0.10  # F beats every held controller by at least this, paired interval > 0
    random_gap: float = 0.20  # Phi_RAND at least this below F, paired interval > 0
    random_gap_floor: float = 0.15  # ... "at the very least" (reported as the weaker pass)
    min_share: float = 0.03  # every controller at least this share of F's time
    min_episodes: int = 400  # episodes per policy for the numbers to be evidence


CRITERIA = Criteria()


def _policy(kind: str, cfg: Config, rate: float):
    if kind == EXPERT:
        return Expert(cfg)
    if kind == RANDOM:
        return RandomPolicy(rate, cfg.robot.dt)
    return FixedPolicy(HELD.index(kind))


def _run(mission: int, cfg: Config, kind: str, rate: float):
    rec = run_mission(cfg, mission, _policy(kind, cfg, rate), DEMONSTRATION)
    return summarize(rec, cfg), switching_intervals(rec.controller, cfg.robot.dt)[0]


def _policy_report(summaries, expert_summaries, boot_seed: int, samples: int) -> dict[str, Any]:
    rep = aggregate(summaries)
    th = np.array([s.thwarted for s in summaries])
    dec = np.array([s.attacks - s.censored for s in summaries])
    th_f = np.array([s.thwarted for s in expert_summaries])
    dec_f = np.array([s.attacks - s.censored for s in expert_summaries])
    rep["decided"] = int(dec.sum())
    rep["wilson"] = list(wilson_interval(int(th.sum()), int(dec.sum())))
    rep["bootstrap"] = mission_bootstrap(th, dec, samples, boot_seed).as_list()
    rep["expert_minus"] = paired_bootstrap(th_f, dec_f, th, dec, samples, boot_seed).as_list()
    rep["per_mission"] = {"thwarted": th.tolist(), "decided": dec.tolist()}
    return rep


def scenario_check(cfg: Config, min_episodes: int = 200, workers: int | None = None, seed: int | None = None,
                   policies: tuple[str, ...] = POLICIES, bootstrap_samples: int = 10000) -> dict[str, Any]:
    """Run every policy of ``policies`` (F always first: Phi_RAND's rate is fitted to
    it) on the same ``ceil(min_episodes / episodes_per_mission)`` missions; ``seed``
    replaces the root seed (missions never used for tuning)."""
    if seed is not None:
        cfg = config.replace(cfg, seed=int(seed))
    n_missions = -(-min_episodes // cfg.mission.episodes_per_mission)
    missions = range(n_missions)
    runs = {EXPERT: list(imap_ordered(partial(_run, cfg=cfg, kind=EXPERT, rate=0.0), missions, workers,
                                      desc=EXPERT))}
    rate = fit_switch_rate(np.concatenate([iv for _, iv in runs[EXPERT]]))
    for kind in policies:
        if kind != EXPERT:
            runs[kind] = list(imap_ordered(partial(_run, cfg=cfg, kind=kind, rate=rate), missions, workers,
                                           desc=kind))
    expert = [s for s, _ in runs[EXPERT]]
    reps = {kind: _policy_report([s for s, _ in r], expert, cfg.seed, bootstrap_samples) for kind, r in runs.items()}
    rep = {"seed": cfg.seed, "missions": n_missions, "random_switch_rate": rate, "policies": reps}
    rep["verdict"] = verdict(rep)
    return rep


def verdict(rep: dict[str, Any], crit: Criteria = CRITERIA) -> dict[str, Any]:
    """Each criterion with its pass/fail, and ``meaningful`` = all pass.  ``rep`` needs
    ``policies`` -> name -> thwart_rate, expert_minus [est, lo, hi], episodes,
    collisions, arena_exits, qp_infeasible, controller_share (for F)."""
    pol = rep["policies"]
    f = pol[EXPERT]
    checks: dict[str, bool] = {}
    checks[f"F thwart rate >= {crit.expert_min:.2f}"] = f["thwart_rate"] >= crit.expert_min
    for kind in HELD:
        if kind in pol:
            est, lo, _ = pol[kind]["expert_minus"]
            checks[f"F - {kind} >= {crit.held_gap:.2f}, interval > 0"] = est >= crit.held_gap and lo > 0
    if RANDOM in pol:
        est, lo, _ = pol[RANDOM]["expert_minus"]
        checks[f"F - {RANDOM} >= {crit.random_gap:.2f}, interval > 0"] = est >= crit.random_gap and lo > 0
        checks[f"F - {RANDOM} >= {crit.random_gap_floor:.2f} (the very least), interval > 0"] = (
            est >= crit.random_gap_floor and lo > 0)
    checks[f"every controller >= {crit.min_share:.0%} of F's time"] = (
        min(f["controller_share"].values()) >= crit.min_share)
    checks["0 collisions, exits and infeasible QPs, every policy"] = all(
        p["collisions"] == 0 and p["arena_exits"] == 0 and p["qp_infeasible"] == 0 for p in pol.values())
    checks[f">= {crit.min_episodes} episodes per policy"] = all(p["episodes"] >= crit.min_episodes
                                                                for p in pol.values())
    all_policies = set(POLICIES) <= set(pol)
    checks["every policy run (F, Phi_RAND, the five held controllers)"] = all_policies
    return {"checks": checks, "meaningful": all(checks.values())}


def _iv(x) -> str:
    return f"[{x[0]:.3f}, {x[1]:.3f}]"


def format_report(rep: dict[str, Any]) -> str:
    pol = rep["policies"]
    f = pol[EXPERT]
    lines = [f"scenario check: seed {rep['seed']}, {rep['missions']} missions, "
             f"{f['episodes']} episodes per policy (same missions for every policy)",
             f"{'policy':24s}{'thwart':>7s}{'decided':>8s}  {'Wilson 95%':16s}{'mission bootstrap':18s}"
             f"{'F - policy [95%]':>26s}{'coll':>6s}{'exits':>6s}{'infQP':>6s}{'min d [m]':>10s}"]
    for kind, p in pol.items():
        diff = "" if kind == EXPERT else (f"{p['expert_minus'][0]:+.3f} "
                                          f"[{p['expert_minus'][1]:+.3f}, {p['expert_minus'][2]:+.3f}]")
        lines.append(f"{kind:24s}{p['thwart_rate']:7.3f}{p['decided']:8d}  {_iv(p['wilson']):16s}"
                     f"{_iv(p['bootstrap'][1:]):18s}{diff:>26s}{p['collisions']:6d}{p['arena_exits']:6d}"
                     f"{p['qp_infeasible']:6d}{p['min_separation']:10.3f}")
    lines.append("F's share of time per controller: " + ", ".join(
        f"{name} {f['controller_share'][name]:.3f}" for name in CONTROLLERS))
    lines.append(f"Phi_RAND switch rate (MLE on F's intervals): {rep['random_switch_rate']:.4f} 1/s")
    if rep["missions"] < 10:
        lines.append(f"note: {rep['missions']} missions: the mission-bootstrap and paired intervals need many "
                     "missions (use --episodes >= 400)")
    v = rep["verdict"]
    for name, ok in v["checks"].items():
        lines.append(f"  [{'pass' if ok else 'FAIL'}] {name}")
    lines.append("verdict: " + ("meaningful" if v["meaningful"] else "NOT meaningful"))
    return "\n".join(lines)
