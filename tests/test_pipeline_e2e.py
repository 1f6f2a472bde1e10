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
    "evaluate": {"n_missions": 1, "episodes_per_mission": 2, "animation_seconds": 2.0, "equivalence_missions": 2},
}


def _run(cmd, cwd, env):
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    assert out.returncode == 0, f"{cmd} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out.stdout + out.stderr


def copy_repository(dst: Path, overrides: dict) -> dict:
    """The repository's tracked files (no data, reports or lock) in ``dst`` at TINY params
    updated with ``overrides`` (section -> keys), committed in a fresh git repository;
    returns the environment to run its stages in."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    # lfo/ itself as a link to this checkout's package: the stages run this very code, and
    # find its numba kernels already compiled in its __pycache__ (a copied package would
    # compile them again in every copy, ~20 s each)
    (dst / "lfo").symlink_to(ROOT / "lfo", target_is_directory=True)
    for f in files:
        if f.startswith(("data/", "reports/", "lfo/")) or f == "dvc.lock":
            continue
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    params = yaml.safe_load((dst / "params.yaml").read_text())
    for section, values in list(TINY.items()) + list(overrides.items()):
        params[section].update(values)
    (dst / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {k: v for k, v in os.environ.items() if k not in ("LFO_TRACKING", "MLFLOW_TRACKING_URI", "DVC_ROOT")}
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    # one process per stage: the suite already runs a test file on each core, and a stage's
    # pool on top of that oversubscribes them (and, in a fresh clone, compiles the engine's
    # kernels once per pool worker); the pool itself is tested on its own (test_signals,
    # test_episodes_io, test_tracking, test_faults)
    env["LFO_WORKERS"] = "1"
    git = ["git", "-c", "user.name=lfo-test", "-c", "user.email=test@lfo"]
    _run(["git", "init", "-q"], dst, env)
    _run(git + ["add", "-A"], dst, env)
    _run(git + ["commit", "-qm", "copy"], dst, env)
    return env


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    dst = tmp_path_factory.mktemp("repo")
    env = copy_repository(dst, {})
    first = _run(["dvc", "repro"], dst, env)
    return dst, env, first


def test_every_output_and_metric_exists(repo):
    dst, _, first = repo
    for stage in STAGES:
        assert f"Running stage '{stage}'" in first
    for path in ["data/episodes/mission_0000.mcap", "data/episodes/mission_0001.mcap",
                 "data/observations/observations.parquet", "data/observations/truth.parquet",
                 "data/observations/attacks.parquet", "data/labels/labels.parquet",
                 "data/models/gt/policy.npz", "data/models/imm/policy.npz",
                 "data/evaluate/phi_imm/mission_0000.mcap", "reports/label/inference.png",
                 "reports/label/timeline.png", "reports/validation/timeline.png",
                 "reports/train/gt_curve.png", "reports/evaluate/episode.gif",
                 "reports/evaluate/mission_performance.png", "reports/evaluate/imitation.png",
                 "reports/evaluate/learning_accuracy.png"]:
        assert (dst / path).is_file(), path
    # and nothing but the catalog's outputs (lfo/io/catalog.py), of the stage that declares them
    from .test_catalog import output_of
    written = [p.relative_to(dst).as_posix() for d in ("data", "reports") for p in (dst / d).rglob("*")
               if p.is_file() and p.name != ".gitignore"]
    assert written and not [p for p in written if output_of(p) is None], written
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


def test_metrics_files_hold_the_headline_and_detail_files_the_rest(repo):
    """DVC's metrics stay readable (the per-controller detail is in */detail.json, except
    the inference recall per controller of every labelling method: a headline number since
    the safety-filtered models, 20 columns); the README table's key paths are all in the
    metrics files."""
    dst, env, _ = repo
    from lfo.pipeline.tracking import flatten
    shown = json.loads(_run(["dvc", "metrics", "show", "--json"], dst, env).strip().splitlines()[-1])
    (workspace,) = shown.values()
    columns = {k for d in workspace["data"].values() for k in flatten(d.get("data", {}))}
    assert len(columns) <= 160, len(columns)  # `dvc metrics show` columns: 153 here, 228 before
    moved = {k for f, d in workspace["data"].items() if f.startswith(("reports/label", "reports/train",
                                                                       "reports/evaluate"))
             for k in flatten(d.get("data", {}))}
    assert not [c for c in moved if any(w in c for w in ("per_controller", "confusion", "occurrences",
                                                           "per_mission", "history", ".imitation."))
                and not c.startswith(tuple(f"{m}.per_controller." for m in ("online", "lagged", "smoothed",
                                                                            "viterbi")))]
    label = json.loads((dst / "reports/label/metrics.json").read_text())
    assert set(label) == {"steps", "missions", "online", "lagged", "smoothed", "viterbi"}
    for m in ("online", "lagged", "smoothed", "viterbi"):
        assert set(label[m]) == {"accuracy", "balanced_accuracy", "per_controller"}
        assert set(label[m]["per_controller"]) == {"cyclic_pursuit", "leader_follower", "circle", "wedge", "star"}
    detail = json.loads((dst / "reports/label/detail.json").read_text())
    assert detail["online"]["accuracy"] == label["online"]["accuracy"] and "confusion" in detail["online"]
    for v in ("gt", "imm", "imm_smoothed"):
        rep = json.loads((dst / f"reports/train/{v}.json").read_text())
        assert {"test_accuracy", "test_accuracy_vs_truth", "test_balanced_accuracy", "train_accuracy",
                "validation_accuracy"} <= set(rep) and "history" not in rep
        assert "history" in json.loads((dst / f"reports/train/{v}_detail.json").read_text())
    ev = json.loads((dst / "reports/evaluate/metrics.json").read_text())
    for p, m in ev["policies"].items():
        assert {"mission_performance", "thwarted", "breached", "censored", "decided", "imitation_accuracy",
                "imitation_balanced_accuracy", "switch_rate", "collisions", "arena_exits", "qp_infeasible",
                "ci95_wilson", "ci95_bootstrap"} == set(m), p
    assert set(ev["vs_expert"]) == {"phi_gt", "phi_imm", "phi_imm_smoothed", "phi_rand"}
    assert "per_mission" in json.loads((dst / "reports/evaluate/detail.json").read_text())["policies"]["expert"]
    # lfo results: the README's table from those files
    out = _run(["lfo", "results"], dst, env)
    assert f"{label['online']['accuracy']:.3f}" in out.splitlines()[2] and "workspace" in out.splitlines()[0]
    mp = ev["policies"]["phi_rand"]
    row = next(r for r in out.splitlines() if r.startswith("mission performance Phi_RAND"))
    assert row.split()[-6:] == [f"{mp['mission_performance']:.3f}", f"({mp['thwarted']}/{mp['decided']})",
                                f"[{mp['ci95_wilson'][0]:.3f},",
                                f"{mp['ci95_wilson'][1]:.3f}]", f"[{mp['ci95_bootstrap'][0]:.3f},",
                                f"{mp['ci95_bootstrap'][1]:.3f}]"]
    d = ev["vs_expert"]["phi_imm"]
    row = next(r for r in out.splitlines() if r.startswith("Phi_IMM - F"))
    assert row.split()[-3] == f"{d['difference']:+.3f}"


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
    assert by_stage["label"].data.params["imm.stay_probability"] == "0.9"
    models = client.search_logged_models([exp.experiment_id])
    assert sorted(m.name for m in models) == ["phi_gt", "phi_imm", "phi_imm_smoothed"]
    # runs named by stage and experiment (here the commit); list params filterable
    commit = by_stage["label"].data.tags["git_commit"]
    assert {r.info.run_name for r in runs} == {f"{s}@{commit[:7]}" for s in STAGES}
    features = yaml.safe_load((dst / "params.yaml").read_text())["train"]["features"]
    assert by_stage["train_gt"].data.params["train.features"] == ",".join(features)
    assert client.search_runs([exp.experiment_id], f"params.train.features = '{','.join(features)}'")
    # artifacts in <repo>/mlartifacts, not ./mlruns (MLflow 3 exports MLFLOW_TRACKING_URI)
    assert exp.artifact_location == (dst / "mlartifacts").as_uri()
    assert not (dst / "mlruns").exists()
    for r in runs:
        assert r.info.artifact_uri.startswith((dst / "mlartifacts").as_uri() + "/"), r.info.artifact_uri
    # one registered model per policy, a version per run, tagged with the run's experiment
    for v in ("gt", "imm", "imm_smoothed"):
        (version,) = client.search_model_versions(f"name = 'phi_{v}'")
        assert version.run_id == by_stage[f"train_{v}"].info.run_id
        assert version.tags["experiment"] == commit[:7]


def test_the_registered_model_is_the_policy(repo):
    """mlflow.pyfunc.load_model from the tracking store, fed raw feature columns, picks
    the controller lfo's policy picks: on held-out rows and on random states."""
    dst, _, _ = repo
    import mlflow
    import numpy as np
    import pandas as pd

    from lfo import config
    from lfo.world.controllers import CONTROLLERS
    from lfo.learning.datasets import build_dataset
    from lfo.learning.imitator import TEST, MLPPolicy, feature_names, features, layout_from_config, split_episodes
    cfg = config.load(dst / "params.yaml")
    layout = layout_from_config(cfg)
    rng = np.random.default_rng(7)
    mlflow.set_tracking_uri(f"sqlite:///{dst / 'mlflow.db'}")
    try:
        for v in ("gt", "imm", "imm_smoothed"):
            pol = MLPPolicy(dst / f"data/models/{v}/policy.npz", layout)
            model = mlflow.pyfunc.load_model(f"models:/phi_{v}/1")
            assert model.metadata.get_input_schema().input_names() == feature_names(layout)
            ds = build_dataset(v, layout, dst / "data/observations/observations.parquet",
                               dst / "data/observations/truth.parquet", dst / "data/labels/labels.parquet")
            held = ds.X[split_episodes(ds.keys, cfg.train.validation_fraction, cfg.train.test_fraction,
                                       cfg.train.seed) == TEST]
            n = 2000
            p = rng.uniform(-1.6, 1.6, (n, cfg.team.n_robots, 2))
            e = rng.uniform(-1.6, 1.6, (n, cfg.intruders.n_intruders, 2))
            rand = features(layout, p, e, rng.integers(-1, len(CONTROLLERS), n))
            for X in (held, rand):
                out = model.predict(pd.DataFrame(X, columns=feature_names(layout)))
                want = pol.logits(X).argmax(-1)
                assert (out["controller_index"].to_numpy() == want).all(), v
                assert list(out["controller"]) == [CONTROLLERS[i] for i in want], v
            assert len(held) > 0 and len(set(want.tolist())) > 1  # a test that can fail: not one class
            # its one artifact is the policy file itself, byte for byte
            logged = Path(mlflow.artifacts.download_artifacts(artifact_uri=f"models:/phi_{v}/1"))
            assert (logged / "artifacts" / "policy.npz").read_bytes() == \
                (dst / f"data/models/{v}/policy.npz").read_bytes(), v
        # and it loads and predicts where neither lfo nor torch can be imported
        np.save(dst / "rand.npy", rand)
        code = f"""
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("lfo", "torch"):
            raise ImportError("blocked for this test: " + name)
sys.meta_path.insert(0, _Block())
import mlflow, numpy as np, pandas as pd
mlflow.set_tracking_uri("sqlite:///{dst / 'mlflow.db'}")
model = mlflow.pyfunc.load_model("models:/phi_imm_smoothed/1")
X = np.load("{dst / 'rand.npy'}")
out = model.predict(pd.DataFrame(X, columns=model.metadata.get_input_schema().input_names()))
np.save("{dst / 'rand_out.npy'}", out["controller_index"].to_numpy())
"""
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MLFLOW_TRACKING_URI")}
        done = subprocess.run([sys.executable, "-c", code], cwd="/", env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-3000:]
        np.testing.assert_array_equal(np.load(dst / "rand_out.npy"), want)
    finally:
        mlflow.set_tracking_uri(None)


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
    # a leftover override in params.yaml would enter every queued point: refused
    params = (dst / "params.yaml").read_text()
    stale = yaml.safe_load(params)
    stale["noise"]["sigma_z"] = 0.03  # as a plain `dvc exp run -S noise.sigma_z=0.03` leaves it
    (dst / "params.yaml").write_text(yaml.safe_dump(stale, sort_keys=False))
    out = subprocess.run(["lfo", "sweep", "sweeps/tiny.yaml"], cwd=dst, env=env, capture_output=True, text=True)
    assert out.returncode == 2 and "params.yaml differ from the commit" in out.stderr, out.stderr
    (dst / "params.yaml").write_text(params)
    _run(["lfo", "sweep", "sweeps/tiny.yaml", "--poll", "3"], dst, env)  # each look is a dvc process: few of them
    assert subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "params.yaml"], cwd=dst).returncode == 0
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
        # named after the experiment; artifacts in <repo>/mlartifacts, not in the queue's temp copy
        assert runs[0].info.run_name == f"label@{name}"
        assert runs[0].info.artifact_uri.startswith((dst / "mlartifacts").as_uri() + "/"), runs[0].info.artifact_uri
        assert (dst / "mlartifacts" / runs[0].info.artifact_uri.split("/mlartifacts/")[1] / "metrics.json").is_file()
        assert "smoothed.accuracy" in runs[0].data.metrics
    # one summary run per sweep point, however DVC's run-cache served its stages; not
    # duplicated by the second compare
    sweep_runs = client.search_runs([exp.experiment_id], "tags.stage = 'sweep' and tags.study = 'tiny'")
    assert sorted(r.data.tags["dvc_exp"] for r in sweep_runs) == ["tiny-0", "tiny-1"]
    for r in sweep_runs:
        assert r.data.params["imm.stay_probability"] in ("0.9", "0.999") and "smoothed" in r.data.metrics
    # lfo results: the two experiments side by side, each column from its own commit
    shown = _run(["lfo", "results", "tiny-0", "tiny-1"], dst, env).splitlines()
    assert shown[0].split()[-2:] == ["tiny-0", "tiny-1"]
    online = [json.loads(subprocess.run(["git", "show", f"{revs[n]}:reports/label/metrics.json"], cwd=dst,
                                        capture_output=True, text=True, check=True).stdout)["online"]["accuracy"]
              for n in ("tiny-0", "tiny-1")]
    cells = shown[2].split()[-6:]  # "online / balanced" for each experiment
    assert [cells[0], cells[3]] == [f"{a:.3f}" for a in online]


