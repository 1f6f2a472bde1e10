"""End to end: the real `dvc repro` on a copy of the repository at tiny params, with a
real MLflow store; then a second `dvc repro` must run nothing."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .conftest import ROOT

STAGES = {"simulate", "extract", "label", "validate", "train_gt", "train_imm", "train_imm_smoothed", "evaluate"}
TINY = {
    "mission": {"n_missions": 2, "episodes_per_mission": 2},
    "imm": {"batch_missions": 1},
    "validation": {"n_sequences": 1, "duration_s": 4.0, "sweep_min_sojourn_s": [0.5, 2.0],
                   "sweep_sigma_z": [0.01, 0.02]},
    "train": {"epochs": 2},
    "evaluate": {"n_missions": 1, "episodes_per_mission": 2, "animation_seconds": 2.0},
}


def _run(cmd, cwd, env):
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    assert out.returncode == 0, f"{cmd} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out.stdout + out.stderr


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    dst = tmp_path_factory.mktemp("repo")
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        if f.startswith(("data/", "reports/")) or f == "dvc.lock":
            continue
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    params = yaml.safe_load((dst / "params.yaml").read_text())
    for section, values in TINY.items():
        params[section].update(values)
    (dst / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {k: v for k, v in os.environ.items() if k not in ("LFO_TRACKING", "MLFLOW_TRACKING_URI", "DVC_ROOT")}
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["LFO_WORKERS"] = "2"
    git = ["git", "-c", "user.name=lfo-test", "-c", "user.email=test@lfo"]
    _run(["git", "init", "-q"], dst, env)
    _run(git + ["add", "-A"], dst, env)
    _run(git + ["commit", "-qm", "copy"], dst, env)
    first = _run(["dvc", "repro"], dst, env)
    return dst, env, first


def test_every_output_and_metric_exists(repo):
    dst, _, first = repo
    for stage in STAGES:
        assert f"Running stage '{stage}'" in first
    for path in ["data/episodes/mission_0000.mcap", "data/episodes/mission_0001.mcap",
                 "data/observations/observations.parquet", "data/observations/truth.parquet",
                 "data/observations/attacks.parquet", "data/labels/labels.parquet",
                 "data/models/gt/policy.pt", "data/models/imm/policy.pt",
                 "data/evaluate/phi_imm/mission_0000.mcap", "reports/label/inference.png",
                 "reports/label/timeline.png", "reports/validation/timeline.png",
                 "reports/train/gt_curve.png", "reports/evaluate/episode.gif",
                 "reports/evaluate/mission_performance.png", "reports/evaluate/imitation.png",
                 "reports/evaluate/learning_accuracy.png"]:
        assert (dst / path).is_file(), path
    metrics = {m: json.loads((dst / f"reports/{m}").read_text()) for m in
               ["simulate/metrics.json", "extract/metrics.json", "label/metrics.json", "validation/metrics.json",
                "train/gt.json", "train/imm.json", "evaluate/metrics.json"]}
    assert metrics["simulate/metrics.json"]["episodes"] == 4
    assert set(metrics["evaluate/metrics.json"]["policies"]) == {"expert", "phi_gt", "phi_imm", "phi_imm_smoothed",
                                                                  "phi_rand"}
    # the reported inference accuracies, recomputed from the tables by independent code
    import pyarrow.parquet as pq
    truth = pq.read_table(dst / "data/observations/truth.parquet", columns=["controller"]).column(0).to_numpy()
    labels = pq.read_table(dst / "data/labels/labels.parquet")
    for method in ("online", "lagged", "smoothed", "viterbi"):
        pred = labels.column(f"label_{method}").to_numpy()
        rep = metrics["label/metrics.json"][method]
        assert rep["accuracy"] == (pred == truth).mean(), method
        recall = [(pred[truth == c] == c).mean() for c in sorted(set(truth.tolist()))]
        assert rep["balanced_accuracy"] == pytest.approx(sum(recall) / len(recall), abs=1e-12), method
    # the paper's online label is the argmax of the posterior after z(k), the lagged one after z(k+1)
    mu = labels.select([c for c in labels.column_names if c.startswith("mu_") and "_lagged_" not in c
                        and "_smoothed_" not in c]).to_pandas().to_numpy()
    assert (mu.argmax(1) == labels.column("label_online").to_numpy()).all()
    # F's thwart rate and its counts agree
    ev = metrics["evaluate/metrics.json"]["policies"]["expert"]
    assert ev["mission_performance"] == ev["thwarted"] / (ev["thwarted"] + ev["breached"])


def test_mlflow_holds_a_run_per_stage(repo):
    dst, _, _ = repo
    import mlflow
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{dst / 'mlflow.db'}")
    exp = client.get_experiment_by_name("lfo")
    runs = client.search_runs([exp.experiment_id])
    by_stage = {r.data.tags["stage"]: r for r in runs}
    assert set(by_stage) == STAGES
    assert len({r.data.tags["pipeline"] for r in runs}) == 1  # one pipeline execution, one tag
    for stage, r in by_stage.items():
        assert r.data.metrics, stage
        assert r.data.tags["git_commit"] != "unknown"
    assert "mission_performance" in " ".join(by_stage["evaluate"].data.metrics)
    assert by_stage["label"].data.params["imm.stay_probability"] == "0.99"
    models = client.search_logged_models([exp.experiment_id])
    assert len(models) >= 3  # Phi_GT, Phi_IMM, Phi_IMM-smoothed through mlflow.pytorch.log_model


def test_second_repro_is_a_noop_and_params_invalidate_downstream(repo):
    dst, env, _ = repo
    again = _run(["dvc", "repro"], dst, env)
    assert "Running stage" not in again
    params = yaml.safe_load((dst / "params.yaml").read_text())
    params["train"]["learning_rate"] = 0.002
    (dst / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = json.loads(_run(["dvc", "status", "--json"], dst, env).strip().splitlines()[-1])
    assert set(status) == {"train_gt", "train_imm", "train_imm_smoothed", "evaluate"}


TINY_SWEEP = """\
study: tiny
question: Does the stay probability matter at tiny scale?
stages: [label]
vary:
  imm.stay_probability: [0.9, 0.999]
