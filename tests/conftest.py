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


#: compiled before the workers start (pytest_sessionstart): the IMM's kernels for the default
#: library, and the mission engine's (one short expert episode)
_WARM_UP = {
    "imm": "from lfo import config\nfrom lfo.inference.labelling import warm_up\n"
           "warm_up(config.load('params.yaml'))\n",
    "engine": "from lfo import config\nfrom lfo.world.expert import Expert\nfrom lfo.world.mission import run_mission\n"
              "cfg = config.replace(config.load('params.yaml'), **{'mission.episodes_per_mission': 1, "
              "'mission.n_missions': 1})\nrun_mission(cfg, 0, Expert(cfg))\n",
}


def pytest_sessionstart(session):
    """In the controlling process, before pytest-xdist starts its workers: compile the numba
    kernels into numba's on-disk cache (lfo/**/__pycache__) in two processes side by side.
    In a fresh clone every worker, and every stage the end-to-end tests run, would otherwise
    compile its own copy of the same kernels at once; with the cache warm this loads it
    (about a second).  ``LFO_TEST_WARM_UP=0`` skips it."""
    import os
    import subprocess
    import sys
    if hasattr(session.config, "workerinput") or os.environ.get("LFO_TEST_WARM_UP", "1") == "0":
        return
    env = {**os.environ, "PYTHONPATH": str(ROOT), "LFO_TRACKING": "0"}
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) for code in _WARM_UP.values()]
    for name, proc in zip(_WARM_UP, procs):
        _, err = proc.communicate()
        if proc.returncode:  # the tests themselves will say what is wrong; say it here too
            print(f"conftest: compiling the {name} kernels failed:\n{err[-2000:]}", file=sys.stderr)
