"""Every path the pipeline reads or writes, defined once (docs/pipeline.md, "Where
everything is").

The commands' defaults are these constants; the files inside a stage's output folder
come from the ``*_files`` functions; :func:`stage_outputs` is what each DVC stage
writes, and dvc.yaml's ``outs``, ``metrics`` and ``plots`` name exactly those paths
(tests/test_catalog.py).  Constants are strings (they are command-line defaults);
functions return :class:`~pathlib.Path`.  Standard library only.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

# ------------------------------------------------------------- the repository
PARAMS = "params.yaml"
DVC_YAML = "dvc.yaml"
DVC_DIR = ".dvc"
#: MLflow's store and its artifacts, at the repository root (lfo/pipeline/tracking.py)
MLFLOW_DB = "mlflow.db"
MLARTIFACTS = "mlartifacts"

# ------------------------------------------------------------------- data/ (DVC)
EPISODES = "data/episodes"  # simulate: one MCAP per demonstration mission
OBSERVATIONS = "data/observations"  # extract: the parquet tables
LABELS = "data/labels"  # label
MODELS = "data/models"  # train_<variant>: <variant>/policy.npz
EVALUATE_EPISODES = "data/evaluate"  # evaluate: <policy>/mission_NNNN.mcap
TESTBED = "data/testbed"  # lfo robotarium compare: exports, recordings, MCAPs (no stage)

#: a trained policy's file in its model folder (format: docs/data.md, lfo/io/policy_file.py)
POLICY_FILE = "policy.npz"

# ------------------------------------------------------------------- reports/ (git)
REPORTS = "reports"
METRICS = "metrics.json"  # a stage's DVC metrics: the headline numbers
DETAIL = "detail.json"  # everything else, beside it (cache: false, in git)
TIMING = "timing.json"  # wall times, beside it (untracked: .gitignore)
#: each stage's report folder
REPORT_DIRS = {"simulate": "reports/simulate", "extract": "reports/extract", "label": "reports/label",
               "validate": "reports/validation", "train": "reports/train", "evaluate": "reports/evaluate"}
ABLATIONS = "reports/ablations"  # lfo sweep / lfo compare: one folder per study, README.md
ROBOTARIUM_COMPARE = "reports/robotarium/compare.json"  # lfo robotarium compare


def mission_path(folder: str | Path, mission: int) -> Path:
    """One mission's MCAP in a folder of missions: ``<folder>/mission_NNNN.mcap``."""
    return Path(folder) / f"mission_{mission:04d}.mcap"


#: the mission files of a folder, as a glob pattern (those :func:`mission_path` names)
MISSION_GLOB = "mission_*.mcap"


def table_path(folder: str | Path, table: str) -> Path:
    """An extracted (or label) table: ``<folder>/<table>.parquet``."""
    return Path(folder) / f"{table}.parquet"


OBSERVATIONS_TABLE = f"{OBSERVATIONS}/observations.parquet"
TRUTH_TABLE = f"{OBSERVATIONS}/truth.parquet"
LABELS_TABLE = f"{LABELS}/labels.parquet"


def model_dir(variant: str, models: str | Path = MODELS) -> Path:
    """A trained variant's model folder (the train stage's DVC output)."""
    return Path(models) / variant


def policy_path(variant: str, models: str | Path = MODELS) -> Path:
    """A trained variant's policy file: ``<models>/<variant>/policy.npz``."""
    return model_dir(variant, models) / POLICY_FILE


def metrics_path(stage: str) -> str:
    """A stage's DVC metrics file: ``reports/<stage folder>/metrics.json``."""
    return f"{REPORT_DIRS[stage]}/{METRICS}"


SIMULATE_METRICS = metrics_path("simulate")
EXTRACT_METRICS = metrics_path("extract")
LABEL_METRICS = metrics_path("label")
LABEL_FIGURE = f"{REPORT_DIRS['label']}/inference.png"  # paper fig. 6
LABEL_TIMELINE = f"{REPORT_DIRS['label']}/timeline.png"


def detail_path(report: str | Path) -> Path:
    """Where a DVC metrics file's detail goes: ``<dir>/metrics.json`` -> ``<dir>/detail.json``,
    ``<dir>/<name>.json`` -> ``<dir>/<name>_detail.json``.  The metrics file keeps the
    headline numbers only, so that ``dvc metrics show`` / ``dvc exp show`` stay readable."""
    report = Path(report)
    return report.with_name(DETAIL if report.stem == Path(METRICS).stem else f"{report.stem}_{DETAIL}")


