"""Sweep definitions: expansion into experiments, override syntax, the errors a bad
file gets, and gathering rows from `dvc exp show --json` output."""
import pytest

from lfo.pipeline import sweeps as sw
from lfo.evaluation.metrics import wilson_interval

from .conftest import ROOT

PARAMS = ROOT / "params.yaml"
GOOD = """\
study: demo
question: What?
stages: [label]
base: {mission.n_missions: 4}
vary: {noise.sigma_z: [0.01, 0.02], train.features: [[team, intruders], [team]]}
columns:
  - {name: acc, metric: "reports/label/metrics.json:smoothed.accuracy"}
  - {name: mp, metric: "reports/evaluate/metrics.json:policies.phi_imm.mission_performance",
     wilson: ["reports/evaluate/metrics.json:policies.phi_imm.thwarted", "reports/evaluate/metrics.json:policies.phi_imm.breached"]}
plot: {x: noise.sigma_z}
"""


def _file(tmp_path, text):
    p = tmp_path / "s.yaml"
    p.write_text(text)
    return p


def test_grid_expands_to_named_points_with_override_syntax(tmp_path):
    s = sw.load(_file(tmp_path, GOOD), PARAMS)
    assert [s.experiment(p) for p in s.points] == ["demo-0", "demo-1", "demo-2", "demo-3"]
    assert s.swept == ("noise.sigma_z", "train.features")
    assert sw.set_overrides(s.points[1]) == ["mission.n_missions=4", "noise.sigma_z=0.01", "train.features=[team]"]


@pytest.mark.parametrize("change, message", [
    (("study: demo", "study: demo\nextra: 1"), "unknown key"),
    (("noise.sigma_z:", "noise.sigma_zz:"), "'noise.sigma_zz' is not a key of params.yaml"),
    (("[0.01, 0.02]", "[0.01, -0.02]"), "noise.sigma_z"),
    (("plot: {x: noise.sigma_z}", "plot: {x: imm.batch_missions}"), "plot.x"),
    (("metrics.json:smoothed", "metrics.json smoothed"), "columns\\[0\\]: .*dotted key"),
    (("stages: [label]\n", ""), "missing key 'stages'"),
])
def test_bad_definitions_name_the_file_and_the_key(tmp_path, change, message):
    path = _file(tmp_path, GOOD.replace(*change))
    with pytest.raises(sw.SweepError, match=message) as err:
        sw.load(path, PARAMS)
    assert str(path) in str(err.value)


def _exp(name, sigma, acc, features=("team",), ts="2026-12-13T10:00:00"):
    return {"revs": [{"name": name, "error": None, "data": {
        "rev": "abc", "timestamp": ts,
        "params": {"params.yaml": {"data": {"mission": {"n_missions": 4}, "noise": {"sigma_z": sigma},
                                            "train": {"features": list(features)}}}},
        "metrics": {"reports/label/metrics.json": {"data": {"smoothed": {"accuracy": acc}}},
                    "reports/evaluate/metrics.json": {"data": {"policies": {"phi_imm": {
                        "mission_performance": 0.9, "thwarted": 90, "breached": 10,
                        "ci95": [0.83, 0.94]}}}}}}}]}  # dvc exp show drops lists; wilson recomputes it


def test_gather_builds_one_row_per_point_and_refuses_gaps(tmp_path):
    s = sw.load(_file(tmp_path, GOOD), PARAMS)
    feats = [("team", "intruders"), ("team",), ("team", "intruders"), ("team",)]
    sig = [0.01, 0.01, 0.02, 0.02]
    exps = [_exp(f"demo-{i}", sig[i], 0.5 + i / 10, feats[i]) for i in range(4)]
    # an older run of demo-0 under another baseline is ignored (newest wins)
    old = _exp("demo-0", 0.01, 0.0, feats[0], ts="2026-01-01T00:00:00")
    rows = sw.gather(s, [{"experiments": exps}, {"experiments": [old]}])
    assert [r.values["acc"] for r in rows] == [0.5, 0.6, 0.7, 0.8]
    lo, hi = wilson_interval(90, 100)
    assert rows[0].intervals["mp"] == (lo, hi) and 0.82 < lo < 0.83 and 0.94 < hi < 0.95
    header, cells = sw.table(s, rows)
    assert header == ["point", "noise.sigma_z", "train.features", "acc", "mp"]
    assert cells[3][-1] == f"0.900 [{lo:.3f}, {hi:.3f}]"
    with pytest.raises(sw.SweepError, match="no finished experiment for demo-3"):
        sw.gather(s, [{"experiments": exps[:3]}])
    wrong = [*exps[:3], _exp("demo-3", 0.04, 0.8, feats[3])]
    with pytest.raises(sw.SweepError, match="demo-3 has noise.sigma_z=0.04"):
        sw.gather(s, [{"experiments": wrong}])
