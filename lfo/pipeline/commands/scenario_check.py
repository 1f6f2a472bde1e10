"""`lfo scenario-check`: is the scenario meaningful at these params?"""
from __future__ import annotations

from ... import config
from . import workers


def run(args) -> int:
    import json

    from ...evaluation.scenario import format_report, scenario_check
    rep = scenario_check(config.load(args.params), args.episodes, workers(args), seed=args.seed)
    print(format_report(rep))
    if args.json:
        from ...io.atomic import write_text
        write_text(args.json, json.dumps(rep, indent=2))
    return 0 if rep["verdict"]["meaningful"] else 1  # usable as a gate
