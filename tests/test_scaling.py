"""Scaling: the stages on a Dask cluster give the local pool's bytes; a team of 8 robots
runs through every stage; labels stream in windows without changing them."""
import hashlib
import json
import os

import numpy as np
import pytest
import yaml

from lfo.pipeline import cli
from lfo import config
from lfo.errors import LfoError
from lfo.io.tables import ObservationReader
from lfo.inference.labelling import label_missions
from lfo.parallel import SCHEDULER_ENV, imap_ordered


def _write_params(cfg, path):
    path.write_text(yaml.safe_dump(json.loads(json.dumps(cfg.to_dict())), sort_keys=False))
    return str(path)


def _stages(params, root, stages=("simulate", "extract", "label")):
    """The stage commands, in process, with every output under ``root``."""
    d = {"episodes": root / "episodes", "obs": root / "observations", "labels": root / "labels.parquet"}
    argv = {
        "simulate": ["simulate", "--out", str(d["episodes"]), "--metrics", str(root / "sim.json")],
        "extract": ["extract", "--episodes", str(d["episodes"]), "--out", str(d["obs"]),
                    "--metrics", str(root / "ext.json")],
        "label": ["label", "--observations", str(d["obs"] / "observations.parquet"),
                  "--truth", str(d["obs"] / "truth.parquet"), "--out", str(d["labels"]),
                  "--metrics", str(root / "label.json"), "--figure", str(root / "inference.png"),
                  "--timeline", str(root / "timeline.png")],
    }
    for s in stages:
        assert cli.main([*argv[s], "--params", params, "--workers", "2"]) == 0, s
    return d


def _digest(d):
    files = sorted(d["episodes"].glob("*.mcap")) + sorted(d["obs"].glob("*.parquet")) + [d["labels"]]
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in files}


@pytest.fixture(scope="module")
def small_params(tmp_path_factory, cfg):
    small = config.replace(cfg, **{"mission.n_missions": 3, "mission.episodes_per_mission": 2,
                                   "imm.batch_missions": 2})
    return _write_params(small, tmp_path_factory.mktemp("params") / "params.yaml")


def test_dask_local_cluster_gives_the_local_pool_bytes(tmp_path, small_params, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    local = _digest(_stages(small_params, tmp_path / "local"))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        monkeypatch.setenv(SCHEDULER_ENV, cluster.scheduler_address)
        remote = _digest(_stages(small_params, tmp_path / "dask"))
    assert len(local) == 3 + 3 + 1
    assert remote == local


def test_a_named_scheduler_without_dask_is_a_clear_error(monkeypatch):
    import builtins
    real = builtins.__import__

    def no_dask(name, *a, **kw):
        if name.startswith("dask"):
            raise ImportError("no dask here")
        return real(name, *a, **kw)

    monkeypatch.setenv(SCHEDULER_ENV, "tcp://127.0.0.1:1")
    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(LfoError, match=r"LFO_DASK_SCHEDULER.*pip install"):
        list(imap_ordered(abs, [1, 2], workers=2))


def test_bounded_window_keeps_order():
    assert list(imap_ordered(abs, range(-20, 0), workers=2, window=3)) == list(range(20, 0, -1))


def test_streamed_labels_equal_one_window(tmp_path, cfg):
    """Labelling in windows of 4 * batch_missions (what bounds the label stage's memory)
    gives the labels of one window holding every mission."""
    small = config.replace(cfg, **{"mission.n_missions": 5, "mission.episodes_per_mission": 1,
                                   "imm.batch_missions": 1})
    d = _stages(_write_params(small, tmp_path / "params.yaml"), tmp_path, ("simulate", "extract"))
    reader = ObservationReader(d["obs"] / "observations.parquet", 5, 3)
    assert reader.missions == [0, 1, 2, 3, 4]
    windowed = [lab for lab, _ in label_missions(small, reader, workers=1)]  # windows of 4 and 1
    whole = [lab for lab, _ in label_missions(config.replace(small, **{"imm.batch_missions": 2}),
                                              reader, workers=1)]  # one window of 8
    assert [lab.mission for lab in windowed] == [lab.mission for lab in whole] == [0, 1, 2, 3, 4]
    for a, b in zip(windowed, whole):
        for m in a.labels:
            np.testing.assert_array_equal(a.labels[m], b.labels[m], err_msg=m)
        for name in ("mu", "mu_lagged", "mu_smoothed", "x_hat"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12, err_msg=name)


def test_a_team_of_eight_runs_every_stage(tmp_path, cfg):
    """N = 8 (formation radii from config.for_team): simulate, extract, label, train the
    three policies and evaluate all five in closed loop, through the stage commands."""
    eight = config.replace(config.for_team(cfg, 8), **{
        "mission.n_missions": 2, "mission.episodes_per_mission": 3, "imm.batch_missions": 1,
        "train.epochs": 3, "evaluate.n_missions": 1, "evaluate.episodes_per_mission": 2, "evaluate.equivalence_missions": 1,
        "evaluate.animation_seconds": 1.0})
    params = _write_params(eight, tmp_path / "params.yaml")
    d = _stages(params, tmp_path)
    label = json.loads((tmp_path / "label.json").read_text())
    assert label["smoothed"]["accuracy"] > 0.85, label["smoothed"]["accuracy"]
    sim = json.loads((tmp_path / "sim.json").read_text())
    assert sim["collisions"] == 0 and sim["arena_exits"] == 0
    obs, truth = str(d["obs"] / "observations.parquet"), str(d["obs"] / "truth.parquet")
    for variant in ("gt", "imm", "imm_smoothed"):
        assert cli.main(["train", "--variant", variant, "--params", params, "--observations", obs,
                         "--truth", truth, "--labels", str(d["labels"]), "--out", str(tmp_path / "models" / variant),
                         "--report", str(tmp_path / f"{variant}.json"),
                         "--curve", str(tmp_path / f"{variant}.png")]) == 0
    assert cli.main(["evaluate", "--params", params, "--workers", "2", "--truth", truth,
                     "--models", str(tmp_path / "models"), "--train-reports", str(tmp_path),
                     "--episodes-out", str(tmp_path / "evaluate"), "--out", str(tmp_path / "report")]) == 0
    ev = json.loads((tmp_path / "report" / "detail.json").read_text())
    for name, pol in ev["policies"].items():
        assert pol["episodes"] == 2 and pol["collisions"] == 0, name
    assert os.path.getsize(tmp_path / "evaluate" / "phi_imm" / "mission_0000.mcap") > 0
