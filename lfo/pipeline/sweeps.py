"""Ablation studies: sweep definitions (``sweeps/*.yaml``), their DVC experiments, and
the comparison tables gathered from ``dvc exp show --json``.

A sweep file::

    study: noise                  # experiment names are <study>-<k>, k = point index
    question: How does ...?       # one sentence; heads the report
    stages: [evaluate]            # DVC stages to reproduce (and what they need)
    base:                         # overrides for every point: the study's scale
      mission.n_missions: 25
    vary:                         # one point per value (several keys: cartesian product)
      noise.sigma_z: [0.0025, 0.01, 0.02, 0.04]
    points:                       # ... or explicit points (instead of vary), each labelled
      - {label: "EM", set: {imm.em_iterations: 5}}
    columns:                      # the table: a name per metric, "<metrics file>:<dotted key>"
      - {name: smoothed, metric: "reports/label/metrics.json:smoothed.accuracy"}
      - {name: Phi_IMM, metric: "...:policies.phi_imm.mission_performance",
         wilson: ["...:policies.phi_imm.thwarted", "...:policies.phi_imm.breached"]}
                                  # optional: a Wilson 95% interval from (successes, failures)
                                  # (dvc exp show drops list-valued metrics such as ci95)
    plot:
      x: noise.sigma_z            # a swept key (numeric axis) or "label" (categories)
      x_label: sigma_z [m]        # optional axis title (default: x)
      log_x: true
      panels: {"Inference accuracy": [smoothed, ...]}  # one subplot per panel

Everything is checked when the file is loaded: unknown keys, keys that are not in
params.yaml and override values that params.yaml would reject all fail naming the
file, the point and the key, before anything is queued.
"""
from __future__ import annotations

import copy
import itertools
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping


from .. import config
from ..errors import LfoError
from ..io import catalog
from ..io.files import read_text
from ..evaluation.metrics import wilson_interval

#: DVC, run as this interpreter's module (the one the project installed)
DVC = [sys.executable, "-m", "dvc"]


def dvc(*args: str, check: bool = True) -> str:
    """``dvc <args>``'s standard output; a failure is an LfoError with DVC's own words."""
    out = subprocess.run([*DVC, *args], capture_output=True, text=True)
    if check and out.returncode != 0:
        raise LfoError(f"`dvc {' '.join(args)}` failed (exit {out.returncode}):\n{out.stdout[-2000:]}{out.stderr[-2000:]}")
    return out.stdout

_TOP = {"study", "question", "stages", "base", "vary", "points", "columns", "plot"}
_PLOT = {"x", "x_label", "log_x", "panels"}


class SweepError(LfoError):
    """A sweep definition that cannot run; the message names the file and the key."""


@dataclass(frozen=True)
class Column:
    name: str
    metric: str  # "<metrics file>:<dotted key>"
    wilson: tuple[str, str] | None = None  # (successes, failures) metrics of a Wilson interval


@dataclass(frozen=True)
class Point:
    index: int
    label: str
    overrides: tuple[tuple[str, Any], ...]  # base then the point's own, in order
    resolved: tuple[tuple[str, Any], ...]  # every key any point sets, as this point has it

    def value(self, key: str) -> Any:
        return dict(self.resolved).get(key)


@dataclass(frozen=True)
class Sweep:
    path: str
    study: str
    question: str
    stages: tuple[str, ...]
    points: tuple[Point, ...]
    swept: tuple[str, ...]  # the keys that differ between points
    columns: tuple[Column, ...]
    plot_x: str
    x_label: str
    log_x: bool
    panels: tuple[tuple[str, tuple[str, ...]], ...]

    def experiment(self, point: Point) -> str:
        return f"{self.study}-{point.index}"


