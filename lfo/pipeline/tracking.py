"""MLflow tracking for every stage execution (experiment ``lfo``).

* Tracking URI: ``MLFLOW_TRACKING_URI`` if set, else ``sqlite:///<root>/mlflow.db``
  with ``<root>`` the repository root (``DVC_ROOT`` when DVC runs the stage, so that
  queued experiments in temporary copies land in the same store), artifacts under
  ``<root>/mlartifacts``.
* Run names ``<stage>@<experiment>``: the DVC experiment's name, else the commit.
* Params flattened (``train.hidden``), lists comma-separated (``team,intruders``).
* ``train_*`` log the whole policy as a pyfunc model named after it (``phi_gt``, ...;
  :mod:`lfo.learning.serving`), registered in the Model Registry: one version per run, tagged
  like the run.
* Tags: ``stage``, ``experiment``, ``git_commit``, ``dvc_exp`` and ``dvc_baseline`` when DVC sets them,
  and ``pipeline``: one id shared by all stages of one pipeline execution
  (``LFO_PIPELINE_ID`` if set, else a hash of the git commit, params.yaml and the DVC
  experiment name), so that the UI finds them together (search ``tags.pipeline = '...'``).
* ``lfo compare`` adds one run per sweep experiment (tag ``stage = sweep``, ``study``,
  ``dvc_exp``) with all its params and the study's metrics.
* ``LFO_TRACKING=0`` turns tracking off (the stage still writes its outputs).
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import subprocess
from pathlib import Path
from typing import Any, Iterator, Mapping

from ..io import catalog
from ..io.files import read_bytes

EXPERIMENT = "lfo"


def repo_root() -> Path:
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / catalog.DVC_YAML).exists() or (d / catalog.DVC_DIR).is_dir():
            return d
    return here


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / catalog.MLFLOW_DB}"


def git_commit(root: Path) -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def pipeline_id(root: Path, params_path: Path) -> str:
    if os.environ.get("LFO_PIPELINE_ID"):
        return os.environ["LFO_PIPELINE_ID"]
    h = hashlib.sha256()
    h.update(git_commit(root).encode())
    h.update(read_bytes(params_path) if params_path.exists() else b"")
    h.update(os.environ.get("DVC_EXP_NAME", "").encode())
    return h.hexdigest()[:16]


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def param_value(v: Any) -> str:
    """A param as a user filters on it in the MLflow UI: lists comma-separated
    (``team,intruders``), booleans and None as YAML writes them, numbers as Python does."""
    if isinstance(v, (list, tuple)):
        return ",".join(param_value(x) if not isinstance(x, (list, tuple)) else "[" + param_value(x) + "]"
                        for x in v)
    if isinstance(v, bool) or v is None:
        return {True: "true", False: "false", None: "null"}[v]
    return str(v)


def params_flat(params: Mapping[str, Any]) -> dict[str, str]:
    return {k: param_value(v) for k, v in flatten(params).items()}


def experiment_label(root: Path) -> str:
    """What tells this execution apart: the DVC experiment's name, else the commit
    (7 hex digits)."""
    return os.environ.get("DVC_EXP_NAME") or git_commit(root)[:7]


def numeric(d: Mapping[str, Any]) -> dict[str, float]:
    return {k.replace("[", "_").replace("]", ""): float(v) for k, v in flatten(d).items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v == v}


class _Off:
    on = False

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None: ...
    def log_artifact(self, path: str | Path) -> None: ...
    def log_pyfunc(self, *args, **kwargs) -> None: ...


class _Run:
    on = True

    def __init__(self, mlflow, tags: Mapping[str, str]):
        self.mlflow, self.tags = mlflow, dict(tags)

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        self.mlflow.log_metrics(numeric(metrics), step=step)

    def log_pyfunc(self, name: str, code: str | Path, artifacts: Mapping[str, str], inputs, outputs,
                   example, pip_requirements, code_paths=()) -> None:
        """A pyfunc model from code (``code``: the script that calls ``set_model``; the
        modules it imports from ``code_paths``), named ``name`` and registered in the
        Model Registry under ``name`` (one version per run, tagged like the run);
        ``inputs`` / ``outputs``: (type, column) pairs."""
        from mlflow.models import ModelSignature
        from mlflow.types import ColSpec, Schema
        signature = ModelSignature(inputs=Schema([ColSpec(t, c) for t, c in inputs]),
                                   outputs=Schema([ColSpec(t, c) for t, c in outputs]))
        info = self.mlflow.pyfunc.log_model(name=name, python_model=str(code), artifacts=dict(artifacts),
                                            signature=signature, input_example=example,
                                            registered_model_name=name, pip_requirements=list(pip_requirements),
                                            code_paths=[str(p) for p in code_paths] or None)
        version = getattr(info, "registered_model_version", None)
        if version is not None:
            client = self.mlflow.MlflowClient()
            for k, v in self.tags.items():
                client.set_model_version_tag(name, str(version), k, v)

    def log_artifact(self, path: str | Path) -> None:
        if Path(path).exists():
            self.mlflow.log_artifact(str(path))


def _open_store(mlflow) -> tuple[Path, str]:
    """Point ``mlflow`` at the project's store and experiment: (repo root, experiment id)."""
    root = repo_root()
    uri = tracking_uri()
    # the project's own store keeps its artifacts beside it; decided from the URI, not
    # from whether MLFLOW_TRACKING_URI is set: MLflow 3's set_tracking_uri exports it
    own_store = uri == f"sqlite:///{root / catalog.MLFLOW_DB}"
    _quiet_store_logs()
    mlflow.set_tracking_uri(uri)
    if mlflow.get_experiment_by_name(EXPERIMENT) is None:
        art = (root / catalog.MLARTIFACTS).as_uri() if own_store else None
        mlflow.create_experiment(EXPERIMENT, artifact_location=art)
    return root, mlflow.set_experiment(EXPERIMENT).experiment_id


