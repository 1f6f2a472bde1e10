"""``lfo scenario-check``: is the scenario meaningful at these params?

Runs the expert F and a uniformly random switching policy (its rate the
maximum-likelihood fit to the expert's switching intervals) on the same missions
(common random numbers) and reports thwart rates, controller shares, collisions
and arena exits.
"""
from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from .config import Config
from .controllers import CONTROLLERS
from .expert import Expert
from .mission import DEMONSTRATION, aggregate, run_mission, summarize
from .parallel import imap_ordered
from .policies import RandomPolicy, fit_switch_rate, switching_intervals


def _run(mission: int, cfg: Config, kind: str, rate: float):
    policy = Expert(cfg) if kind == "expert" else RandomPolicy(rate, cfg.robot.dt)
    rec = run_mission(cfg, mission, policy, DEMONSTRATION)
    return summarize(rec, cfg), switching_intervals(rec.controller, cfg.robot.dt)[0]


def _aggregate(results) -> dict[str, Any]:
    return aggregate([r[0] for r in results])


def scenario_check(cfg: Config, min_episodes: int = 200, workers: int | None = None) -> dict[str, Any]:
    n_missions = -(-min_episodes // cfg.mission.episodes_per_mission)
    missions = range(n_missions)
    expert = list(imap_ordered(partial(_run, cfg=cfg, kind="expert", rate=0.0), missions, workers,
                               desc="expert"))
    rate = fit_switch_rate(np.concatenate([iv for _, iv in expert]))
    rand = list(imap_ordered(partial(_run, cfg=cfg, kind="random", rate=rate), missions, workers,
                             desc="random"))
    return {"missions": n_missions, "random_switch_rate": rate,
            "expert": _aggregate(expert), "random": _aggregate(rand)}


def format_report(rep: dict[str, Any]) -> str:
    e, r = rep["expert"], rep["random"]
    lines = [f"scenario check: {rep['missions']} missions, {e['episodes']} episodes per policy",
             f"{'':28s}{'expert':>10s}{'random':>10s}"]
    for key, label in [("thwart_rate", "thwart rate"), ("attacks", "attacks"), ("thwarted", "thwarted"),
                       ("breached", "breached"), ("censored", "censored (apart)"),
                       ("collisions", "collisions"), ("arena_exits", "arena exits"),
                       ("qp_infeasible", "infeasible QPs (stopped)"), ("min_separation", "min centre distance [m]")]:
        fmt = "{:>10.3f}" if isinstance(e[key], float) else "{:>10d}"
        lines.append(f"{label:28s}" + fmt.format(e[key]) + fmt.format(r[key]))
    lines.append("share of time per controller:")
    for name in CONTROLLERS:
        lines.append(f"  {name:26s}{e['controller_share'][name]:>10.3f}{r['controller_share'][name]:>10.3f}")
    lines.append(f"random policy switch rate (MLE on the expert's intervals): {rep['random_switch_rate']:.3f} 1/s")
    ok = (e["thwart_rate"] >= 0.85 and r["thwart_rate"] < e["thwart_rate"] - 0.05
          and min(e["controller_share"].values()) >= 0.03 and e["collisions"] == 0 and e["arena_exits"] == 0
          and r["collisions"] == 0 and r["arena_exits"] == 0)
    lines.append("verdict: " + ("meaningful" if ok else "NOT meaningful (expert >= 85%, random clearly lower, "
                                 "every controller >= 3%, no collisions or exits)"))
    return "\n".join(lines)
