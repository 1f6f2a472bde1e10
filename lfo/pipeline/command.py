"""What every ``lfo`` command shares: its parser's options (``--params``, ``--workers``)
and help format, and the wrapper that runs it (a bad input: one line, exit 2; SIGINT
and SIGTERM: every atomic output removes its temp file).

Each command module in lfo/pipeline/commands/ defines ``COMMAND`` (a :class:`Command`:
its name, help, ``add_arguments(parser)`` and ``run(args)``) and ``main = COMMAND.main``;
its stage script (stages/<name>.py) calls that ``main`` directly, so a stage's DVC code
deps are its own command's import closure (tests/test_dvc_deps.py), and ``lfo <command>``
(lfo/pipeline/cli.py) calls the same ``main``.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
from dataclasses import dataclass
from typing import Callable

from ..errors import LfoError
from ..io.atomic import Stopped, stoppable
from ..io.catalog import PARAMS


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows every default, except where the help text already names it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or action.required:
            return text
        return super()._get_help_string(action)


def add_params(parser: argparse.ArgumentParser) -> None:
    """``--params``: the parameter file."""
    parser.add_argument("--params", default=PARAMS, help="parameter file")


def workers(args) -> int | None:
    """--workers, else $LFO_WORKERS, else all cores."""
    if args.workers is not None:
        return args.workers
    env = os.environ.get("LFO_WORKERS")
    return int(env) if env else None


@dataclass(frozen=True)
class Command:
    """One ``lfo`` command: ``lfo <name>`` parses with ``add_arguments`` (after
    ``--params``, and ``--workers`` where ``parallel``: only where the work goes through
    lfo.parallel's pool; no ``--params`` where ``params`` is False) and runs ``run(args)``."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    parallel: bool = False
    params: bool = True
    description: str | None = None  # default: help

    def parser(self) -> argparse.ArgumentParser:
        p = argparse.ArgumentParser(prog=f"lfo {self.name}", description=self.description or self.help,
                                    formatter_class=_Help)
        if self.params:
            add_params(p)
        if self.parallel:
            p.add_argument("--workers", type=int, default=None,
                           help="worker processes (default: $LFO_WORKERS, else all cores)")
        p.set_defaults(workers=None)
        self.add_arguments(p)
        return p

    def main(self, argv: list[str] | None = None) -> int:
        """Parse ``argv`` (default: the command line's), run; the exit status."""
        return execute(self.name, self.run, self.parser().parse_args(argv))


def execute(name: str, run: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``run(args)``, with a bad input (:class:`~lfo.errors.LfoError`) said in one line
    (exit 2) and a stop by SIGINT or SIGTERM in one line (exit 128 + the signal);
    anything else is a bug and keeps its traceback."""
    try:
        with stoppable():  # SIGTERM/SIGINT: every atomic output removes its temp file
            return run(args)
    except LfoError as exc:
        print(f"lfo {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lfo {name}: interrupted (SIGINT); no partial output left", file=sys.stderr)
        return 128 + signal.SIGINT
    except Stopped as exc:
        print(f"lfo {name}: stopped ({signal.Signals(exc.signum).name}); no partial output left", file=sys.stderr)
        return 128 + exc.signum
