"""The files of a Robotarium experiment folder (docs/robotarium.md): beside ``main.py``,
``experiment.json`` and a learned policy's ``policy.npz`` (lfo/io/policy_file.py), both
written by ``lfo robotarium export``; the recording a run saves (one ``<name>.npy`` per
array and ``run.json``), read back by ``lfo robotarium check`` and ``import``.

Numpy and the standard library only: copied as it is into every export's lfo_runtime/,
where lfo/testbed/runtime.py saves the recording with it.
"""
from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from .atomic import atomic_path
from .policy_file import ArrayFileError, npy_header  # noqa: F401 - ArrayFileError: read_array's

EXPERIMENT = "experiment.json"
POLICY = "policy.npz"
RUN_META = "run.json"


def read_experiment(folder: str) -> dict[str, Any]:
    """An experiment folder's ``experiment.json``."""
    with open(os.path.join(folder, EXPERIMENT)) as fh:
        return json.load(fh)


def save_recording(run_dir: str, recording: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """One ``<name>.npy`` per array and ``run.json``, each written to a temp file and renamed."""
    os.makedirs(run_dir, exist_ok=True)
    for name, arr in recording.items():
        with atomic_path(os.path.join(run_dir, f"{name}.npy")) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, arr, allow_pickle=False)
    with atomic_path(os.path.join(run_dir, RUN_META)) as tmp:
        with open(tmp, "w") as fh:
            json.dump(meta, fh, indent=1, sort_keys=True)


def read_run_meta(run_dir: str) -> dict[str, Any]:
    """A recording's ``run.json``; :class:`OSError` or :class:`ValueError` (not JSON) as they come."""
    with open(os.path.join(run_dir, RUN_META)) as fh:
        return json.loads(fh.read())


def read_array(path: str) -> np.ndarray:
    """One array of a recording, its header checked first (:func:`npy_header`: no object
    dtype, never unpickled; a shape claiming the bytes the file holds, before anything of
    that size is allocated).  :class:`ArrayFileError` for those, :class:`OSError` or
    :class:`ValueError` as they come."""
    with open(path, "rb") as fh:
        npy_header(fh, os.fstat(fh.fileno()).st_size)
        fh.seek(0)
        return np.lib.format.read_array(fh, allow_pickle=False)