def _quiet_store_logs() -> None:
    """MLflow's and alembic's INFO lines on creating / migrating the sqlite store, the
    input-example check and the artifact progress bars of log_model (stage logs show the
    stage's own progress only)."""
    import logging
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    for name in ("alembic", "alembic.runtime.migration", "mlflow.store.db.utils", "mlflow.store.db",
                 "mlflow.pyfunc"):
        logging.getLogger(name).setLevel(logging.WARNING)


def log_sweep_point(study: str, experiment: str, rev: str | None, params: Mapping[str, Any],
                    metrics: Mapping[str, Any]) -> bool:
    """One MLflow run per finished sweep experiment (tag ``stage = sweep``): all its
    params flattened and the study's metrics, so that the UI's compare view has every
    point even when the DVC run-cache restored a stage instead of running it.  Logged
    once per (experiment, commit); returns whether a run was written."""
    if os.environ.get("LFO_TRACKING", "1") == "0":
        return False
    import mlflow
    _, exp_id = _open_store(mlflow)
    key = f"{experiment}@{rev or 'unknown'}"
    if mlflow.search_runs([exp_id], f"tags.sweep_point = '{key}'", output_format="list"):
        return False
    with mlflow.start_run(run_name=f"sweep@{experiment}", tags={"stage": "sweep", "study": study, "dvc_exp": experiment,
                                                     "dvc_rev": rev or "unknown", "sweep_point": key}):
        items = list(params_flat(params).items())
        for i in range(0, len(items), 100):  # mlflow's batch limit
            mlflow.log_params(dict(items[i:i + 100]))
        mlflow.log_metrics(numeric(metrics))
    return True


