"""lfo.pipeline.tracking on a scratch sqlite store (no DVC): where artifacts land, what runs are
called, how params read; and lfo.io.reports.pick (the headline subset of a report)."""
import os
import subprocess

import pytest

from lfo.pipeline import tracking


@pytest.fixture(scope="module")
def empty_store(tmp_path_factory):
    """An MLflow sqlite store with its tables made and no experiment of lfo's: migrating a new
    store takes seconds, once per file here (creating one is tests/test_faults.py's and
    benchmarks/faults.py's)."""
    import mlflow
    path = tmp_path_factory.mktemp("store") / "mlflow.db"
    mlflow.MlflowClient(tracking_uri=f"sqlite:///{path}").search_experiments()
    return path.read_bytes()


@pytest.fixture
def store(tmp_path, monkeypatch, empty_store):
    """A scratch repository (its own dvc.yaml, a git commit, a migrated store) with tracking on."""
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "mlflow.db").write_bytes(empty_store)
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    subprocess.run(git + ["add", "-A"], cwd=tmp_path, check=True)
    subprocess.run(git + ["commit", "-qm", "x"], cwd=tmp_path, check=True)
    for var in ("MLFLOW_TRACKING_URI", "DVC_ROOT", "DVC_EXP_NAME", "LFO_PIPELINE_ID"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("LFO_TRACKING", "1")
    monkeypatch.chdir(tmp_path)
    yield tmp_path
    import mlflow
    mlflow.set_tracking_uri(None)
    os.environ.pop("MLFLOW_TRACKING_URI", None)  # MLflow 3 exported it


def _runs(root):
    import mlflow
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{root / 'mlflow.db'}")
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    return exp, client.search_runs([exp.experiment_id])


def test_artifacts_land_in_the_repository_mlartifacts(store, monkeypatch):
    """The first stage creates the experiment with <repo>/mlartifacts, even though
    MLflow 3's set_tracking_uri exports MLFLOW_TRACKING_URI; a stage started from
    another folder (a queued experiment's temp copy, DVC_ROOT naming the repo) too."""
    elsewhere = store / "tmpcopy"
    elsewhere.mkdir()
    monkeypatch.setenv("DVC_ROOT", str(store))
    monkeypatch.chdir(elsewhere)
    with tracking.stage_run("label", {"imm": {"stay_probability": 0.99}}) as t:
        (elsewhere / "m.json").write_text("{}")
        t.log_artifact(elsewhere / "m.json")
    with tracking.stage_run("train_gt", {}) as t:
        t.log_artifact(elsewhere / "m.json")
    exp, runs = _runs(store)
    assert exp.artifact_location == (store / "mlartifacts").as_uri()
    assert len(runs) == 2 and not (elsewhere / "mlruns").exists() and not (store / "mlruns").exists()
    for r in runs:
        assert r.info.artifact_uri.startswith((store / "mlartifacts").as_uri() + "/")
        assert (store / "mlartifacts" / r.info.artifact_uri.split("/mlartifacts/")[1] / "m.json").is_file()


def test_run_names_carry_stage_and_experiment(store, monkeypatch):
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=store, capture_output=True, text=True).stdout.strip()
    with tracking.stage_run("evaluate", {}):
        pass
    monkeypatch.setenv("DVC_EXP_NAME", "noise-2")
    with tracking.stage_run("evaluate", {}):
        pass
    _, runs = _runs(store)
    assert sorted(r.info.run_name for r in runs) == sorted([f"evaluate@{commit[:7]}", "evaluate@noise-2"])
    assert sorted(r.data.tags["experiment"] for r in runs) == sorted([commit[:7], "noise-2"])


def test_params_are_values_a_user_filters_on(store):
    params = {"train": {"features": ("team", "intruders"), "hidden": [64, 64], "sort_intruders": True,
                        "learning_rate": 0.001}, "imm": {"em": None}}
    with tracking.stage_run("train_gt", params):
        pass
    import mlflow
    exp, (run,) = _runs(store)
    assert run.data.params == {"train.features": "team,intruders", "train.hidden": "64,64",
                               "train.sort_intruders": "true", "train.learning_rate": "0.001", "imm.em": "null"}
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{store / 'mlflow.db'}")
    assert client.search_runs([exp.experiment_id], "params.train.features = 'team,intruders'")


