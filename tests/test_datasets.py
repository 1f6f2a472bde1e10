"""D_GT and D_IMM: rows aligned across tables, the previous controller reset per mission."""
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lfo.world.controllers import CONTROLLERS
from lfo.learning.datasets import build_dataset, previous_controller
from lfo.learning.imitator import FeatureLayout
from lfo.io.schema import label_columns, observation_columns, truth_columns

LAYOUT = FeatureLayout(("team", "intruders", "previous_controller"), False, 3, 1)


def _tables(tmp_path, shuffle_labels=False, drop_label_row=False):
    """Two missions (5 and 4 steps) with values that encode (mission, step)."""
    mission = np.r_[np.zeros(5, np.int32), np.ones(4, np.int32)]
    step = np.r_[np.arange(5), np.arange(4)].astype(np.int32)
    code = mission * 100.0 + step
    keys = {"mission": mission, "episode": np.zeros(9, np.int32), "step": step}
    obs = dict(keys, t=step * 0.033)
    for i in range(3):
        obs[f"z_x_{i}"], obs[f"z_y_{i}"] = code + i, -code
    obs["e_hat_x_0"], obs["e_hat_y_0"] = code + 0.5, code - 0.5
    truth = dict(keys, controller=(step % 5).astype(np.int8))
    for i in range(3):
        truth[f"p_x_{i}"], truth[f"p_y_{i}"] = code + 10 * i, code
    labels = dict(keys, label_online=((step + 1) % 5).astype(np.int8), label_smoothed=(step % 5).astype(np.int8))
    for i in range(3):
        labels[f"x_hat_x_{i}"], labels[f"x_hat_y_{i}"] = code + 20 * i, code
    if shuffle_labels:
        order = np.r_[1, 0, np.arange(2, 9)]
        labels = {k: v[order] for k, v in labels.items()}
    if drop_label_row:
        labels = {k: v[:-1] for k, v in labels.items()}
    paths = {}
    schemas = {"observations": observation_columns(3, 1), "truth": truth_columns(3, 1), "labels": label_columns(3, CONTROLLERS)}
    for name, cols in (("observations", obs), ("truth", truth), ("labels", labels)):
        paths[name] = tmp_path / f"{name}.parquet"
        n = len(cols["mission"])  # every column of the real schema; the unset ones zero
        full = {c.name: pa.array(cols[c.name] if c.name in cols else np.zeros(n), type=c.dtype)
                for c in schemas[name]}
        pq.write_table(pa.table(full), paths[name])
    return paths, code


def test_previous_controller_resets_at_every_mission():
    labels = np.array([3, 3, 1, 4, 0, 2, 2])
    mission = np.array([0, 0, 0, 1, 1, 5, 5])
    np.testing.assert_array_equal(previous_controller(labels, mission), [-1, 3, 3, -1, 4, -1, 2])


def test_d_imm_rows_are_aligned_with_the_observations(tmp_path):
    paths, code = _tables(tmp_path)
    ds = build_dataset("imm", LAYOUT, paths["observations"], paths["truth"], paths["labels"])
    # team features are x_hat of the same (mission, step), intruders e_hat of the same row
    np.testing.assert_array_equal(ds.X[:, 0], code)  # x_hat_x_0
    np.testing.assert_array_equal(ds.X[:, 6], code + 0.5)  # e_hat_x_0
    step = np.r_[np.arange(5), np.arange(4)]
    np.testing.assert_array_equal(ds.y, (step + 1) % 5)  # the online labels
    np.testing.assert_array_equal(ds.truth, step % 5)
    # previous controller one-hot: the previous row's label, none at each mission's first row
    prev = ds.X[:, 8:].argmax(1) - (ds.X[:, 8:].sum(1) == 0) * 10
    np.testing.assert_array_equal(prev[[0, 5]], [-10, -10])
    np.testing.assert_array_equal(prev[1:5], ds.y[:4])
    smoothed = build_dataset("imm_smoothed", LAYOUT, paths["observations"], paths["truth"], paths["labels"])
    np.testing.assert_array_equal(smoothed.y, step % 5)
    gt = build_dataset("gt", LAYOUT, paths["observations"], paths["truth"])
    np.testing.assert_array_equal(gt.X[:, 2], code + 10)  # p_x_1 of the same row


@pytest.mark.parametrize("kind", ["shuffle_labels", "drop_label_row"])
def test_misaligned_labels_are_refused(tmp_path, kind):
    paths, _ = _tables(tmp_path, **{kind: True})
    with pytest.raises(ValueError, match="labels.parquet: label rows do not match"):
        build_dataset("imm", LAYOUT, paths["observations"], paths["truth"], paths["labels"])