@contextlib.contextmanager
def stage_run(stage: str, params: Mapping[str, Any], params_path: str | Path = catalog.PARAMS) -> Iterator[Any]:
    """An MLflow run for one stage execution, with ``params`` logged flattened.

    The run is kept by a tracking agent: a child process (``python -m lfo.pipeline.tracking``)
    started here, which imports MLflow, opens the store and starts the run while the stage
    computes (about 4 s of imports and store set-up that the stage no longer waits for), then
    does what the stage's tracker asks, in order, and ends the run when the stage leaves this
    block: FINISHED, or FAILED when the block raised.  The stage process itself never imports
    MLflow, so nothing but its own threads runs when it forks its workers.  A failure of the
    agent (a store it cannot open, a write it cannot do) is raised here, at the block's end,
    as one :class:`~lfo.errors.LfoError` naming the tracking URI."""
    if os.environ.get("LFO_TRACKING", "1") == "0":
        yield _Off()
        return
    agent = _Agent(stage, params_flat(params), str(params_path))
    try:
        yield agent
    except BaseException:
        agent.end("FAILED", raise_error=False)  # the stage's own error is the one to see
        raise
    agent.end("FINISHED")


#: the stage's ends of its agents' pipes (file descriptors)
_AGENT_PIPES: list[int] = []


def _release_agent_pipes() -> None:
    """In a process forked from the stage (a pool worker): close the stage's ends of the
    agents' pipes, which the child never uses.  A worker holding the write end of the
    agent's stdin would keep the agent waiting after the stage itself was killed."""
    for fd in _AGENT_PIPES:
        try:
            os.close(fd)
        except OSError:
            pass
    _AGENT_PIPES.clear()


os.register_at_fork(after_in_child=_release_agent_pipes)


class _Agent:
    """The stage's side of the tracking agent: each call one JSON line on the agent's stdin."""

    on = True

    def __init__(self, stage: str, params: Mapping[str, str], params_path: str):
        import subprocess
        import sys
        self.uri = tracking_uri()
        self.proc = subprocess.Popen([sys.executable, "-m", __name__], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, encoding="utf-8")
        self._fds = [self.proc.stdin.fileno(), self.proc.stdout.fileno()]
        _AGENT_PIPES.extend(self._fds)
        self._send({"stage": stage, "params": dict(params), "params_path": params_path})

    def _send(self, message: Mapping[str, Any]) -> None:
        import json
        try:
            self.proc.stdin.write(json.dumps(message) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, ValueError):  # the agent ended early: end() reports why
            pass

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        self._send({"op": "log_metrics", "metrics": numeric(metrics), "step": step})

    def log_artifact(self, path: str | Path) -> None:
        self._send({"op": "log_artifact", "path": str(Path(path).resolve())})

    def log_pyfunc(self, name: str, code: str | Path, artifacts: Mapping[str, str], inputs, outputs,
                   example, pip_requirements, code_paths=()) -> None:
        """See :meth:`_Run.log_pyfunc`; ``example`` a DataFrame of floats."""
        self._send({"op": "log_pyfunc", "name": name, "code": str(Path(code).resolve()),
                    "artifacts": {k: str(Path(v).resolve()) for k, v in artifacts.items()},
                    "inputs": [list(x) for x in inputs], "outputs": [list(x) for x in outputs],
                    "example": {"columns": list(example.columns), "data": example.to_numpy().tolist()},
                    "pip_requirements": list(pip_requirements),
                    "code_paths": [str(Path(p).resolve()) for p in code_paths]})

    def end(self, status: str, raise_error: bool = True) -> None:
        for fd in self._fds:
            if fd in _AGENT_PIPES:
                _AGENT_PIPES.remove(fd)
        self._send({"op": "end", "status": status})
        try:
            self.proc.stdin.close()
        except (BrokenPipeError, ValueError):
            pass
        reply = self.proc.stdout.read().strip()
        code = self.proc.wait()
        if (code != 0 or reply != "ok") and raise_error:
            from ..errors import LfoError
            raise LfoError(f"MLflow tracking at {self.uri}: {reply or f'the tracking agent exited with {code}'} "
                           "(LFO_TRACKING=0 runs a stage without tracking; DVC still records it)")