def _format(value: Any) -> str:
    """A value in the override grammar of ``dvc exp run -S key=value``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_format(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def set_overrides(point: Point) -> list[str]:
    """``key=value`` strings for ``dvc exp run -S``."""
    return [f"{k}={_format(v)}" for k, v in point.overrides]


def _apply(params: dict, overrides: Mapping[str, Any], where: str) -> dict:
    out = copy.deepcopy(params)
    for key, value in overrides.items():
        node, parts = out, key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise SweepError(f"{where}: {key!r} is not a key of {catalog.PARAMS}")
            node = node[part]
        if parts[-1] not in node:
            raise SweepError(f"{where}: {key!r} is not a key of {catalog.PARAMS}")
        node[parts[-1]] = value
    return out


def _get(params: Mapping[str, Any], key: str) -> Any:
    node: Any = params
    for part in key.split("."):
        node = node.get(part) if isinstance(node, Mapping) else None
    return node


def _label(overrides: Mapping[str, Any]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={_format(v)}" for k, v in overrides.items())


def _read_yaml(path: str | Path, what: str):
    try:
        return config.read_yaml(read_text(path), str(path))
    except OSError as exc:
        raise SweepError(f"{path}: cannot read {what}: {exc}") from exc
    except config.ConfigError as exc:
        raise SweepError(str(exc)) from exc


def load(path: str | Path, params_path: str | Path = catalog.PARAMS) -> Sweep:
    path = Path(path)
    raw = _read_yaml(path, "the sweep")
    if not isinstance(raw, dict):
        raise SweepError(f"{path}: a sweep is a mapping with keys {sorted(_TOP)}")
    unknown = set(raw) - _TOP
    if unknown:
        raise SweepError(f"{path}: unknown key(s) {sorted(unknown)}; allowed: {sorted(_TOP)}")
    for key in ("study", "question", "stages", "columns", "plot"):
        if key not in raw:
            raise SweepError(f"{path}: missing key {key!r}")
    study = str(raw["study"])
    if not study.replace("_", "").isalnum():
        raise SweepError(f"{path}: study {study!r} must be letters, digits and underscores")
    if ("vary" in raw) == ("points" in raw):
        raise SweepError(f"{path}: give exactly one of 'vary' (a grid) or 'points' (a list)")
    base = dict(raw.get("base") or {})
    if "vary" in raw:
        vary = raw["vary"]
        if not isinstance(vary, dict) or not vary or not all(isinstance(v, list) and v for v in vary.values()):
            raise SweepError(f"{path}: 'vary' maps each params key to a non-empty list of values")
        own = [dict(zip(vary, combo)) for combo in itertools.product(*vary.values())]
        labels = [_label(o) for o in own]
    else:
        if not isinstance(raw["points"], list) or not raw["points"]:
            raise SweepError(f"{path}: 'points' is a non-empty list of {{label, set}}")
        own, labels = [], []
        for i, pt in enumerate(raw["points"]):
            if not isinstance(pt, dict) or set(pt) - {"label", "set"} or not isinstance(pt.get("set", {}), dict):
                raise SweepError(f"{path}: points[{i}] must be {{label: ..., set: {{key: value}}}}")
            own.append(dict(pt.get("set") or {}))
            labels.append(str(pt.get("label") or _label(own[-1])))
    params = _read_yaml(params_path, "parameter file")
    every = list(dict.fromkeys([*base, *(k for o in own for k in o)]))
    points = []
    for i, (o, label) in enumerate(zip(own, labels)):
        merged = {**base, **o}
        where = f"{path}: point {i} ({label})"
        full = _apply(params, merged, where)
        try:
            config.from_dict(full, source=where)
        except config.ConfigError as exc:
            raise SweepError(str(exc)) from exc
        points.append(Point(i, label, tuple(merged.items()), tuple((k, _get(full, k)) for k in every)))
    swept = tuple(k for k in every if len({_format(p.value(k)) for p in points}) > 1)
    columns = []
    for i, c in enumerate(raw["columns"] or []):
        if not isinstance(c, dict) or set(c) - {"name", "metric", "wilson"} or not {"name", "metric"} <= set(c):
            raise SweepError(f"{path}: columns[{i}] must be {{name, metric[, wilson]}}")
        w = c.get("wilson")
        if w is not None and (not isinstance(w, list) or len(w) != 2):
            raise SweepError(f"{path}: columns[{i}].wilson must be [successes metric, failures metric]")
        for spec in [c["metric"], *(w or [])]:
            if ":" not in str(spec):
                raise SweepError(f"{path}: columns[{i}]: {spec!r} must be '<metrics file>:<dotted key>'")
        columns.append(Column(str(c["name"]), str(c["metric"]), tuple(map(str, w)) if w else None))
    names = [c.name for c in columns]
    plot = raw["plot"] or {}
    if set(plot) - _PLOT:
        raise SweepError(f"{path}: plot: unknown key(s) {sorted(set(plot) - _PLOT)}; allowed: {sorted(_PLOT)}")
    x = str(plot.get("x", "label"))
    if x != "label" and x not in swept:
        raise SweepError(f"{path}: plot.x {x!r} is neither 'label' nor a swept key {list(swept)}")
    panels = []
    for title, cols in (plot.get("panels") or {"": names}).items():
        missing = [c for c in cols if c not in names]
        if missing:
            raise SweepError(f"{path}: plot.panels[{title!r}] names unknown columns {missing}")
        panels.append((str(title), tuple(cols)))
    stages = raw["stages"]
    if isinstance(stages, str):
        stages = [stages]
    return Sweep(str(path), study, str(raw["question"]).strip(), tuple(stages), tuple(points), swept,
                 tuple(columns), x, str(plot.get("x_label", x)), bool(plot.get("log_x", False)), tuple(panels))


# --------------------------------------------------------------------- gathering
def _lookup(data: Mapping[str, Any], spec: str) -> Any:
    """``"<file>:<a.b.c>"`` in one experiment's ``data`` of ``dvc exp show --json``."""
    file, _, dotted = spec.partition(":")
    return _get(((data.get("metrics") or {}).get(file) or {}).get("data"), dotted)


