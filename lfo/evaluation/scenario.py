"""``lfo scenario-check``: does the mission measure policy quality at these params?

Runs, on the same missions (common random numbers: every policy meets the same
initial poses, attack instants and attacker choices), the expert F, Phi_RAND (a
uniformly random switching policy whose rate is the maximum-likelihood fit to F's
switching intervals on these missions) and each of the five controllers held for
the whole mission.  Reports per policy: thwart rate with its Wilson interval (attacks
as independent trials) and its mission-level bootstrap interval (missions as
clusters), the paired difference policy - F over the same missions with its
interval (the
evaluate stage's convention: negative when the policy thwarts less), and the safety counts (collisions, arena exits, infeasible barrier QPs,
smallest centre distance); and F's share of time in each controller.

The verdict applies the criteria of issue 16 (:data:`CRITERIA`), each reported on
its own; numbers are evidence only on seeds never used for choosing the params
(``--seed``).  The issue asks Phi_RAND to be "20 points below F (15 at the very
least)": the 15-point floor is required, the 20 a target, so the verdict is
*meaningful, every target met*, *meaningful* (a required check each passes, the target
not), or *NOT meaningful* (a required check fails).

``python -m lfo.evaluation.scenario REPORT.json [--json OUT.json] [--text OUT.txt]`` re-judges a
saved check (``lfo scenario-check --json``) by the current criteria without re-running
it: the measurements are kept, the verdict recomputed, the report printed (and written
only where asked; exit 0 meaningful, 1 not, 2 bad input).
"""
from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import numpy as np

from .. import config
from ..config import Config
from ..world import policies as registry
from .metrics import mission_performance, versus_expert
from ..world.mission import DEMONSTRATION, aggregate, run_missions, summarize
from ..parallel import batches, imap_ordered
from ..world.policies import fit_switch_rate, switching_intervals

EXPERT, RANDOM = registry.EXPERT, registry.of_kind("random")[0].name


def checked(cfg: Config | None = None) -> tuple[str, ...]:
    """The policies the check runs: F, Phi_RAND and one held controller per controller of
    the library (cfg's; the default library without cfg)."""
    return tuple(e.name for e in registry.of_kind("expert", "random", "held", cfg=cfg))


#: the held controllers and every policy of the default library
HELD = tuple(e.name for e in registry.of_kind("held"))
POLICIES = checked()


class Criteria(NamedTuple):
    """The issue-16 criteria a meaningful mission meets (on held-out seeds)."""

    expert_min: float = 0.85  # F's thwart rate at least this
    held_gap: float = 0.10  # F beats every held controller by at least this, paired interval > 0
    random_gap: float = 0.20  # Phi_RAND at least this below F, paired interval > 0
    random_gap_floor: float = 0.15  # ... "at the very least" (reported as the weaker pass)
    min_share: float = 0.03  # every controller F runs at least this share of F's time
    min_episodes: int = 400  # episodes per policy for the numbers to be evidence
    min_missions: int = 10  # missions behind a paired interval for it to count (1 gives zero width)


CRITERIA = Criteria()


def _run(runs: list[tuple[str, int]], cfg: Config, rate: float) -> list:
    """Pure task: (policy, mission) runs stepped as one batch (each policy on its own rows)
    -> each run's (summary, sojourns)."""
    built = {kind: registry.build(kind, cfg, rate=rate) for kind in dict.fromkeys(k for k, _ in runs)}
    recs = run_missions(cfg, [m for _, m in runs], registry.Mixed([built[k] for k, _ in runs]), DEMONSTRATION)
    return [(summarize(rec, cfg), switching_intervals(rec.controller, cfg.robot.dt)[0]) for rec in recs]


def _runs(cfg: Config, kinds: tuple[str, ...], rate: float, missions: list[int], workers: int | None
          ) -> dict[str, list]:
    """Every policy of ``kinds`` on every mission, the runs in batches that mix policies."""
    runs = [(k, m) for k in kinds for m in missions]
    work = batches(runs, workers)
    out: dict[str, list] = {k: [] for k in kinds}
    for batch, results in zip(work, imap_ordered(partial(_run, cfg=cfg, rate=rate), work, workers,
                                                  desc=" ".join(kinds) if len(kinds) == 1 else "policies", size=len)):
        for (kind, _), r in zip(batch, results):
            out[kind].append(r)
    return out


