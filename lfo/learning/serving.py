"""A trained policy as an MLflow model: raw features in, the controller out.

The logged model is the whole policy :class:`lfo.learning.imitator.MLPPolicy` runs: the
training split's standardisation, the MLP and the argmax over the 5 controllers, in
numpy, so that ``mlflow.pyfunc.load_model(uri).predict(df)`` picks exactly what lfo's
policy picks for the same feature rows (tested) and needs neither torch nor lfo.

* Input: a DataFrame with one column per feature, named by
  :func:`lfo.learning.imitator.feature_names` (e.g. ``robot0_x``, ``intruder0_distance``), raw
  (not standardised) values; the signature lists them.
* Output: a DataFrame with ``controller`` (its name) and ``controller_index``.

This module is also the model's code ("models from code"): :func:`model_code` is its
source plus the ``set_model`` line, logged beside the weights (``policy.npz``: mean,
std, W0, b0, W1, b1, ...; ``policy.json``: columns, activation, controllers).  It
imports only numpy, pandas and mlflow.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

try:  # the class must subclass PythonModel when MLflow loads it; lfo itself needs no mlflow here
    from mlflow.pyfunc import PythonModel
except ImportError:  # pragma: no cover
    PythonModel = object


def mlp_logits(X: np.ndarray, mean: np.ndarray, std: np.ndarray, layers, activation: str) -> np.ndarray:
    """The policy's forward pass in numpy, [row, feature] -> [row, controller] logits:
    standardise with the training split's ``mean``/``std``, then each ``(W, b)`` of
    ``layers`` (``h @ W.T + b``) with ``activation`` (tanh or relu) between them.  The one
    copy: :class:`lfo.learning.imitator.MLPPolicy`, :class:`PolicyModel` and the Robotarium export
    (``lfo robotarium export``) all call it."""
    act = np.tanh if activation == "tanh" else (lambda a: np.maximum(a, 0.0))
    h = (X - mean) / std
    for i, (W, b) in enumerate(layers):
        h = h @ W.T + b
        if i < len(layers) - 1:
            h = act(h)
    return h


def export(dst: str | Path, columns, mean, std, layers, activation: str, controllers) -> dict[str, str]:
    """Write ``policy.npz`` and ``policy.json`` into ``dst``; the artifacts mapping."""
    dst = Path(dst)
    arrays = {"mean": np.asarray(mean, np.float64), "std": np.asarray(std, np.float64)}
    for i, (W, b) in enumerate(layers):
        arrays[f"W{i}"], arrays[f"b{i}"] = np.asarray(W, np.float64), np.asarray(b, np.float64)
    np.savez(dst / "policy.npz", **arrays)
    (dst / "policy.json").write_text(json.dumps({"columns": list(columns), "activation": activation,
                                                 "controllers": list(controllers), "layers": len(layers)}))
    return {"weights": str(dst / "policy.npz"), "meta": str(dst / "policy.json")}


def log(tracker, policy, columns, example, name: str) -> None:
    """Log ``policy`` (an :class:`lfo.learning.imitator.MLPPolicy`) through ``tracker``
    (:mod:`lfo.pipeline.tracking`) as the pyfunc model ``name``, registered; ``example``: a few
    raw feature rows."""
    if getattr(tracker, "mlflow", None) is None:  # tracking off (LFO_TRACKING=0)
        return
    import tempfile

    import mlflow
    with tempfile.TemporaryDirectory() as tmp:
        artifacts = export(tmp, columns, policy.mean, policy.std, policy._layers, policy.activation,
                           policy.controllers)
        code = Path(tmp) / "policy_model.py"
        code.write_text(model_code())
        tracker.log_pyfunc(name, code, artifacts, [("double", c) for c in columns],
                           [("string", "controller"), ("long", "controller_index")],
                           pd.DataFrame(np.asarray(example, np.float64), columns=list(columns)),
                           [f"numpy=={np.__version__}", f"pandas=={pd.__version__}", f"mlflow=={mlflow.__version__}"])


def model_code() -> str:
    """The source MLflow logs as the model's code."""
    return Path(__file__).read_text() + "\n\nimport mlflow  # noqa: E402\nmlflow.models.set_model(PolicyModel())\n"


class PolicyModel(PythonModel):
    """standardise -> MLP -> argmax (:func:`mlp_logits`, as :class:`lfo.learning.imitator.MLPPolicy`)."""

    def load_context(self, context):
        meta = json.loads(Path(context.artifacts["meta"]).read_text())
        with np.load(context.artifacts["weights"]) as z:
            self.mean, self.std = z["mean"], z["std"]
            self.layers = [(z[f"W{i}"], z[f"b{i}"]) for i in range(meta["layers"])]
        self.columns, self.controllers = meta["columns"], np.asarray(meta["controllers"])
        self.activation = meta["activation"]

    def logits(self, X: np.ndarray) -> np.ndarray:
        return mlp_logits(X, self.mean, self.std, self.layers, self.activation)

    def predict(self, context, model_input: pd.DataFrame, params=None) -> pd.DataFrame:
        X = (model_input[self.columns] if isinstance(model_input, pd.DataFrame) else model_input)
        idx = self.logits(np.asarray(X, dtype=np.float64)).argmax(-1)
        return pd.DataFrame({"controller": self.controllers[idx], "controller_index": idx.astype(np.int64)})