def timing_path(report: str | Path, variant: str | None = None) -> Path:
    """A stage run's wall times, beside its metrics file: ``<dir>/timing.json``, or
    ``<dir>/<variant>_timing.json`` beside a train report."""
    return Path(report).with_name(TIMING if variant is None else f"{variant}_{TIMING}")


class ValidationFiles(NamedTuple):
    """What ``lfo validate`` writes into its folder."""

    metrics: Path
    timing: Path
    timeline: Path
    sweep_min_sojourn: Path
    sweep_sigma_z: Path


def validation_files(folder: str | Path = REPORT_DIRS["validate"]) -> ValidationFiles:
    folder = Path(folder)
    return ValidationFiles(folder / METRICS, folder / TIMING, folder / "timeline.png",
                           folder / "sweep_min_sojourn.png", folder / "sweep_sigma_z.png")


def train_report(variant: str, folder: str | Path = REPORT_DIRS["train"]) -> Path:
    """A train stage's DVC metrics file: ``reports/train/<variant>.json``."""
    return Path(folder) / f"{variant}.json"


def train_curve(variant: str, folder: str | Path = REPORT_DIRS["train"]) -> Path:
    """A train stage's learning curve: ``reports/train/<variant>_curve.png``."""
    return Path(folder) / f"{variant}_curve.png"


class EvaluateFiles(NamedTuple):
    """What ``lfo evaluate`` writes into its folder (the missions go to data/evaluate)."""

    metrics: Path
    detail: Path
    timing: Path
    mission_performance: Path
    imitation: Path
    learning_accuracy: Path
    animation: Path


def evaluate_files(folder: str | Path = REPORT_DIRS["evaluate"]) -> EvaluateFiles:
    folder = Path(folder)
    return EvaluateFiles(folder / METRICS, folder / DETAIL, folder / TIMING, folder / "mission_performance.png",
                         folder / "imitation.png", folder / "learning_accuracy.png", folder / "episode.gif")


class StudyFiles(NamedTuple):
    """One ablation study's folder (``lfo compare``)."""

    table: Path  # markdown
    csv: Path
    points: Path  # every override of every point
    sweep: Path  # the sweep definition, as it was
    plot: Path


STUDY_TABLE, STUDY_CSV, STUDY_POINTS, STUDY_SWEEP, STUDY_PLOT = "table.md", "table.csv", "points.csv", "sweep.yaml", \
    "plot.png"
#: the index of the studies in the ablations folder
STUDY_INDEX = "README.md"


def study_files(folder: str | Path) -> StudyFiles:
    folder = Path(folder)
    return StudyFiles(*(folder / name for name in (STUDY_TABLE, STUDY_CSV, STUDY_POINTS, STUDY_SWEEP, STUDY_PLOT)))

#: the train stages' variants, as dvc.yaml names them (train_<variant>)
VARIANTS = ("gt", "imm", "imm_smoothed")


def stage_outputs() -> dict[str, dict[str, list[str]]]:
    """What each DVC stage writes, by how dvc.yaml declares it: ``outs`` (a folder
    stands for every file in it), ``metrics`` and ``plots``; ``timing``: the wall-time
    files, declared nowhere (untracked)."""
    def s(*paths) -> list[str]:
        return [str(p) for p in paths]

    v, e = validation_files(), evaluate_files()
    out = {
        "simulate": {"outs": s(EPISODES), "metrics": s(SIMULATE_METRICS),
                     "timing": s(timing_path(SIMULATE_METRICS))},
        "extract": {"outs": s(OBSERVATIONS), "metrics": s(EXTRACT_METRICS),
                    "timing": s(timing_path(EXTRACT_METRICS))},
        "label": {"outs": s(LABELS, detail_path(LABEL_METRICS)), "metrics": s(LABEL_METRICS),
                  "plots": s(LABEL_FIGURE, LABEL_TIMELINE), "timing": s(timing_path(LABEL_METRICS))},
        "validate": {"metrics": s(v.metrics), "plots": s(v.timeline, v.sweep_min_sojourn, v.sweep_sigma_z),
                     "timing": s(v.timing)},
    }
    for variant in VARIANTS:
        report = train_report(variant)
        out[f"train_{variant}"] = {"outs": s(model_dir(variant), detail_path(report)), "metrics": s(report),
                                   "plots": s(train_curve(variant)), "timing": s(timing_path(report, variant))}
    out["evaluate"] = {"outs": s(EVALUATE_EPISODES, e.detail), "metrics": s(e.metrics),
                       "plots": s(e.mission_performance, e.imitation, e.learning_accuracy, e.animation),
                       "timing": s(e.timing)}
    return out
