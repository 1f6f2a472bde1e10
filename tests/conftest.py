from pathlib import Path

import pytest

from lfo import config

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def cfg():
    return config.load(ROOT / "params.yaml")


@pytest.fixture(scope="session")
def tiny_cfg(cfg):
    """Short missions for fast end-to-end checks."""
    return config.replace(cfg, **{"mission.episodes_per_mission": 2, "mission.n_missions": 3})