def _lines_from_stage(fd: int, stage_pid: int) -> Iterator[str]:
    """The lines the stage writes on ``fd``, until it closes it or is gone (the agent's
    parent is no longer ``stage_pid``: killed, whoever still holds the pipe)."""
    import select
    buf = b""
    while True:
        ready, _, _ = select.select([fd], [], [], 1.0)
        if not ready:
            if os.getppid() != stage_pid:
                return
            continue
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            return
        buf += chunk
        *done, buf = buf.split(b"\n")
        for line in done:
            yield line.decode("utf-8")


def _agent_main() -> int:
    """The tracking agent (see :func:`stage_run`): the first line on stdin names the run, each
    further line is one tracker call; prints ``ok`` or the one-line error on its stdout when
    stdin ends.  Stops (SIGINT, SIGTERM) are the stage's to handle: the agent ignores them and
    ends the run when the stage says so, or as KILLED when the stage vanished without a word."""
    import json
    import signal
    import sys
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    reply = os.dup(1)  # the stage's pipe: one line, ok or the error, when the work is done
    os.dup2(2, 1)  # MLflow's own prints ("Registered model ...") go with the stage's log
    sys.stdout = sys.stderr
    status, error = "KILLED", None
    lines = _lines_from_stage(sys.stdin.fileno(), os.getppid())
    try:
        spec = json.loads(next(lines))
        import mlflow
        root, _ = _open_store(mlflow)
        tags = {"stage": spec["stage"], "git_commit": git_commit(root),
                "pipeline": pipeline_id(root, root / Path(spec["params_path"]).name)}
        for env, tag in (("DVC_EXP_NAME", "dvc_exp"), ("DVC_EXP_BASELINE_REV", "dvc_baseline")):
            if os.environ.get(env):
                tags[tag] = os.environ[env]
        tags["experiment"] = experiment_label(root)
        mlflow.start_run(run_name=f"{spec['stage']}@{tags['experiment']}", tags=tags)
        items = list(spec["params"].items())
        for i in range(0, len(items), 100):  # mlflow's batch limit
            mlflow.log_params(dict(items[i:i + 100]))
        run = _Run(mlflow, {k: tags[k] for k in ("stage", "experiment", "git_commit", "pipeline", "dvc_exp")
                            if k in tags})
        for line in lines:
            cmd = json.loads(line)
            op = cmd.pop("op")
            if op == "end":
                status = cmd["status"]
                break
            if op == "log_metrics":
                mlflow.log_metrics(cmd["metrics"], step=cmd["step"])
            elif op == "log_artifact":
                run.log_artifact(cmd["path"])
            elif op == "log_pyfunc":
                import pandas as pd
                ex = cmd.pop("example")
                run.log_pyfunc(example=pd.DataFrame(ex["data"], columns=ex["columns"], dtype="float64"), **cmd)
    except Exception as exc:  # noqa: BLE001 - reported to the stage, which raises it
        status, error = "FAILED", f"{type(exc).__name__}: {exc}".splitlines()[0]
    finally:
        if "mlflow" in sys.modules and sys.modules["mlflow"].active_run() is not None:
            try:
                sys.modules["mlflow"].end_run(status)
            except Exception as exc:  # noqa: BLE001
                error = error or f"{type(exc).__name__}: {exc}".splitlines()[0]
        for _ in lines:  # whatever the stage still sends
            pass
    try:
        os.write(reply, ("ok\n" if error is None else error + "\n").encode("utf-8"))
    except BrokenPipeError:  # the stage is gone (killed): nobody to tell
        pass
    return 0 if error is None else 1


if __name__ == "__main__":
    # the run is ended and the reply sent: leave without the interpreter's teardown of
    # MLflow's modules (~0.5 s the stage would wait for)
    import sys
    code = _agent_main()
    sys.stderr.flush()
    os._exit(code)
