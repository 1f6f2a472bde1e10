"""`lfo results [EXPERIMENT ...]`: the README's headline table, for the workspace's
reports/ or for DVC experiments (or git revisions) side by side.

An experiment's numbers are read from its commit (``git show <rev>:reports/...``), the
commit DVC made for it, so a finished experiment needs nothing in the workspace."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

from ...errors import LfoError
from ...io import catalog
from ...world import policies
from ..command import Command

VARIANTS = catalog.VARIANTS
#: the policies of the evaluate stage, name -> label (the registry's, in its order)
PRETTY = {e.name: e.label for e in policies.of_kind("expert", "learned", "random")}


def _in_reports(path) -> str:
    return Path(path).relative_to(catalog.REPORTS).as_posix()


#: the metrics files the table reads, relative to the reports folder
LABEL, EVALUATE = _in_reports(catalog.LABEL_METRICS), _in_reports(catalog.evaluate_files().metrics)
TRAIN = {v: _in_reports(catalog.train_report(v)) for v in VARIANTS}
FILES = (LABEL, *TRAIN.values(), EVALUATE)


def resolve(name: str) -> str:
    """A DVC experiment's name (newest of that name over all baselines) or any git
    revision -> commit hash."""
    refs = subprocess.run(["git", "for-each-ref", "--sort=-committerdate", "--format=%(refname) %(objectname)",
                           "refs/exps"], capture_output=True, text=True).stdout.split("\n")
    for line in refs:
        if line and line.split()[0].rsplit("/", 1)[-1] == name:
            return line.split()[1]
    out = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{name}^{{commit}}"], capture_output=True,
                         text=True)
    if out.returncode == 0:
        return out.stdout.strip()
    raise LfoError(f"{name!r} is neither a DVC experiment (`dvc exp list --all-commits`) nor a git revision")


def read_reports(rev: str | None, reports: str = catalog.REPORTS) -> dict[str, dict]:
    """The metrics files of the workspace (``rev`` None) or of a commit; a missing file
    reads as {} (its rows print as -)."""
    from ...io.files import read_text
    out = {}
    for f in FILES:
        try:
            if rev is None:
                text = read_text(Path(reports) / f)
            else:
                got = subprocess.run(["git", "show", f"{rev}:{catalog.REPORTS}/{f}"], capture_output=True, text=True)
                if got.returncode != 0:
                    raise OSError(got.stderr)
                text = got.stdout
            out[f] = json.loads(text)
        except (OSError, json.JSONDecodeError):
            out[f] = {}
    return out


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _num(v, fmt="{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


METHODS = (("online", "online MAP, mu after z(k) (the paper's definition)"),
           ("lagged", "one-step lag, mu after z(k+1)"),
           ("smoothed", "forward-backward smoothed MAP"),
           ("viterbi", "Viterbi"))
TRAINED = {e.variant: e.label + e.note for e in policies.learned()}


def _pair(a, b) -> str:
    return "-" if a is None and b is None else f"{_num(a)} / {_num(b)}"


def _interval(ci, fmt="{:.3f}") -> str:
    return "" if not ci or None in ci else " [" + ", ".join(fmt.format(c) for c in ci) + "]"


def rows(m: dict[str, dict]) -> list[tuple[str, str]]:
    """(quantity, value) rows of the README's table (paper column aside): accuracies as
    pooled / class-balanced, mission performance = thwarted / (thwarted + breached) with
    its Wilson and mission-bootstrap intervals, and each policy's paired difference
    from F."""
    label, ev = m[LABEL], m[EVALUATE]
    train = {v: m[TRAIN[v]] for v in VARIANTS}
    pol, vs = ev.get("policies", {}), ev.get("vs_expert", {})
    out = [(f"inference accuracy, {name} (pooled / balanced)",
            _pair(_get(label, k, "accuracy"), _get(label, k, "balanced_accuracy"))) for k, name in METHODS]
    for v, name in TRAINED.items():
        t = train[v]
        out.append((f"test accuracy {name} on its own labels (pooled / balanced)",
                    _pair(t.get("test_accuracy"), t.get("test_balanced_accuracy"))))
        if v != "gt":
            out.append((f"test accuracy {name} vs the true controller", _num(t.get("test_accuracy_vs_truth"))))
    for p in (e.name for e in policies.learned()):
        out.append((f"imitation accuracy {PRETTY[p]}, closed loop vs F in the same state (pooled / balanced)",
                    _pair(_get(pol, p, "imitation_accuracy"), _get(pol, p, "imitation_balanced_accuracy"))))
    n = _num(ev.get("episodes_per_policy"), "{}")
    for p in PRETTY:
        th, dec = _get(pol, p, "thwarted"), _get(pol, p, "decided")
        counts = "" if th is None or dec is None else f" ({th}/{dec})"
        out.append((f"mission performance {PRETTY[p]} ({n} episodes): thwarted/decided, Wilson 95%, "
                    "mission bootstrap 95%",
                    _num(_get(pol, p, "mission_performance")) + counts + _interval(_get(pol, p, "ci95_wilson"))
                    + _interval(_get(pol, p, "ci95_bootstrap"))))
    for p, eq in ev.get("equivalence", {}).items():
        out.append((f"equivalence test: {PRETTY.get(p, p)} - F on {eq.get('missions')} missions (bootstrap 95%), "
                    f"inside ±{eq.get('margin')}?",
                    _num(eq.get("difference"), "{:+.3f}") + _interval(eq.get("ci95_bootstrap"), "{:+.3f}")
                    + (" yes" if eq.get("equivalent") else " no")))
    for p in PRETTY:
        if p != policies.EXPERT:
            out.append((f"{PRETTY[p]} - F, paired over the same missions (bootstrap 95%)",
                        _num(_get(vs, p, "difference"), "{:+.3f}") + _interval(_get(vs, p, "ci95_bootstrap"),
                                                                              "{:+.3f}")))
    rates = ev.get("switch_rates", {})
    out.append(("visible switching rate [1/s]: Phi_RAND fitted / Phi_RAND / F",
                " / ".join(_num(rates.get(k)) for k in ("phi_rand_fitted", "phi_rand_visible", "expert_visible"))))
    return out


def table(columns: dict[str, dict[str, dict]], md: bool = False) -> str:
    names = list(columns)
    body = [rows(columns[n]) for n in names]
    lines = [["quantity", *names], *[[body[0][i][0], *(b[i][1] for b in body)] for i in range(len(body[0]))]]
    if md:
        return "\n".join(["| " + " | ".join(lines[0]) + " |", "|" + "---|" * len(names + [0]),
                          *("| " + " | ".join(r) + " |" for r in lines[1:])])
    widths = [max(len(r[i]) for r in lines) for i in range(len(lines[0]))]
    fmt = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([fmt(lines[0]), "  ".join("-" * w for w in widths), *(fmt(r) for r in lines[1:])])


def run(args) -> int:
    if not args.experiments:
        columns = {"workspace": read_reports(None, args.reports)}
    else:
        columns = {e: read_reports(resolve(e)) for e in args.experiments}
    for name, files in columns.items():
        if not any(files.values()):
            where = args.reports if name == "workspace" else f"the commit of {name}"
            raise LfoError(f"{where}: no report of {', '.join(FILES)} could be read (run dvc repro first?)")
    print(table(columns, args.md))
    return 0


def add_arguments(p) -> None:
    p.add_argument("experiments", nargs="*", metavar="EXPERIMENT",
                   help="DVC experiment names or git revisions (none: the workspace's reports/)")
    p.add_argument("--reports", default=catalog.REPORTS, help="the workspace's reports folder")
    p.add_argument("--md", action="store_true", help="a Markdown table")


COMMAND = Command("results", "the README's headline table, for the workspace or experiments side by side",
                  add_arguments, run)
main = COMMAND.main