columns:
  - {name: online MAP, metric: "reports/label/metrics.json:online.accuracy"}
  - {name: smoothed, metric: "reports/label/metrics.json:smoothed.accuracy"}
plot:
  x: imm.stay_probability
"""


def test_a_two_point_sweep_queues_runs_and_compares(repo):
    """lfo sweep: two queued DVC experiments, run by the queue, gathered into a table;
    lfo compare alone rebuilds the same table from the stored experiments; each point
    is an MLflow run carrying its swept value."""
    dst, env, _ = repo
    git = ["git", "-c", "user.name=lfo-test", "-c", "user.email=test@lfo"]
    _run(["git", "checkout", "--", "params.yaml"], dst, env)
    (dst / "sweeps").mkdir(exist_ok=True)
    (dst / "sweeps" / "tiny.yaml").write_text(TINY_SWEEP)
    _run(git + ["add", "sweeps/tiny.yaml"], dst, env)
    _run(git + ["commit", "-qm", "tiny sweep"], dst, env)
    _run(["lfo", "sweep", "sweeps/tiny.yaml", "--poll", "1"], dst, env)
    out = dst / "reports" / "ablations" / "tiny"
    table = (out / "table.csv").read_text().splitlines()
    assert table[0] == "point,experiment,imm.stay_probability,online MAP,smoothed"
    assert [line.split(",")[1:3] for line in table[1:]] == [["tiny-0", "0.9"], ["tiny-1", "0.999"]]
    # each row holds its experiment's own metrics, read here from the experiment's commit
    revs = {r.split(",")[1]: r.split(",")[2] for r in (out / "points.csv").read_text().splitlines()[1:]}
    for line in table[1:]:
        cells = line.split(",")
        shown = json.loads(subprocess.run(["git", "show", f"{revs[cells[1]]}:reports/label/metrics.json"], cwd=dst,
                                          capture_output=True, text=True, check=True).stdout)
        assert [float(v) for v in cells[3:]] == [shown["online"]["accuracy"], shown["smoothed"]["accuracy"]]
    assert (out / "plot.png").stat().st_size > 0 and "tiny" in (out.parent / "README.md").read_text()
    first = {f: (out / f).read_bytes() for f in ("table.csv", "table.md", "points.csv")}
    for f in first:
        (out / f).unlink()
    _run(["lfo", "compare", "sweeps/tiny.yaml"], dst, env)
    assert {f: (out / f).read_bytes() for f in first} == first
    import mlflow
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{dst / 'mlflow.db'}")
    exp = client.get_experiment_by_name("lfo")
    for name, value in (("tiny-0", "0.9"), ("tiny-1", "0.999")):
        runs = client.search_runs([exp.experiment_id], f"tags.dvc_exp = '{name}' and tags.stage = 'label'")
        assert len(runs) == 1 and runs[0].data.params["imm.stay_probability"] == value
        assert "smoothed.accuracy" in runs[0].data.metrics
    # one summary run per sweep point, however DVC's run-cache served its stages; not
    # duplicated by the second compare
    sweep_runs = client.search_runs([exp.experiment_id], "tags.stage = 'sweep' and tags.study = 'tiny'")
    assert sorted(r.data.tags["dvc_exp"] for r in sweep_runs) == ["tiny-0", "tiny-1"]
    for r in sweep_runs:
        assert r.data.params["imm.stay_probability"] in ("0.9", "0.999") and "smoothed" in r.data.metrics
