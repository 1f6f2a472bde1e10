"""The lfo command line: lfo <command> [options].

Each pipeline stage is a command here, and stages/<name>.py runs exactly it; each
command is a module of lfo/pipeline/commands with its own options (lfo <command> --help).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ..io.catalog import ABLATIONS, EPISODES, OBSERVATIONS

DESCRIPTION = __doc__.strip() + """

Every option's default is shown by lfo <command> --help."""

#: command -> (its module in lfo.pipeline.commands, its one-line help: the module's COMMAND.help,
#: repeated here so that listing the commands imports none of them; tests/test_cli.py compares them)
COMMANDS = {
    "scenario-check": ("scenario_check", "F, Phi_RAND and each held controller on the same missions: thwart rates, "
                                         "paired gaps, safety"),
    "simulate": ("simulate", f"expert missions -> {EPISODES}/*.mcap"),
    "extract": ("extract", f"MCAP missions -> {OBSERVATIONS}/*.parquet"),
    "label": ("label", "IMM filter bank: infer the controller at every step"),
    "validate": ("validate", "the paper's IMM validation (fig. 4): random switching, no mission"),
    "train": ("train", "learn Phi_GT, Phi_IMM or Phi_IMM-smoothed (MLP controller-selection policy)"),
    "evaluate": ("evaluate", "closed loop: F, Phi_GT, Phi_IMM, Phi_IMM-smoothed, Phi_RAND on the evaluation missions"),
    "sweep": ("sweep", "ablations: queue and run one DVC experiment per sweep point, then compare"),
    "compare": ("compare", f"ablations: gather finished sweep experiments into {ABLATIONS}"),
    "results": ("results", "the README's headline table, for the workspace or experiments side by side"),
    "robotarium": ("robotarium", "the real Robotarium: export an experiment, check it in rps, import its recording, "
                                 "compare rps-run with lfo-run missions"),
}


def command_module(name: str):
    """The module of command ``name`` (imported now, and only it)."""
    return importlib.import_module(f"lfo.pipeline.commands.{COMMANDS[name][0]}")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lfo", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, metavar="<command>")
    for name, (_, help) in COMMANDS.items():
        sub.add_parser(name, help=help, add_help=False)
    return ap


def main(argv: list[str] | None = None) -> int:
    """``lfo <command> ...``: that command's ``main`` (lfo/pipeline/command.py); ``lfo``,
    ``lfo --help`` or an unknown command: the list of commands, or argparse's error."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in COMMANDS:
        return command_module(argv[0]).main(argv[1:])
    args = _parser().parse_args(argv)  # the help or argparse's error (and exit), or e.g. `lfo -- simulate`
    return command_module(args.command).main(argv[argv.index(args.command) + 1:])


if __name__ == "__main__":
    sys.exit(main())
