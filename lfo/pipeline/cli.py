"""The lfo command line: lfo <command> [options].

Each pipeline stage is a command here, and stages/<name>.py runs exactly it; the
commands live in lfo/commands (one module each); this module only parses.
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys

from ..errors import LfoError
from ..io.atomic import Stopped, stoppable


DESCRIPTION = __doc__.strip() + """

Every option's default is shown by lfo <command> --help."""


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows every default, except where the help text already names it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or action.required:
            return text
        return super()._get_help_string(action)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lfo", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, metavar="<command>")

    def cmd(name: str, func, help: str, parallel: bool = False):
        p = sub.add_parser(name, help=help, description=help, formatter_class=_Help)
        p.add_argument("--params", default="params.yaml", help="parameter file")
        if parallel:  # only where the work goes through lfo.parallel's pool
            p.add_argument("--workers", type=int, default=None,
                           help="worker processes (default: $LFO_WORKERS, else all cores)")
        p.set_defaults(module=func, workers=None)
        return p

    sc = cmd("scenario-check", "scenario_check",
             "F, Phi_RAND and each held controller on the same missions: thwart rates, paired gaps, safety",
             parallel=True)
    sc.add_argument("--episodes", type=int, default=400,
                    help="at least this many episodes per policy (the verdict asks for 400)")
    sc.add_argument("--json", default=None, help="also write the report as JSON here")
    sc.add_argument("--seed", type=int, default=None,
                    help="root seed of the missions (default: params.yaml's); report on seeds never tuned on")
    sim = cmd("simulate", "simulate", "expert missions -> data/episodes/*.mcap", parallel=True)
    sim.add_argument("--out", default="data/episodes", help="folder of the mission MCAP files")
    sim.add_argument("--metrics", default="reports/simulate/metrics.json", help="metrics file")
    ex = cmd("extract", "extract", "MCAP missions -> data/observations/*.parquet", parallel=True)
    ex.add_argument("--episodes", default="data/episodes", help="folder of the mission MCAP files")
    ex.add_argument("--out", default="data/observations", help="folder of the parquet tables")
    ex.add_argument("--metrics", default="reports/extract/metrics.json", help="metrics file")
    lb = cmd("label", "label", "IMM filter bank: infer the controller at every step", parallel=True)
    lb.add_argument("--observations", default="data/observations/observations.parquet", help="observations table")
    lb.add_argument("--truth", default="data/observations/truth.parquet", help="true controllers, for scoring only")
    lb.add_argument("--out", default="data/labels/labels.parquet", help="labels table")
    lb.add_argument("--metrics", default="reports/label/metrics.json", help="headline metrics file")
    lb.add_argument("--figure", default="reports/label/inference.png", help="inference figure (fig. 6)")
    lb.add_argument("--timeline", default="reports/label/timeline.png", help="timeline figure")
    va = cmd("validate", "validate", "the paper's IMM validation (fig. 4): random switching, no mission",
             parallel=True)
    va.add_argument("--out", default="reports/validation", help="folder of the metrics and figures")
    tr = cmd("train", "train", "learn Phi_GT, Phi_IMM or Phi_IMM-smoothed (MLP controller-selection policy)")
    tr.add_argument("--variant", choices=("gt", "imm", "imm_smoothed"), required=True,
                    help="gt: true labels; imm: online IMM labels (the paper); imm_smoothed: smoothed IMM "
                         "labels (required)")
    tr.add_argument("--observations", default="data/observations/observations.parquet", help="observations table")
    tr.add_argument("--truth", default="data/observations/truth.parquet", help="true controllers (gt's labels)")
    tr.add_argument("--labels", default="data/labels/labels.parquet", help="IMM labels (imm, imm_smoothed)")
    tr.add_argument("--out", default=None, help="model folder (default: data/models/<variant>)")
    tr.add_argument("--report", default=None, help="metrics file (default: reports/train/<variant>.json)")
    tr.add_argument("--curve", default=None, help="learning curve (default: reports/train/<variant>_curve.png)")
    ev = cmd("evaluate", "evaluate", "closed loop: F, Phi_GT, Phi_IMM, Phi_IMM-smoothed, Phi_RAND on the "
             "evaluation missions", parallel=True)
    ev.add_argument("--truth", default="data/observations/truth.parquet",
                    help="demonstrations' true controllers (Phi_RAND's switching rate)")
    ev.add_argument("--models", default="data/models", help="folder holding <variant>/policy.npz")
    ev.add_argument("--train-reports", default="reports/train", help="folder of the train stages' reports")
    ev.add_argument("--episodes-out", default="data/evaluate", help="evaluation missions as MCAP")
    ev.add_argument("--out", default="reports/evaluate", help="folder of the metrics and figures")
    swp = cmd("sweep", "sweep", "ablations: queue and run one DVC experiment per sweep point, then compare")
    swp.add_argument("sweeps", nargs="+", help="sweep definitions (sweeps/*.yaml)")
    swp.add_argument("--jobs", type=int, default=1, help="experiments run at once (dvc queue start -j)")
    swp.add_argument("--queue-only", action="store_true", help="only queue; run with `dvc queue start`")
    swp.add_argument("--no-compare", action="store_true", help="do not gather the tables afterwards")
    swp.add_argument("--poll", type=float, default=5.0, help="s between two looks at the queue")
    swp.add_argument("--out", default="reports/ablations", help="folder of the study tables")
    swp.add_argument("--exp-json", default=None, help=argparse.SUPPRESS)
    cmp_ = cmd("compare", "compare", "ablations: gather finished sweep experiments into reports/ablations")
    cmp_.add_argument("sweeps", nargs="+", help="sweep definitions (sweeps/*.yaml)")
    cmp_.add_argument("--out", default="reports/ablations", help="folder of the study tables")
    cmp_.add_argument("--exp-json", default=None, help="read a saved `dvc exp show --json --all-commits`")
    res = cmd("results", "results", "the README's headline table, for the workspace or experiments side by side")
    res.add_argument("experiments", nargs="*", metavar="EXPERIMENT",
                     help="DVC experiment names or git revisions (none: the workspace's reports/)")
    res.add_argument("--reports", default="reports", help="the workspace's reports folder")
    res.add_argument("--md", action="store_true", help="a Markdown table")
    rb = sub.add_parser("robotarium", help="the real Robotarium: export an experiment, check it in rps, import "
                        "its recording, compare rps-run with lfo-run missions",
                        description="the real Robotarium: export an experiment, check it in rps, import its "
                        "recording, compare rps-run with lfo-run missions (README: On the Robotarium)")
    rb.set_defaults(module="robotarium", workers=None)
    act = rb.add_subparsers(dest="action", required=True, metavar="<action>")

    def action(name: str, help: str, params: bool = True):
        p = act.add_parser(name, help=help, description=help, formatter_class=_Help)
        if params:  # check and import read only the folder's own experiment.json / run.json
            p.add_argument("--params", default="params.yaml", help="parameter file")
        return p

    rex = action("export", "an experiment folder the Robotarium runs: main.py, the policy's arrays, lfo_runtime/")
    rex.add_argument("out", metavar="OUT/", help="experiment folder to write")
    rex.add_argument("--policy", default="expert", help="expert, phi_gt, phi_imm or phi_imm_smoothed")
    rex.add_argument("--episodes", type=int, default=None,
                     help="episodes of the mission (default: half what testbed.time_limit_s holds on "
                          "average, time_limit_s * intruders.attack_rate / 2: 10 at default params)")
    rex.add_argument("--mission", type=int, default=0, help="mission index (its seeds; default: 0)")
    rex.add_argument("--purpose", choices=("demonstration", "evaluation"), default=None,
                     help="whose seeds (default: demonstration for the expert, evaluation otherwise)")
    rex.add_argument("--models", default="data/models", help="folder holding <variant>/policy.npz")
    rch = action("check", "run an exported folder in the installed rps, no window: rps's verdict, mission metrics",
                 params=False)
    rch.add_argument("folder", metavar="OUT/", help="experiment folder (lfo robotarium export)")
    rch.add_argument("--run", default=None, help="where the recording goes (default: OUT/run)")
    rch.add_argument("--json", default=None, help="also write the verdict and metrics as JSON here")
    rim = action("import", "a recording (RUN/: the .npy files and run.json) -> an episode MCAP extract accepts",
                 params=False)
    rim.add_argument("run", metavar="RUN/", help="recording folder")
    rim.add_argument("mcap", metavar="OUT.mcap", help="episode file to write")
    rcm = action("compare", "K expert missions run in rps vs in lfo: IMM inference accuracy; Phi_IMM's thwart rate")
    rcm.add_argument("--missions", type=int, default=4, help="missions per side")
    rcm.add_argument("--episodes", type=int, default=5, help="episodes per mission")
    rcm.add_argument("--models", default="data/models", help="folder holding imm/policy.npz")
    rcm.add_argument("--work", default="data/testbed", help="exports, recordings and MCAPs go here")
    rcm.add_argument("--out", default="reports/robotarium/compare.json", help="the comparison as JSON")
    args = ap.parse_args(argv)
    if args.command == "train":
        args.out = args.out or f"data/models/{args.variant}"
        args.report = args.report or f"reports/train/{args.variant}.json"
        args.curve = args.curve or f"reports/train/{args.variant}_curve.png"
    try:
        with stoppable():  # SIGTERM/SIGINT: every atomic output removes its temp file
            return importlib.import_module(f"lfo.pipeline.commands.{args.module}").run(args)
    except LfoError as exc:  # bad input: one line; anything else is a bug and keeps its traceback
        print(f"lfo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lfo {args.command}: interrupted (SIGINT); no partial output left", file=sys.stderr)
        return 128 + signal.SIGINT
    except Stopped as exc:
        print(f"lfo {args.command}: stopped ({signal.Signals(exc.signum).name}); no partial output left",
              file=sys.stderr)
        return 128 + exc.signum


if __name__ == "__main__":
    sys.exit(main())
