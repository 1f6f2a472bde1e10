"""The ``lfo`` command line: ``lfo <command> [options]``."""
from __future__ import annotations

import argparse
import json
import sys

from . import config


def _scenario_check(args) -> int:
    from .scenario import format_report, scenario_check
    rep = scenario_check(config.load(args.params), args.episodes, args.workers)
    print(format_report(rep))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rep, fh, indent=2)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lfo", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    sc = sub.add_parser("scenario-check", help="expert vs random thwart rates, shares, safety")
    sc.add_argument("--params", default="params.yaml")
    sc.add_argument("--episodes", type=int, default=200, help="at least this many episodes per policy")
    sc.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    sc.add_argument("--json", default=None, help="also write the report as JSON here")
    sc.set_defaults(func=_scenario_check)
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except config.ConfigError as exc:
        print(f"lfo: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
