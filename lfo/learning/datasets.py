"""D_GT and D_IMM (paper section V-B-2), built from the extracted tables.

D_GT  = {true controller, e_hat, true x}      (truth.parquet + observations.parquet)
D_IMM = {inferred f*, e_hat, x_hat}            (labels.parquet + observations.parquet)

e_hat is the imitator's own observation of the intruders in both (what it will see
in closed loop).  Variants: ``gt``; ``imm``, the paper's method (labels = online MAP,
mu after z(k)); ``imm_smoothed``, ours (forward-backward smoothed labels).
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from .imitator import FeatureLayout, features
from ..io.tables import TableError, read_checked, xy_columns
from ..inference.labelling import VARIANT_LABELS
from ..io.schema import label_columns, observation_columns, truth_columns

VARIANTS = ("gt",) + tuple(VARIANT_LABELS)


class Dataset(NamedTuple):
    X: np.ndarray  # [row, feature]
    y: np.ndarray  # [row] controller labels of this data set
    truth: np.ndarray  # [row] the expert's true controller (scoring only)
    keys: np.ndarray  # [row] episode key: mission * 1_000_000 + episode


def previous_controller(labels: np.ndarray, mission: np.ndarray) -> np.ndarray:
    """The previous row's label, -1 at the first row of every mission (rows in mission
    order, steps in order within a mission)."""
    prev = np.empty_like(labels, dtype=np.int64)
    if not len(labels):
        return prev
    prev[0] = -1
    prev[1:] = labels[:-1]
    prev[1:][mission[1:] != mission[:-1]] = -1
    return prev


def _aligned(name: str, path, keys: dict[str, np.ndarray], tbl, ref: str) -> None:
    """The rows of ``tbl`` must be the rows of the observations, key for key."""
    for k, v in keys.items():
        other = tbl.column(k).to_numpy()
        if len(other) != len(v) or not np.array_equal(other, v):
            where = int(np.flatnonzero(other != v)[0]) if len(other) == len(v) else min(len(other), len(v))
            raise TableError(f"{path}: {name} rows do not match {ref} (column {k!r} differs first at row {where}"
                             f"; {len(other)} rows vs {len(v)})")


def build_dataset(variant: str, layout: FeatureLayout, observations: str | Path, truth: str | Path,
                  labels: str | Path | None = None) -> Dataset:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}: expected one of {VARIANTS}")
    n, m = layout.n_robots, layout.n_intruders
    xy = lambda prefix, count: [f"{prefix}_{a}_{i}" for i in range(count) for a in "xy"]  # noqa: E731
    key_cols = ["mission", "step"]  # schemas are checked whole; only the columns used are read
    obs = read_checked(observations, observation_columns(n, m), key_cols + ["episode"] + xy("e_hat", m))
    tru = read_checked(truth, truth_columns(n, m), key_cols + ["controller"] + (xy("p", n) if variant == "gt" else []))
    mission = obs.column("mission").to_numpy()
    keys = {"mission": mission, "step": obs.column("step").to_numpy()}
    _aligned("truth", truth, keys, tru, observations)
    episode = obs.column("episode").to_numpy()
    true_ctrl = tru.column("controller").to_numpy().astype(np.int64)
    e_hat = xy_columns(obs, "e_hat", m)
    if variant == "gt":
        p, y = xy_columns(tru, "p", n), true_ctrl
    else:
        if labels is None:
            raise ValueError(f"the {variant} variant needs the labels table")
        lab = read_checked(labels, label_columns(n, layout.controllers),
                           key_cols + xy("x_hat", n) + [f"label_{VARIANT_LABELS[variant]}"])
        _aligned("label", labels, keys, lab, observations)
        p, y = xy_columns(lab, "x_hat", n), lab.column(f"label_{VARIANT_LABELS[variant]}").to_numpy().astype(np.int64)
    X = features(layout, p, e_hat, previous_controller(y, mission))
    return Dataset(X, y, true_ctrl, mission.astype(np.int64) * 1_000_000 + episode)
