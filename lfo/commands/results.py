"""`lfo results [EXPERIMENT ...]`: the README's headline table, for the workspace's
reports/ or for DVC experiments (or git revisions) side by side.

An experiment's numbers are read from its commit (``git show <rev>:reports/...``), the
commit DVC made for it, so a finished experiment needs nothing in the workspace."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

from ..errors import LfoError

VARIANTS = ("gt", "imm", "imm_smoothed")
PRETTY = {"expert": "F", "phi_gt": "Phi_GT", "phi_imm": "Phi_IMM", "phi_imm_smoothed": "Phi_IMM-smoothed",
          "phi_rand": "Phi_RAND"}
FILES = ("label/metrics.json", *(f"train/{v}.json" for v in VARIANTS), "evaluate/metrics.json")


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


def read_reports(rev: str | None, reports: str = "reports") -> dict[str, dict]:
    """The metrics files of the workspace (``rev`` None) or of a commit; a missing file
    reads as {} (its rows print as -)."""
    out = {}
    for f in FILES:
        try:
            if rev is None:
                text = (Path(reports) / f).read_text()
            else:
                got = subprocess.run(["git", "show", f"{rev}:reports/{f}"], capture_output=True, text=True)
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


def rows(m: dict[str, dict]) -> list[tuple[str, str]]:
    """(quantity, value) rows of the README's table (paper column aside)."""
    label, ev = m["label/metrics.json"], m["evaluate/metrics.json"]
    train = {v: m[f"train/{v}.json"] for v in VARIANTS}
    pol = ev.get("policies", {})
    learned = [p for p in ("phi_gt", "phi_imm", "phi_imm_smoothed")]

    def mission(p):
        mp, ci = _get(pol, p, "mission_performance"), _get(pol, p, "ci95_wilson")
        return _num(mp) + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci and None not in ci else "")
    return [
        ("inference accuracy, online MAP (the paper's method)", _num(_get(label, "online", "accuracy"))),
        ("inference accuracy, forward-backward smoothed MAP", _num(_get(label, "smoothed", "accuracy"))),
        ("inference accuracy, Viterbi", _num(_get(label, "viterbi", "accuracy"))),
        ("validation accuracy " + " / ".join(PRETTY[p] for p in learned),
         " / ".join(_num(train[p[4:]].get("validation_accuracy")) for p in learned)),
        ("imitation accuracy " + " / ".join(PRETTY[p] for p in learned) + " (closed loop, vs F in the same state)",
         " / ".join(_num(_get(pol, p, "imitation_accuracy")) for p in learned)),
        *((f"mission performance {PRETTY[p]} ({_num(ev.get('episodes_per_policy'), '{}')} episodes, Wilson 95%)",
           mission(p)) for p in PRETTY),
    ]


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
    print(table(columns, args.md))
    return 0