def test_pick_keeps_the_named_paths_only():
    from lfo.io.reports import pick
    d = {"policies": {"a": {"x": 1, "y": [0, 1], "z": {"deep": 1}}, "b": {"x": 2}}, "v": {"q": 1}, "w": 3}
    assert pick(d, ["v", "policies.*.x", "policies.*.y", "missing.k"]) == {
        "v": {"q": 1}, "policies": {"a": {"x": 1, "y": [0, 1]}, "b": {"x": 2}}}


def test_detail_path():
    from lfo.io.reports import detail_path
    assert str(detail_path("reports/label/metrics.json")) == "reports/label/detail.json"
    assert str(detail_path("reports/train/imm.json")) == "reports/train/imm_detail.json"


def test_every_shipped_sweep_column_logs_as_an_mlflow_metric(store):
    """lfo compare logs each sweep point's columns as metrics; MLflow refuses names with
    characters like parentheses ("online MAP (paper)"), so compare's names must pass
    MLflow's own validation in a real store and stay distinct."""
    from pathlib import Path

    from lfo.pipeline import sweeps as sw
    from lfo.pipeline.commands.compare import metric_name
    repo = Path(__file__).resolve().parents[1]
    for path in sorted((repo / "sweeps").glob("*.yaml")):
        s = sw.load(path, repo / "params.yaml")
        names = {metric_name(c.name) for c in s.columns}
        assert len(names) == len(s.columns), path
        assert tracking.log_sweep_point(s.study, f"{s.study}-0", "abc", {"x": 1}, {n: 0.5 for n in names})
    _, runs = _runs(store)
    logged = {k for r in runs for k in r.data.metrics}
    assert "online MAP paper" in logged and not any("(" in k for k in logged)


def test_the_stage_never_imports_mlflow_and_a_failed_stage_is_a_failed_run(store):
    """The tracking agent keeps the run: the stage process (here a child running two stage
    blocks) never imports MLflow; a block that raises raises its own error and leaves a
    FAILED run, a block that ends leaves a FINISHED one with what it logged."""
    import sys
    code = """
import sys
from lfo.pipeline import tracking
with tracking.stage_run("extract", {"a": 1}) as t:
    t.log_metrics({"rows": 7, "nested": {"x": 0.5}})
    t.log_metrics({"loss": 0.25}, step=3)
try:
    with tracking.stage_run("label", {}) as t:
        raise ValueError("the stage's own error")
except ValueError as exc:
    print("raised:", exc)
print("mlflow imported:", "mlflow" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=store, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "raised: the stage's own error" in out.stdout and "mlflow imported: False" in out.stdout
    import mlflow
    _, runs = _runs(store)
    by_stage = {r.data.tags["stage"]: r for r in runs}
    assert {s: r.info.status for s, r in by_stage.items()} == {"extract": "FINISHED", "label": "FAILED"}
    assert by_stage["extract"].data.metrics == {"rows": 7.0, "nested.x": 0.5, "loss": 0.25}
    assert by_stage["extract"].data.params == {"a": "1"}
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{store / 'mlflow.db'}")
    (loss,) = client.get_metric_history(by_stage["extract"].info.run_id, "loss")
    assert loss.step == 3


def test_a_store_that_cannot_be_opened_is_one_error_naming_it(store, monkeypatch):
    from lfo.errors import LfoError
    (store / "afile").write_text("")
    uri = f"sqlite:///{store / 'afile' / 'mlflow.db'}"  # a store inside a file: no folder can be made
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    with pytest.raises(LfoError) as err:
        with tracking.stage_run("extract", {}) as t:
            t.log_metrics({"rows": 1})
    msg = str(err.value)
    assert uri in msg and "LFO_TRACKING=0" in msg and "\n" not in msg


def test_a_killed_stage_leaves_no_agent_and_a_killed_run(store):
    """SIGKILL of the stage: its agent sees its stdin end, marks the run KILLED and exits."""
    import signal
    import sys
    import time
    code = """
