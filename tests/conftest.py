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


#: the sixth controller the tests add through one module plus params (tests/rendezvous.py)
SIXTH = {"library": ["cyclic_pursuit", "leader_follower", "circle", "wedge", "star", "tests.rendezvous"],
         "rendezvous": {"gain": 0.5, "r_meet": 0.45}}


def with_sixth(cfg):
    """``cfg`` with the rendezvous controller appended to the library."""
    d = cfg.to_dict()
    d["controllers"].update(SIXTH)
    return config.from_dict(d, "<six controllers>")


@pytest.fixture(scope="session")
def six_cfg(cfg):
    return with_sixth(cfg)
