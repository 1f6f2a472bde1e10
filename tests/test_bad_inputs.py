"""Bad inputs end a stage with one line naming the file, the field and the value (exit
2) before any work; a bug keeps its traceback."""
import contextlib
import io

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from lfo.world.controllers import CONTROLLERS
from lfo.io import schema
from lfo.pipeline.cli import main as cli
from lfo.io.episodes import params_json
from lfo.io.tables import table_metadata


def _table(cols, missions, meta, rows=5):
    """A table with the columns ``cols`` (of lfo.io.schema) and ``rows`` steps per mission."""
    rng = np.random.default_rng(0)
    n = rows * len(missions)
    data = {}
    for c in cols:
        if c.name == "mission":
            data[c.name] = np.repeat(missions, rows).astype(np.int32)
        elif c.name == "step":
            data[c.name] = np.tile(np.arange(rows), len(missions)).astype(np.int32)
        elif pa.types.is_floating(c.dtype):
            data[c.name] = rng.normal(size=n)
        elif pa.types.is_boolean(c.dtype):
            data[c.name] = np.zeros(n, bool)
        elif pa.types.is_string(c.dtype):
            data[c.name] = np.array(["x"] * n, dtype=object)
        else:
            data[c.name] = np.zeros(n, c.dtype.to_pandas_dtype())
    return pa.Table.from_pydict(data, schema=schema.arrow_schema(cols, meta))


@pytest.fixture
def tables(cfg, tmp_path):
    """params and well-formed observations, truth and labels of two missions."""
    n, m = cfg.team.n_robots, cfg.intruders.n_intruders
    meta = table_metadata(cfg, params_json(cfg))
    paths = {"params": tmp_path / "params.yaml", "observations": tmp_path / "observations.parquet",
             "truth": tmp_path / "truth.parquet", "labels": tmp_path / "labels.parquet"}
    paths["params"].write_text(yaml.safe_dump(cfg.to_dict()))
    pq.write_table(_table(schema.observation_columns(n, m), [0, 1], meta), paths["observations"])
    pq.write_table(_table(schema.truth_columns(n, m), [0, 1], meta), paths["truth"])
    pq.write_table(_table(schema.label_columns(n, CONTROLLERS), [0, 1], {}), paths["labels"])
    return paths


def _rewrite(path, change):
    pq.write_table(change(pq.read_table(path)), path)


