"""D_GT and D_IMM (paper section V-B-2), built from the extracted tables.

D_GT  = {true controller, e_hat, true x}      (truth.parquet + observations.parquet)
D_IMM = {inferred f*, e_hat, x_hat}            (labels.parquet + observations.parquet)
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from .imitator import FeatureLayout, features
from .io.tables import TableError, read_checked, xy_columns
from .schema import label_columns, observation_columns, truth_columns

VARIANTS = ("gt", "imm")


class Dataset(NamedTuple):
    X: np.ndarray  # [row, feature]
    y: np.ndarray  # [row] controller labels of this data set
    truth: np.ndarray  # [row] the expert's true controller (scoring only)
    keys: np.ndarray  # [row] episode key: mission * 1_000_000 + episode


def _previous(labels: np.ndarray, mission: np.ndarray) -> np.ndarray:
    prev = np.empty_like(labels, dtype=np.int64)
    prev[0] = -1
    prev[1:] = labels[:-1]
    prev[1:][mission[1:] != mission[:-1]] = -1
    return prev


def build_dataset(variant: str, layout: FeatureLayout, observations: str | Path, truth: str | Path,
                  labels: str | Path | None = None) -> Dataset:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}: expected one of {VARIANTS}")
    n, m = layout.n_robots, layout.n_intruders
    obs = read_checked(observations, observation_columns(n, m))
    tru = read_checked(truth, truth_columns(n, m))
    mission = obs.column("mission").to_numpy()
    episode = obs.column("episode").to_numpy()
    if not np.array_equal(mission, tru.column("mission").to_numpy()):
        raise TableError(f"{truth}: rows do not match {observations}")
    true_ctrl = tru.column("controller").to_numpy().astype(np.int64)
    e_hat = xy_columns(obs, "e_hat", m)
    if variant == "gt":
        p, y = xy_columns(tru, "p", n), true_ctrl
    else:
        if labels is None:
            raise ValueError("the imm variant needs the labels table")
        lab = read_checked(labels, label_columns(n))
        if not np.array_equal(mission, lab.column("mission").to_numpy()):
            raise TableError(f"{labels}: rows do not match {observations}")
        p, y = xy_columns(lab, "x_hat", n), lab.column("label").to_numpy().astype(np.int64)
    X = features(layout, p, e_hat, _previous(y, mission))
    return Dataset(X, y, true_ctrl, mission.astype(np.int64) * 1_000_000 + episode)
