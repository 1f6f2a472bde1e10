import copy

import pytest
import yaml

from lfo import config
from lfo.config import ConfigError

from .conftest import ROOT


def _raw():
    return yaml.safe_load((ROOT / "params.yaml").read_text())


def test_defaults_load(cfg):
    assert cfg.team.n_robots == 5 and cfg.intruders.n_intruders == 3
    assert cfg.robot.dt == pytest.approx(0.033)
    with pytest.raises(Exception):
        cfg.robot.dt = 1.0  # frozen


@pytest.mark.parametrize("mutate, key, value", [
    (lambda d: d["regions"].__setitem__("bogus", 1), "regions.bogus", "1"),
    (lambda d: d.__setitem__("extra", {}), "extra", "{}"),
    (lambda d: d["robot"].pop("dt"), "robot.dt", None),
    (lambda d: d["team"].__setitem__("n_robots", 2), "team.n_robots", "2"),
    (lambda d: d["team"].__setitem__("n_robots", 4.5), "team.n_robots", "4.5"),
    (lambda d: d["regions"].__setitem__("r_B", -0.1), "regions.r_B", "-0.1"),
    (lambda d: d["regions"].__setitem__("r_r", 0.99), "regions.r_r", "0.99"),  # above r_R 0.95
    (lambda d: d["noise"].__setitem__("dropout_rate", 1.5), "noise.dropout_rate", "1.5"),
    (lambda d: d["noise"].__setitem__("sigma_z", "small"), "noise.sigma_z", "'small'"),
    (lambda d: d["intruders"].__setitem__("n_intruders", True), "intruders.n_intruders", "True"),
    (lambda d: d["barrier"].__setitem__("wall_margin", 0.05), "barrier.wall_margin", "0.05"),
    (lambda d: d["imm"].__setitem__("motion_model", "safety_filterd"), "imm.motion_model", "'safety_filterd'"),
    (lambda d: d["imm"].__setitem__("motion_model", None), "imm.motion_model", None),
    (lambda d: d["train"].__setitem__("lr_schedule", "cosin"), "train.lr_schedule", "'cosin'"),
    (lambda d: d["train"].pop("lr_schedule"), "train.lr_schedule", None),
])
def test_bad_params_are_named(mutate, key, value):
    raw = copy.deepcopy(_raw())
    mutate(raw)
    with pytest.raises(ConfigError) as err:
        config.from_dict(raw, "params.yaml")
    msg = str(err.value)
    assert msg.startswith("params.yaml: ") and key in msg
    if value is not None:
        assert value in msg


def test_load_names_the_file(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("seed: [\n")
    with pytest.raises(ConfigError, match="p.yaml"):
        config.load(bad)
    with pytest.raises(ConfigError, match="missing.yaml"):
        config.load(tmp_path / "missing.yaml")


def test_replace_revalidates(cfg):
    assert config.replace(cfg, **{"noise.sigma_z": 0.02}).noise.sigma_z == 0.02
    with pytest.raises(ConfigError, match="noise.sigma_z"):
        config.replace(cfg, **{"noise.sigma_z": -1.0})
    with pytest.raises(ConfigError, match="noise.nope"):
        config.replace(cfg, **{"noise.nope": 1.0})


def _params_with(tmp_path, old: str, new: str):
    text = (ROOT / "params.yaml").read_text()
    assert old in text
    path = tmp_path / "params.yaml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_a_key_given_twice_is_refused_with_its_path_and_lines(tmp_path):
    text = (ROOT / "params.yaml").read_text()
    line = text[:text.index("  dt: 0.033")].count("\n") + 1
    path = _params_with(tmp_path, "  dt: 0.033", "  dt: 0.033\n  dt: 0.5")
    with pytest.raises(ConfigError) as err:
        config.load(path)
    assert str(err.value) == (f"{path}:{line + 1}: robot.dt = 0.5: given twice (first on line {line}); keep one")
    top = tmp_path / "top.yaml"
    top.write_text(text + "seed: 7\n")
    with pytest.raises(ConfigError, match=r"top.yaml:\d+: seed = 7: given twice"):
        config.load(top)


@pytest.mark.parametrize("written", ["1e-2", "1E-2", "1.0e-2", "1.e-2", "10e-3", "+1e-2", "0.01", ".01",
                                     "1.0E-02", "0.1e-1"])
def test_every_written_float_is_a_float(tmp_path, written):
    cfg = config.load(_params_with(tmp_path, "sigma_z: 0.01 ", f"sigma_z: {written} "))
    assert cfg.noise.sigma_z == 0.01 and type(cfg.noise.sigma_z) is float


def test_integral_floats_are_integers_and_others_still_refused(tmp_path):
    assert config.load(_params_with(tmp_path, "max_steps: 40000", "max_steps: 4e4")).mission.max_steps == 40000
    with pytest.raises(ConfigError, match=r"mission.max_steps = 40000.5: expected an integer"):
        config.load(_params_with(tmp_path, "max_steps: 40000", "max_steps: 40000.5"))
    with pytest.raises(ConfigError, match=r"noise.sigma_z = '1e-2x': expected a number"):
        config.load(_params_with(tmp_path, "sigma_z: 0.01 ", "sigma_z: 1e-2x "))
