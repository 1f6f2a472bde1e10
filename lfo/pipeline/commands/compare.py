"""`lfo compare`: gather the finished experiments of sweep files from
``dvc exp show --json --all-commits`` into ``<out>/<study>/``: table.md, table.csv,
points.csv (every override of every point), sweep.yaml (the definition) and plot.png;
and ``<out>/README.md`` indexing every study there.  Reads only stored experiments, so
it can be re-run alone at any time (or on a saved ``--exp-json``)."""
from __future__ import annotations

import csv
import io
import json
import re
import sys
from pathlib import Path

from ...io import catalog
from ..command import Command


def metric_name(column: str) -> str:
    """A sweep column's name as an MLflow metric name: MLflow accepts only letters, digits,
    ``_ - . : /`` and spaces, so other characters go (``online MAP (paper)`` ->
    ``online MAP paper``)."""
    return " ".join(re.sub(r"[^\w\-.:/ ]", " ", column).split())


def _csv(header, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(["" if v is None else v for v in r] for r in rows)
    return buf.getvalue()


def write_index(out: Path) -> None:
    from ...io.atomic import write_text
    from ...io.files import read_text
    lines = ["# Ablation studies", "", "Made by `lfo sweep sweeps/<study>.yaml` (re-gathered by `lfo compare`); "
             "each folder holds the table (markdown, CSV), the plot, the sweep definition and every point's "
             "overrides.", ""]
    for d in sorted(p.parent for p in out.glob(f"*/{catalog.STUDY_TABLE}")):
        question = read_text(catalog.study_files(d).table).splitlines()[2]
        lines.append(f"* [{d.name}]({d.name}/{catalog.STUDY_TABLE}): {question}")
    write_text(out / catalog.STUDY_INDEX, "\n".join(lines) + "\n")


def run(args) -> int:
    from ...evaluation import plots
    from .. import sweeps as sw
    from ...io.atomic import write_text
    from ...io.files import read_text
    from ..tracking import log_sweep_point
    sweeps = [sw.load(path, args.params) for path in args.sweeps]
    if args.exp_json:
        exp_show = json.loads(read_text(args.exp_json))
    else:
        exp_show = json.loads(sw.dvc("exp", "show", "--json", "--all-commits"))
    out = Path(args.out)
    for s in sweeps:
        rows = sw.gather(s, exp_show)
        folder = out / s.study
        files = catalog.study_files(folder)
        write_text(files.table, sw.markdown(s, rows))
        write_text(files.csv, _csv(*sw.csv_rows(s, rows)))
        write_text(files.points, _csv(*sw.points_rows(s, rows)))
        write_text(files.sweep, read_text(s.path))
        plots.ablation(files.plot, s, rows)
        logged = sum(log_sweep_point(s.study, r.experiment, r.rev, r.params,
                                     {metric_name(k): v for k, v in sw.row_numbers(s, r).items() if v is not None})
                     for r in rows)
        print(f"lfo compare: {s.study}: {len(rows)} points -> {files.table}"
              f" ({logged} new MLflow sweep runs)", file=sys.stderr)
        print(sw.markdown_table(s, rows))
    write_index(out)
    return 0


def add_arguments(p) -> None:
    p.add_argument("sweeps", nargs="+", help="sweep definitions (sweeps/*.yaml)")
    p.add_argument("--out", default=catalog.ABLATIONS, help="folder of the study tables")
    p.add_argument("--exp-json", default=None, help="read a saved `dvc exp show --json --all-commits`")


COMMAND = Command("compare", f"ablations: gather finished sweep experiments into {catalog.ABLATIONS}", add_arguments,
                  run)
main = COMMAND.main