def test_the_foxglove_layout_uses_only_recorded_topics_and_fields(repo):
    """Every topic (and lfo message field) foxglove/episode_layout.json names is in a
    recorded episode, demonstration and evaluation alike."""
    import re

    from mcap.reader import make_reader

    from lfo.io import messages
    dst, _, _ = repo
    layout = json.loads((ROOT / "foxglove" / "episode_layout.json").read_text())
    panels = layout["configById"]
    ids = re.findall(r'"([A-Za-z0-9]+![a-z-]+)"', json.dumps(layout["layout"]))
    assert sorted(ids) == sorted(panels)  # every panel placed, none dangling
    paths = [p["value"] for c in panels.values() for p in c.get("paths", [])]
    paths += [c["topicPath"] for c in panels.values() if "topicPath" in c]
    topics = {t for c in panels.values() for t in c.get("topics", {})} | {re.match(r"(/[a-z/]+)", p).group(1)
                                                                          for p in paths}
    assert {"/arena", "/scene", "/lfo/controller", "/lfo/attack"} <= topics
    for mcap in (dst / "data/episodes/mission_0000.mcap", dst / "data/evaluate/phi_imm/mission_0000.mcap"):
        with open(mcap, "rb") as f:
            recorded = {c.topic for c in make_reader(f).get_summary().channels.values()}
        assert topics <= recorded, topics - recorded
    kinds = {t: k for t, k in messages.TOPICS.items()}
    for p in paths:
        m = re.match(r"(/[a-z/]+)\.([a-z_]+)", p)
        if m:
            fields = {f.name for f in kinds[m.group(1)].DESCRIPTOR.fields}
            assert m.group(2) in fields, p
