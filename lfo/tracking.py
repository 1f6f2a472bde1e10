"""MLflow tracking for every stage execution (experiment ``lfo``).

* Tracking URI: ``MLFLOW_TRACKING_URI`` if set, else ``sqlite:///<root>/mlflow.db``
  with ``<root>`` the repository root (``DVC_ROOT`` when DVC runs the stage, so that
  queued experiments in temporary copies land in the same store), artifacts under
  ``<root>/mlartifacts``.
* Tags: ``stage``, ``git_commit``, ``dvc_exp`` and ``dvc_baseline`` when DVC sets them,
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

EXPERIMENT = "lfo"


def repo_root() -> Path:
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / "dvc.yaml").exists() or (d / ".dvc").is_dir():
            return d
    return here


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / 'mlflow.db'}"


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
    h.update(params_path.read_bytes() if params_path.exists() else b"")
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


def numeric(d: Mapping[str, Any]) -> dict[str, float]:
    return {k.replace("[", "_").replace("]", ""): float(v) for k, v in flatten(d).items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v == v}


class _Off:
    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None: ...
    def log_artifact(self, path: str | Path) -> None: ...
    def log_model(self, *args, **kwargs) -> None: ...


class _Run:
    def __init__(self, mlflow):
        self.mlflow = mlflow

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        self.mlflow.log_metrics(numeric(metrics), step=step)

    def log_model(self, model, example, weights_path: str | Path) -> None:
        """The torch policy through mlflow.pytorch.log_model, with a signature and
        explicit pip requirements (no slow requirement inference); the lfo policy
        file (weights + feature scaling) as an artifact beside it."""
        import numpy as np
        import torch
        from mlflow.models import infer_signature
        import mlflow.pytorch
        x = np.asarray(example, dtype=np.float32)
        with torch.no_grad():
            y = model(torch.as_tensor(x)).numpy()
        mlflow.pytorch.log_model(model, name="policy", signature=infer_signature(x, y), input_example=x,
                                 pip_requirements=[f"torch=={torch.__version__.split('+')[0]}"])
        self.log_artifact(weights_path)

    def log_artifact(self, path: str | Path) -> None:
        if Path(path).exists():
            self.mlflow.log_artifact(str(path))


def _open_store(mlflow) -> tuple[Path, str]:
    """Point ``mlflow`` at the project's store and experiment: (repo root, experiment id)."""
    root = repo_root()
    mlflow.set_tracking_uri(tracking_uri())
    if mlflow.get_experiment_by_name(EXPERIMENT) is None:
        art = None if os.environ.get("MLFLOW_TRACKING_URI") else (root / "mlartifacts").as_uri()
        mlflow.create_experiment(EXPERIMENT, artifact_location=art)
    return root, mlflow.set_experiment(EXPERIMENT).experiment_id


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
    with mlflow.start_run(run_name=experiment, tags={"stage": "sweep", "study": study, "dvc_exp": experiment,
                                                     "dvc_rev": rev or "unknown", "sweep_point": key}):
        flat = {k: str(v) for k, v in flatten(params).items()}
        items = list(flat.items())
        for i in range(0, len(items), 100):  # mlflow's batch limit
            mlflow.log_params(dict(items[i:i + 100]))
        mlflow.log_metrics(numeric(metrics))
    return True


@contextlib.contextmanager
def stage_run(stage: str, params: Mapping[str, Any], params_path: str | Path = "params.yaml") -> Iterator[Any]:
    """An MLflow run for one stage execution, with ``params`` logged flattened."""
    if os.environ.get("LFO_TRACKING", "1") == "0":
        yield _Off()
        return
    import mlflow

    root, _ = _open_store(mlflow)
    tags = {"stage": stage, "git_commit": git_commit(root),
            "pipeline": pipeline_id(root, root / Path(params_path).name)}
    for env, tag in (("DVC_EXP_NAME", "dvc_exp"), ("DVC_EXP_BASELINE_REV", "dvc_baseline")):
        if os.environ.get(env):
            tags[tag] = os.environ[env]
    with mlflow.start_run(run_name=stage, tags=tags):
        mlflow.log_params({k: str(v) for k, v in flatten(params).items()})
        yield _Run(mlflow)
