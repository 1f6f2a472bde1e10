from pathlib import Path

import pytest

from lfo import config

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _no_tracking_by_default(monkeypatch):
    """Unit tests do not write MLflow runs into the developer's store; the end-to-end
    pipeline test sets up its own repository and store."""
    monkeypatch.setenv("LFO_TRACKING", "0")


@pytest.fixture(scope="session")
def cfg():
    return config.load(ROOT / "params.yaml")


@pytest.fixture(scope="session")
def tiny_cfg(cfg):
    """Short missions for fast end-to-end checks."""
    return config.replace(cfg, **{"mission.episodes_per_mission": 2, "mission.n_missions": 3})


@pytest.fixture(scope="session", params=[5, 8], ids=lambda n: f"N{n}")
def team_cfg(request, cfg):
    """The default team and a team of 8 (radii grown by config.for_team)."""
    return config.for_team(cfg, request.param)