def experiments(exp_show: list[dict]) -> dict[str, dict]:
    """name -> ``data`` of every experiment in ``dvc exp show --json`` output (the newest
    when a name appears under several baselines)."""
    found: dict[str, dict] = {}
    for baseline in exp_show:
        for exp in baseline.get("experiments") or []:
            for rev in exp.get("revs") or []:
                data, name = rev.get("data"), rev.get("name") or exp.get("name")
                if not data or not name or rev.get("error"):
                    continue
                old = found.get(name)
                if old is None or (data.get("timestamp") or "") > (old.get("timestamp") or ""):
                    found[name] = data
    return found


@dataclass(frozen=True)
class Row:
    point: Point
    experiment: str
    rev: str | None
    values: dict[str, float | None]
    intervals: dict[str, tuple[float, float] | None]
    params: dict  # the experiment's params.yaml


def gather(sweep: Sweep, exp_show: list[dict]) -> list[Row]:
    """One row per point, in point order; a point without a finished experiment raises."""
    found = experiments(exp_show)
    rows, missing = [], []
    for p in sweep.points:
        name = sweep.experiment(p)
        data = found.get(name)
        if data is None:
            missing.append(name)
            continue
        params = ((data.get("params") or {}).get(catalog.PARAMS) or {}).get("data") or {}
        for key, want in p.overrides:  # the experiment must be the one this file defines
            node = _get(params, key)
            if _format(node) != _format(want):
                raise SweepError(f"{sweep.path}: experiment {name} has {key}={_format(node)}, the sweep "
                                 f"says {_format(want)}: re-run `lfo sweep {sweep.path}`")
        values, intervals = {}, {}
        for c in sweep.columns:
            v = _lookup(data, c.metric)
            values[c.name] = float(v) if isinstance(v, (int, float)) else None
            intervals[c.name] = None
            if c.wilson:
                k, f = (_lookup(data, spec) for spec in c.wilson)
                if isinstance(k, (int, float)) and isinstance(f, (int, float)):
                    intervals[c.name] = wilson_interval(int(k), int(k) + int(f))
        rows.append(Row(p, name, data.get("rev"), values, intervals, params))
    if missing:
        raise SweepError(f"{sweep.path}: no finished experiment for {', '.join(missing)} "
                         f"(run `lfo sweep {sweep.path}`)")
    return rows


def table(sweep: Sweep, rows: list[Row]) -> tuple[list[str], list[list[str]]]:
    """Header and formatted cells: the point, its swept values, then every column."""
    header = ["point", *sweep.swept, *(c.name for c in sweep.columns)]
    cells = []
    for r in rows:
        line = [r.point.label, *(_format(r.point.value(k)) for k in sweep.swept)]
        for c in sweep.columns:
            v, ci = r.values[c.name], r.intervals[c.name]
            text = "n/a" if v is None or math.isnan(v) else f"{v:.3f}"
            if ci is not None:
                text += f" [{ci[0]:.3f}, {ci[1]:.3f}]"
            line.append(text)
        cells.append(line)
    return header, cells


def markdown_table(sweep: Sweep, rows: list[Row]) -> str:
    header, cells = table(sweep, rows)
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(out + ["| " + " | ".join(line) + " |" for line in cells])


def markdown(sweep: Sweep, rows: list[Row]) -> str:
    out = [f"# Study `{sweep.study}`", "", sweep.question, "",
           f"Made by `lfo sweep {sweep.path}` then `lfo compare {sweep.path}`; stages "
           f"{', '.join(sweep.stages)}; the overrides of every point are in `{catalog.STUDY_POINTS}`, the sweep "
           f"definition in `{catalog.STUDY_SWEEP}`.", "", markdown_table(sweep, rows), "",
           f"![plot]({catalog.STUDY_PLOT})", ""]
    return "\n".join(out)


def row_numbers(sweep: Sweep, row: Row) -> dict[str, float | None]:
    """A row's unformatted numbers by column name, intervals as <name>_lo / <name>_hi."""
    out: dict[str, float | None] = {}
    for c in sweep.columns:
        out[c.name] = row.values[c.name]
        if c.wilson:
            out[f"{c.name}_lo"], out[f"{c.name}_hi"] = row.intervals[c.name] or (None, None)
    return out


def csv_rows(sweep: Sweep, rows: list[Row]) -> tuple[list[str], list[list[Any]]]:
    """Unformatted numbers for the CSV."""
    numbers = [row_numbers(sweep, r) for r in rows]
    header = ["point", "experiment", *sweep.swept, *(numbers[0] if numbers else [])]
    return header, [[r.point.label, r.experiment, *(_format(r.point.value(k)) for k in sweep.swept), *n.values()]
                    for r, n in zip(rows, numbers)]


def points_rows(sweep: Sweep, rows: list[Row]) -> tuple[list[str], list[list[Any]]]:
    """Every key any point sets, as each experiment had it, with its commit."""
    keys = [k for k, _ in sweep.points[0].resolved]
    return (["point", "experiment", "rev", *keys],
            [[r.point.label, r.experiment, r.rev, *(_format(r.point.value(k)) for k in keys)] for r in rows])