import os, time
from lfo.pipeline import tracking
with tracking.stage_run("simulate", {}) as t:
    print(t.proc.pid, flush=True)
    t.log_metrics({"started": 1})
    time.sleep(600)
"""
    import mlflow
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{store / 'mlflow.db'}")
    client.search_experiments()  # the store made here first: the test's polling never races its creation
    stage = subprocess.Popen([sys.executable, "-c", code], cwd=store, stdout=subprocess.PIPE, text=True)
    agent = int(stage.stdout.readline())
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # until the agent has the run and the metric
        exp = client.get_experiment_by_name(tracking.EXPERIMENT) if (store / "mlflow.db").exists() else None
        runs = client.search_runs([exp.experiment_id]) if exp else []
        if runs and runs[0].data.metrics:
            break
        time.sleep(0.2)
    assert runs and runs[0].info.status == "RUNNING"
    stage.send_signal(signal.SIGKILL)
    stage.wait()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and os.path.exists(f"/proc/{agent}") and \
            open(f"/proc/{agent}/stat").read().split()[2] != "Z":
        time.sleep(0.1)
    assert not os.path.exists(f"/proc/{agent}") or open(f"/proc/{agent}/stat").read().split()[2] == "Z"
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.status == "KILLED"


def test_a_killed_stage_with_workers_leaves_no_agent_and_a_killed_run(store):
    """The pool's workers are forked after the agent started: they must not hold its stdin
    open (else a SIGKILLed stage's agent waits on them forever); and the agent ends the run
    when its stage is gone, whoever still holds the pipe."""
    import signal
    import sys
    import time
    code = """
import time
from lfo.parallel import executor
from lfo.pipeline import tracking
with tracking.stage_run("extract", {}) as t:
    with executor(2) as (ex, n):
        busy = [ex.submit(time.sleep, 600) for _ in range(2)]
        time.sleep(1.0)
        print(t.proc.pid, *[p.pid for p in ex._processes.values()], flush=True)
        t.log_metrics({"started": 1})
        time.sleep(600)
"""
    import mlflow
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{store / 'mlflow.db'}")
    client.search_experiments()  # the store made here first: the test's polling never races its creation
    stage = subprocess.Popen([sys.executable, "-c", code], cwd=store, stdout=subprocess.PIPE, text=True)
    agent, *workers = (int(x) for x in stage.stdout.readline().split())
    assert len(workers) == 2
    try:
        deadline = time.monotonic() + 60
        runs = []
        while time.monotonic() < deadline and not (runs and runs[0].data.metrics):
            time.sleep(0.2)
            exp = client.get_experiment_by_name(tracking.EXPERIMENT) if (store / "mlflow.db").exists() else None
            runs = client.search_runs([exp.experiment_id]) if exp else []
        for w in workers:  # the workers do not hold the agent's pipe
            fds = {os.readlink(f"/proc/{w}/fd/{fd}") for fd in os.listdir(f"/proc/{w}/fd")}
            agent_stdin = os.readlink(f"/proc/{agent}/fd/0")
            assert agent_stdin not in fds, (w, agent_stdin)
        stage.send_signal(signal.SIGKILL)
        stage.wait()
        deadline = time.monotonic() + 20
        alive = lambda pid: os.path.exists(f"/proc/{pid}") and open(f"/proc/{pid}/stat").read().split()[2] != "Z"  # noqa
        while time.monotonic() < deadline and alive(agent):
            time.sleep(0.1)
        assert not alive(agent)
        (run,) = client.search_runs([exp.experiment_id])
        assert run.info.status == "KILLED"
    finally:
        for pid in workers:  # orphaned pool workers: issue 26's to prevent
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