def _policy_report(summaries, expert_summaries, boot_seed: int, samples: int) -> dict[str, Any]:
    """:func:`lfo.evaluation.metrics.mission_performance` (the evaluate stage's definition and keys)
    plus the totals of :func:`lfo.world.mission.aggregate` and the paired difference policy - F."""
    def perf(ss):
        return mission_performance([s.thwarted for s in ss], [s.breached for s in ss], [s.censored for s in ss],
                                   samples, boot_seed)
    agg = aggregate(summaries)
    rep = {**perf(summaries), **{k: v for k, v in agg.items() if k not in ("thwart_rate",)}}
    rep["vs_expert"] = versus_expert(rep, perf(expert_summaries), samples, boot_seed)
    return rep


def scenario_check(cfg: Config, min_episodes: int = 200, workers: int | None = None, seed: int | None = None,
                   policies: tuple[str, ...] | None = None, bootstrap_samples: int = 10000) -> dict[str, Any]:
    """Run every policy of ``policies`` (default :func:`checked`; F always first:
    Phi_RAND's rate is fitted to it) on the same ``ceil(min_episodes / episodes_per_mission)`` missions; ``seed``
    replaces the root seed (missions never used for tuning)."""
    if seed is not None:
        cfg = config.replace(cfg, seed=int(seed))
    policies = checked(cfg) if policies is None else policies
    n_missions = -(-min_episodes // cfg.mission.episodes_per_mission)
    missions = list(range(n_missions))
    runs = _runs(cfg, (EXPERT,), 0.0, missions, workers)
    rate = fit_switch_rate(np.concatenate([iv for _, iv in runs[EXPERT]]))
    runs.update(_runs(cfg, tuple(k for k in policies if k != EXPERT), rate, missions, workers))
    expert = [s for s, _ in runs[EXPERT]]
    reps = {kind: _policy_report([s for s, _ in r], expert, cfg.seed, bootstrap_samples) for kind, r in runs.items()}
    rep = {"seed": cfg.seed, "missions": n_missions, "random_switch_rate": rate, "policies": reps}
    rep["verdict"] = verdict(rep)
    return rep


def verdict(rep: dict[str, Any], crit: Criteria = CRITERIA) -> dict[str, Any]:
    """Each criterion with its pass/fail, and ``meaningful`` = all pass.  ``rep`` needs
    ``missions`` and ``policies`` -> name -> mission_performance, vs_expert {difference,
    ci95_bootstrap} (policy - F), episodes, collisions, arena_exits, qp_infeasible,
    controller_share (for F).  A paired interval from fewer than ``crit.min_missions``
    missions is not evidence (with one mission it has zero width): its checks fail."""
    pol = rep["policies"]
    f = pol[EXPERT]
    checks: dict[str, bool] = {}
    enough = rep.get("missions", 0) >= crit.min_missions

    targets: set[str] = set()  # checks that are targets, not requirements

    def below_f(kind: str, gap: float) -> bool:  # F - policy >= gap and its interval excludes 0
        d = pol[kind]["vs_expert"]
        return enough and -d["difference"] >= gap and d["ci95_bootstrap"][1] < 0

    checks[f"F thwart rate >= {crit.expert_min:.2f}"] = f["mission_performance"] >= crit.expert_min
    held = [f"held_{c}" for c in f["controller_share"]]  # the library the check ran
    for kind in held:
        if kind in pol:
            checks[f"F - {kind} >= {crit.held_gap:.2f}, interval > 0"] = below_f(kind, crit.held_gap)
    if RANDOM in pol:
        name = f"F - {RANDOM} >= {crit.random_gap:.2f}, interval > 0 (target)"
        checks[name] = below_f(RANDOM, crit.random_gap)
        targets.add(name)
        checks[f"F - {RANDOM} >= {crit.random_gap_floor:.2f} (the very least), interval > 0"] = below_f(
            RANDOM, crit.random_gap_floor)
    from ..world.expert import RULES  # the controllers F runs (an added one is never F's)
    runs = {r[3] for r in RULES}
    checks[f"every controller >= {crit.min_share:.0%} of F's time"] = (
        min(v for c, v in f["controller_share"].items() if c in runs) >= crit.min_share)
    checks["0 collisions, exits and infeasible QPs, every policy"] = all(
        p["collisions"] == 0 and p["arena_exits"] == 0 and p["qp_infeasible"] == 0 for p in pol.values())
    checks[f">= {crit.min_episodes} episodes per policy"] = all(p["episodes"] >= crit.min_episodes
                                                                for p in pol.values())
    all_policies = {EXPERT, RANDOM, *held} <= set(pol)
    count = {5: "five"}.get(len(held), str(len(held)))
    checks[f"every policy run (F, Phi_RAND, the {count} held controllers)"] = all_policies
    meaningful = all(ok for name, ok in checks.items() if name not in targets)
    return {"checks": checks, "targets": sorted(targets), "meaningful": meaningful,
            "targets_met": meaningful and all(checks[name] for name in targets)}


def verdict_line(v: dict[str, Any]) -> str:
    if not v["meaningful"]:
        return "verdict: NOT meaningful (a required check fails)"
    if v["targets_met"]:
        return "verdict: meaningful, every target met"
    missed = [name.removesuffix(" (target)") for name in v["targets"] if not v["checks"][name]]
    return "verdict: meaningful (every required check passes; target not met: " + "; ".join(missed) + ")"


def _iv(x) -> str:
    return f"[{x[0]:.3f}, {x[1]:.3f}]"


def format_report(rep: dict[str, Any]) -> str:
    pol = rep["policies"]
    f = pol[EXPERT]
    lines = [f"scenario check: seed {rep['seed']}, {rep['missions']} missions, "
             f"{f['episodes']} episodes per policy (same missions for every policy)",
             f"{'policy':24s}{'thwart':>7s}{'decided':>8s}  {'Wilson 95%':16s}{'mission bootstrap':18s}"
             f"{'policy - F [95%]':>26s}{'coll':>6s}{'exits':>6s}{'infQP':>6s}{'min d [m]':>10s}"]
    for kind, p in pol.items():
        d = p["vs_expert"]
        diff = "" if kind == EXPERT else (f"{d['difference']:+.3f} "
                                          f"[{d['ci95_bootstrap'][0]:+.3f}, {d['ci95_bootstrap'][1]:+.3f}]")
        lines.append(f"{kind:24s}{p['mission_performance']:7.3f}{p['decided']:8d}  {_iv(p['ci95_wilson']):16s}"
                     f"{_iv(p['ci95_bootstrap']):18s}{diff:>26s}{p['collisions']:6d}{p['arena_exits']:6d}"
                     f"{p['qp_infeasible']:6d}{p['min_separation']:10.3f}")
    lines.append("F's share of time per controller: " + ", ".join(
        f"{name} {share:.3f}" for name, share in f["controller_share"].items()))
    lines.append(f"Phi_RAND switch rate (MLE on F's intervals): {rep['random_switch_rate']:.4f} 1/s")
    if rep["missions"] < CRITERIA.min_missions:
        lines.append(f"note: {rep['missions']} missions: the mission-bootstrap and paired intervals need at "
                     f"least {CRITERIA.min_missions} (use --episodes >= 400); their checks fail")
    v = rep["verdict"]
    for name, ok in v["checks"].items():
        lines.append(f"  [{'pass' if ok else 'FAIL'}] {name}")
    lines.append(verdict_line(v))
    return "\n".join(lines)


_NUMBER = (int, float)
#: what a saved check must hold for the verdict and the report (field -> kind)
_REPORT_FIELDS = {"seed": "int", "missions": "int", "random_switch_rate": "number", "policies": "dict"}
_POLICY_FIELDS = {"mission_performance": "number", "decided": "int", "episodes": "int", "collisions": "int",
                  "arena_exits": "int", "qp_infeasible": "int", "min_separation": "number",
                  "ci95_wilson": "interval", "ci95_bootstrap": "interval", "vs_expert": "dict"}


def _kind_ok(value: Any, kind: str) -> bool:
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "number":
        return isinstance(value, _NUMBER) and not isinstance(value, bool)
    if kind == "interval":
        return isinstance(value, list) and len(value) == 2 and all(_kind_ok(v, "number") for v in value)
    return isinstance(value, dict)


def rejudge(path: str) -> dict[str, Any]:
    """A saved check (``lfo scenario-check --json``) with its verdict recomputed by the
    current criteria; raises :class:`~lfo.errors.LfoError` naming the file, the policy
    and the field of anything the verdict or the report cannot use."""
    import json

    from ..errors import LfoError
    from ..io.files import read_text
    try:
        rep = json.loads(read_text(path))
    except (OSError, ValueError) as exc:
        raise LfoError(f"{path}: cannot read a scenario check ({exc})") from exc

    def bad(where: str, kind: str, value: Any = None, missing: bool = False) -> LfoError:
        what = "missing" if missing else f"{value!r} is not {'an' if kind[0] in 'aeiou' else 'a'} {kind}"
        return LfoError(f"{path}: {where}: {what} (not a report of lfo scenario-check --json?)")

    if not isinstance(rep, dict):
        raise bad("the file", "dict", rep)
    for field, kind in _REPORT_FIELDS.items():
        if field not in rep:
            raise bad(field, kind, missing=True)
        if not _kind_ok(rep[field], kind):
            raise bad(field, kind, rep[field])
    if EXPERT not in rep["policies"]:
        raise bad(f"policies.{EXPERT}", "dict", missing=True)
    for name, pol in rep["policies"].items():
        if not isinstance(pol, dict):
            raise bad(f"policies.{name}", "dict", pol)
        fields = dict(_POLICY_FIELDS, **({"controller_share": "dict"} if name == EXPERT else {}))
        for field, kind in fields.items():
            if field not in pol:
                raise bad(f"policies.{name}.{field}", kind, missing=True)
            if not _kind_ok(pol[field], kind):
                raise bad(f"policies.{name}.{field}", kind, pol[field])
        for field, kind in (("difference", "number"), ("ci95_bootstrap", "interval")):
            value = pol["vs_expert"].get(field)
            if not _kind_ok(value, kind):
                raise bad(f"policies.{name}.vs_expert.{field}", kind, value, missing=value is None)
    share = rep["policies"][EXPERT]["controller_share"]
    # the library the check ran: its held controllers (the default library's if none was run)
    ran = [name[len("held_"):] for name in rep["policies"] if name.startswith("held_")]
    for ctrl in ran or [name[len("held_"):] for name in HELD]:
        if not _kind_ok(share.get(ctrl), "number"):
            raise bad(f"policies.{EXPERT}.controller_share.{ctrl}", "number", share.get(ctrl),
                      missing=ctrl not in share)
    return {**rep, "verdict": verdict(rep)}


def main(argv: list[str] | None = None) -> int:
    """Exit 0 if the re-judged check is meaningful, 1 if not, 2 on bad input."""
    import argparse
    import json
    import os
    import sys

    from ..errors import LfoError
    from ..io.atomic import stoppable, write_texts
    ap = argparse.ArgumentParser(prog="python -m lfo.evaluation.scenario",
                                 description="re-judge a saved scenario check by the current criteria "
                                             "(exit 0 meaningful, 1 not, 2 bad input)")
    ap.add_argument("report", help="JSON written by lfo scenario-check --json (read only)")
    ap.add_argument("--json", default=None, help="write the re-judged report as JSON here (may be the input)")
    ap.add_argument("--text", default=None, help="write the text report here")
    args = ap.parse_args(argv)
    try:
        with stoppable():
            rep = rejudge(args.report)
            text = format_report(rep)
            targets = [(t, body) for t, body in ((args.json, json.dumps(rep, indent=2)), (args.text, text + "\n"))
                       if t]
            for target, _ in targets:
                if os.path.isdir(target):
                    raise LfoError(f"{target}: is a folder, not a file to write")
            try:
                write_texts(targets)  # both files or neither (short of a failing rename)
            except OSError as exc:
                raise LfoError(f"cannot write {exc.filename}: {exc.strerror}") from exc
    except LfoError as exc:
        print(f"python -m lfo.evaluation.scenario: error: {exc}", file=sys.stderr)
        return 2
    print(text)
    return 0 if rep["verdict"]["meaningful"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
