"""`lfo scenario-check`: is the scenario meaningful at these params?"""
from __future__ import annotations

from ... import config
from ...io.catalog import PARAMS
from ..command import Command, workers


def run(args) -> int:
    import json

    from ...evaluation.scenario import format_report, scenario_check
    rep = scenario_check(config.load(args.params), args.episodes, workers(args), seed=args.seed)
    print(format_report(rep))
    if args.json:
        from ...io.atomic import write_text
        write_text(args.json, json.dumps(rep, indent=2))
    return 0 if rep["verdict"]["meaningful"] else 1  # usable as a gate


def add_arguments(p) -> None:
    p.add_argument("--episodes", type=int, default=400,
                   help="at least this many episodes per policy (the verdict asks for 400)")
    p.add_argument("--json", default=None, help="also write the report as JSON here")
    p.add_argument("--seed", type=int, default=None,
                   help=f"root seed of the missions (default: {PARAMS}'s); report on seeds never tuned on")


COMMAND = Command("scenario-check", "F, Phi_RAND and each held controller on the same missions: thwart rates, "
                  "paired gaps, safety", add_arguments, run, parallel=True)
main = COMMAND.main
