"""`lfo scenario-check`: is the scenario meaningful at these params?"""
from __future__ import annotations

from .. import config
from . import workers


def run(args) -> int:
    import json

    from ..scenario import format_report, scenario_check
    rep = scenario_check(config.load(args.params), args.episodes, workers(args), seed=args.seed)
    print(format_report(rep))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rep, fh, indent=2)
    return 0
