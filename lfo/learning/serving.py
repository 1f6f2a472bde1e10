"""A trained policy as an MLflow model: raw features in, the controller out.

The logged model is the whole policy :class:`lfo.learning.imitator.MLPPolicy` runs: the
training split's standardisation, the MLP and the argmax over the library's controllers, in
numpy, so that ``mlflow.pyfunc.load_model(uri).predict(df)`` picks exactly what lfo's
policy picks for the same feature rows (tested) and needs neither torch nor lfo.

* Input: a DataFrame with one column per feature, named by
  :func:`lfo.learning.imitator.feature_names` (e.g. ``robot0_x``, ``intruder0_distance``), raw
  (not standardised) values; the signature lists them.
* Output: a DataFrame with ``controller`` (its name) and ``controller_index``.

This file is also the model's code ("models from code", logged as it is), its one
artifact the policy file itself (``data/models/<variant>/policy.npz``, docs/data.md),
read by the one reader, lfo/io/policy_file.py, logged beside it.  It imports only
numpy, pandas and mlflow.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

if __package__:  # lfo's module (mlp_logits, log): no MLflow import, which costs ~2 s a process
    PythonModel = object
else:  # MLflow's model code: the model must subclass PythonModel when MLflow loads it
    from mlflow.pyfunc import PythonModel


def _policy_file():
    """The policy file's reader, lfo/io/policy_file.py: lfo's module, or (this file run
    alone, as MLflow's model code) the copy logged beside it, which MLflow puts on the
    path when it loads the model."""
    if __package__:
        from ..io import policy_file
    else:
        import policy_file
    return policy_file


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


def log(tracker, path: str | Path, example, name: str) -> None:
    """Log the policy file ``path`` through ``tracker`` (:mod:`lfo.pipeline.tracking`) as
    the pyfunc model ``name``, registered; ``example``: a few raw feature rows."""
    if not tracker.on:  # tracking off (LFO_TRACKING=0)
        return
    from importlib.metadata import version
    policy_file = _policy_file()
    columns = policy_file.read_policy(path).meta["columns"]
    tracker.log_pyfunc(name, Path(__file__), {"policy": str(path)}, [("double", c) for c in columns],
                       [("string", "controller"), ("long", "controller_index")],
                       pd.DataFrame(np.asarray(example, np.float64), columns=list(columns)),
                       [f"numpy=={np.__version__}", f"pandas=={pd.__version__}", f"mlflow=={version('mlflow')}"],
                       code_paths=[policy_file.__file__])


class PolicyModel(PythonModel):
    """standardise -> MLP -> argmax (:func:`mlp_logits`, as :class:`lfo.learning.imitator.MLPPolicy`)."""

    def load_context(self, context):
        saved = _policy_file().read_policy(context.artifacts["policy"])
        self.mean, self.std, self.layers = saved.mean, saved.std, list(saved.layers)
        self.columns, self.controllers = saved.meta["columns"], np.asarray(saved.meta["controllers"])
        self.activation = saved.meta["activation"]

    def logits(self, X: np.ndarray) -> np.ndarray:
        return mlp_logits(X, self.mean, self.std, self.layers, self.activation)

    def predict(self, context, model_input: pd.DataFrame, params=None) -> pd.DataFrame:
        X = (model_input[self.columns] if isinstance(model_input, pd.DataFrame) else model_input)
        idx = self.logits(np.asarray(X, dtype=np.float64)).argmax(-1)
        return pd.DataFrame({"controller": self.controllers[idx], "controller_index": idx.astype(np.int64)})


if not __package__:  # run by MLflow as the model's code: the model it serves
    import mlflow

    mlflow.models.set_model(PolicyModel())
