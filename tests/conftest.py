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


#: the test files that take longest (seconds on 2 cores, 2026-12-18), started first so that
#: the two workers finish together: pytest-xdist hands out whole files (--dist loadfile) in
#: the order collected (--no-loadscope-reorder); the others keep their order after these
SLOW_FILES = {"test_pipeline_e2e.py": 90, "test_sixth_controller.py": 35, "test_scaling.py": 35,
              "test_tracking.py": 12, "test_faults.py": 15, "test_testbed.py": 25, "test_batch_engine.py": 20, "test_safety_long.py": 20}


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: -SLOW_FILES.get(item.path.name, 0))  # stable: file order kept within

