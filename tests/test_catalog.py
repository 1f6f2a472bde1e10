"""dvc.yaml names exactly the catalog's paths (lfo/io/catalog.py): every stage's outs,
metrics and plots are its stage_outputs(), and every data dep is some stage's output."""
from pathlib import Path

import pytest
import yaml

from lfo.io import catalog

from .conftest import ROOT

KINDS = ("outs", "metrics", "plots")


def _stages():
    return yaml.safe_load((ROOT / catalog.DVC_YAML).read_text())["stages"]


def _declared(spec, kind) -> list[str]:
    return [e if isinstance(e, str) else next(iter(e)) for e in spec.get(kind, [])]


def test_the_catalog_has_every_stage_of_dvc_yaml():
    assert set(catalog.stage_outputs()) == set(_stages())


@pytest.mark.parametrize("stage", sorted(_stages()))
def test_dvc_yaml_declares_exactly_the_catalogs_outputs(stage):
    spec, mine = _stages()[stage], catalog.stage_outputs()[stage]
    for kind in KINDS:
        assert _declared(spec, kind) == mine.get(kind, []), (
            f"dvc.yaml stage {stage}: {kind} {_declared(spec, kind)}, lfo/io/catalog.py says {mine.get(kind, [])}")


def output_of(path: str) -> str | None:
    """The stage whose output ``path`` is (a folder output holds every file in it)."""
    for stage, kinds in catalog.stage_outputs().items():
        for paths in kinds.values():
            if any(path == p or Path(path).is_relative_to(p) for p in paths):
                return stage
    return None


@pytest.mark.parametrize("stage", sorted(_stages()))
def test_every_data_dep_is_a_stage_output(stage):
    for dep in _stages()[stage]["deps"]:
        if not dep.endswith(".py"):
            assert output_of(dep) not in (None, stage), f"dvc.yaml stage {stage}: dep {dep} is no other stage's output"


def test_the_defaults_are_the_catalogs():
    """What the stages write at their defaults: the catalog's files."""
    assert str(catalog.detail_path(catalog.LABEL_METRICS)) == "reports/label/detail.json"
    assert str(catalog.timing_path(catalog.train_report("imm"), "imm")) == "reports/train/imm_timing.json"
    assert str(catalog.policy_path("imm_smoothed")) == "data/models/imm_smoothed/policy.npz"
    assert str(catalog.mission_path(catalog.EPISODES, 7)) == "data/episodes/mission_0007.mcap"
    assert output_of("data/models/gt/policy.npz") == "train_gt" and output_of("reports/label/timing.json") == "label"
    assert output_of("reports/elsewhere.json") is None