def _run(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli(argv)
    return rc, err.getvalue()


def _label(p, tmp_path):
    return _run(["label", "--params", str(p["params"]), "--observations", str(p["observations"]),
                 "--truth", str(p["truth"]), "--out", str(tmp_path / "labels_out.parquet"),
                 "--metrics", str(tmp_path / "m.json"), "--figure", str(tmp_path / "f.png"),
                 "--timeline", str(tmp_path / "t.png"), "--workers", "1"])


def _train(p, tmp_path, variant):
    return _run(["train", "--variant", variant, "--params", str(p["params"]),
                 "--observations", str(p["observations"]), "--truth", str(p["truth"]),
                 "--labels", str(p["labels"]), "--out", str(tmp_path / "model"),
                 "--report", str(tmp_path / "r.json"), "--curve", str(tmp_path / "c.png")])


def _refused(rc, err, *words):
    lines = [line for line in err.splitlines() if ": error: " in line]
    assert rc == 2 and "Traceback" not in err, err
    assert len(lines) == 1 and all(w in lines[0] for w in words), err


@pytest.mark.parametrize("column", ["z_y_2", "episode", "e_hat_x_1", "step"])
def test_observations_missing_any_column_are_refused_before_work(tables, tmp_path, column):
    _rewrite(tables["observations"], lambda t: t.drop_columns([column]))
    rc, err = _label(tables, tmp_path)
    _refused(rc, err, f"{tables['observations']}: column {column} missing")
    assert not (tmp_path / "labels_out.parquet").exists() and "batch/s" not in err  # no progress bar: no work


def test_a_column_of_the_wrong_dtype_is_refused(tables, tmp_path):
    def as_string(t):
        i = t.schema.get_field_index("z_x_0")
        return t.set_column(i, "z_x_0", pa.array(["0.1"] * len(t)))
    _rewrite(tables["observations"], as_string)
    _refused(*_label(tables, tmp_path), f"{tables['observations']}: column z_x_0 has dtype string, expected double")


def test_truth_lacking_a_mission_is_refused_before_work(tables, tmp_path):
    _rewrite(tables["truth"], lambda t: t.filter(pa.compute.equal(t.column("mission"), 0)))
    rc, err = _label(tables, tmp_path)
    _refused(rc, err, f"{tables['truth']}: mission = 1: no rows")
    assert "batch/s" not in err


@pytest.mark.parametrize("variant, table, column", [("imm", "labels", "label_online"), ("gt", "truth", "p_y_4"),
                                                    ("gt", "observations", "e_hat_y_2")])
def test_train_checks_every_table_it_reads(tables, tmp_path, variant, table, column):
    _rewrite(tables[table], lambda t: t.drop_columns([column]))
    _refused(*_train(tables, tmp_path, variant), f"{tables[table]}: column {column} missing")


def test_train_refuses_a_truth_controller_of_another_dtype(tables, tmp_path):
    def as_float(t):
        i = t.schema.get_field_index("controller")
        return t.set_column(i, "controller", pa.array(np.zeros(len(t))))
    _rewrite(tables["truth"], as_float)
    _refused(*_train(tables, tmp_path, "gt"), f"{tables['truth']}: column controller has dtype double, expected int8")


def test_a_directory_in_place_of_a_mission_file_is_refused(cfg, tmp_path):
    small = tmp_path / "params.yaml"
    small.write_text(yaml.safe_dump({**cfg.to_dict(), "mission": {**cfg.to_dict()["mission"], "n_missions": 2}}))
    episodes = tmp_path / "episodes"
    (episodes / "mission_0001.mcap").mkdir(parents=True)
    (episodes / "mission_0000.mcap").write_bytes(b"")
    rc, err = _run(["extract", "--params", str(small), "--episodes", str(episodes), "--out", str(tmp_path / "o"),
                    "--metrics", str(tmp_path / "m.json"), "--workers", "1"])
    _refused(rc, err, f"{episodes / 'mission_0001.mcap'}: not a file")


def test_a_bug_keeps_its_traceback(tables, tmp_path, monkeypatch):
    """Only the project's error type is an expected failure: a ValueError from inside a
    stage (here injected into the label stage's work) propagates out of ``lfo``."""
    import lfo.inference.labelling

    def broken(*args, **kwargs):
        raise ValueError("a bug")
        yield  # pragma: no cover
    monkeypatch.setattr(lfo.inference.labelling, "label_missions", broken)
    with pytest.raises(ValueError, match="a bug"):
        _label(tables, tmp_path)


def _set(column, row, value):
    def change(t):
        i = t.schema.get_field_index(column)
        a = t.column(column).to_numpy().copy()
        a[row] = value
        return t.set_column(i, column, pa.array(a, t.schema.field(column).type))
    return change


@pytest.mark.parametrize("column, value, words", [
    ("z_x_0", np.inf, "mission = 0, step 2: z_x_0 = inf: not a position"),
    ("e_hat_y_1", -1e300, "mission = 0, step 2: e_hat_y_1 = -1e+300: not a position"),
    ("step", 7, "mission = 0: row 2 has step = 7, expected 2"),
    ("episode", -1, "mission = 0, step 2: episode goes back from 0 to -1")])
def test_observations_that_cannot_be_positions_or_in_order_are_refused(tables, tmp_path, column, value, words):
    """Infinite or astronomically large positions (the IMM's covariance would stop being
    positive definite: a traceback) and rows out of order (a silently different answer):
    one line naming the file, the mission, the step and the value.  NaN stays: a dropped frame."""
    _rewrite(tables["observations"], _set(column, 2, value))
    _refused(*_label(tables, tmp_path), f"{tables['observations']}: {words}")
    assert not (tmp_path / "labels_out.parquet").exists()


def test_a_mission_whose_first_frame_is_not_observed_is_refused(tables, tmp_path):
    """The IMM starts from a mission's first frame (simulate never drops it): a table whose
    step 0 is NaN is refused in one line (it was a ValueError traceback from the filter)."""
    _rewrite(tables["observations"], _set("z_x_0", 0, np.nan))
    _refused(*_label(tables, tmp_path), f"{tables['observations']}: mission = 0, step 0: z is NaN")


def test_simulate_never_drops_a_missions_first_frame(tiny_cfg):
    """With frames dropped at random (dropout_rate 0.9), every mission's step 0 is seen; later
    steps are dropped at about the rate."""
    from lfo import config
    from lfo.world.expert import Expert
    from lfo.world.mission import run_mission
    cfg = config.replace(tiny_cfg, **{"noise.dropout_rate": 0.9, "mission.episodes_per_mission": 1})
    for m in range(3):
        rec = run_mission(cfg, m, Expert(cfg))
        assert not np.isnan(rec.z[0]).any()
        assert 0.8 < np.isnan(rec.z[1:, 0, 0]).mean() < 0.97
