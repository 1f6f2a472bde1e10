"""A sixth controller added the way a user adds one -- one module (tests/rendezvous.py) plus
params (``controllers.library`` and its ``controllers.rendezvous`` section) -- goes through
the whole pipeline: the IMM bank gets a sixth mode, the tables, figures, features,
policies, MCAP metadata, the scenario check and the Foxglove layout follow the library.
(The generic Jacobian, bank and convergence tests of tests/test_controllers.py run on it
too.)"""
import json
import subprocess

import numpy as np
import pytest

from lfo import config
from lfo.io.foxglove import episode_layout
from lfo.world.controllers import CONTROLLERS, Library, names

from .conftest import ROOT, SIXTH, with_sixth
from .test_controllers import assert_bank_is_each_controller
from .test_pipeline_e2e import _run, copy_repository

LIBRARY = tuple(CONTROLLERS) + ("rendezvous",)


def test_the_library_is_composed_from_the_params(six_cfg):
    lib = Library.from_config(six_cfg)
    assert lib.names == LIBRARY and names(six_cfg) == LIBRARY
    assert lib.controllers[5].gain == SIXTH["rendezvous"]["gain"]
    # the params round-trip: the library and the controller's own section are written back
    d = six_cfg.to_dict()
    assert d["controllers"]["library"] == SIXTH["library"] and d["controllers"]["rendezvous"] == SIXTH["rendezvous"]
    assert config.from_dict(d) == six_cfg
    assert "library" not in config.load(ROOT / "params.yaml").to_dict()["controllers"]  # the default is not written


@pytest.mark.parametrize("change, message", [
    (lambda c: c["controllers"].pop("rendezvous"), "missing key controllers.rendezvous"),
    (lambda c: c["controllers"]["rendezvous"].update(gain=-1.0), "controllers.rendezvous.gain = -1.0: must be positive"),
    (lambda c: c["controllers"]["rendezvous"].update(spin=1.0), "controllers.rendezvous.spin"),
    (lambda c: c["controllers"].update(library=SIXTH["library"][:5] + ["tests.nope"]), "cannot import 'tests.nope'"),
    (lambda c: c["controllers"].update(library=SIXTH["library"][:5] + ["rendezvous"]), "neither a built-in"),
    (lambda c: c["controllers"].update(library=SIXTH["library"] + ["star"]), "names a controller twice"),
    (lambda c: c["controllers"].update(extra={"x": 1}), "controllers.extra"),
])
def test_a_bad_library_is_refused_naming_the_key(cfg, change, message):
    d = with_sixth(cfg).to_dict()
    change(d)
    with pytest.raises(config.ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        config.from_dict(d)


def test_the_expert_needs_its_five_controllers(cfg):
    """A library without one of F's controllers is refused in one line (an LfoError, which
    every command reports as one line) when F is built."""
    from lfo.errors import LfoError
    from lfo.world.expert import Expert
    d = cfg.to_dict()
    d["controllers"]["library"] = ["cyclic_pursuit", "leader_follower", "circle", "wedge"]
    with pytest.raises(LfoError, match="lacks 'star', which the expert F runs"):
        Expert(config.from_dict(d))


def test_the_shipped_foxglove_layout_is_the_default_librarys():
    assert episode_layout(CONTROLLERS) == (ROOT / "foxglove" / "episode_layout.json").read_text()
    assert "5 rendezvous" in episode_layout(LIBRARY)


def test_six_controllers_through_the_pipeline(tmp_path):
    """`dvc repro evaluate` (simulate, extract, label, train x3, evaluate) at tiny params with
    the sixth controller, then the scenario check."""
    import pyarrow.parquet as pq
    from mcap.reader import make_reader

    from lfo.learning.imitator import MLPPolicy, layout_from_config

    env = copy_repository(tmp_path, {"controllers": SIXTH})
    env["LFO_TRACKING"] = "0"  # what this checks is the library through the stages (tracking: test_pipeline_e2e)
    _run(["python", "tests/fix_dvc_deps.py"], tmp_path, env)  # the library's own module becomes a code dep
    assert all("tests/rendezvous.py" in [d for d in s["deps"]] for s in
               __import__("yaml").safe_load((tmp_path / "dvc.yaml").read_text())["stages"].values())
    out = _run(["dvc", "repro", "evaluate"], tmp_path, env)
    assert "Running stage 'evaluate'" in out
    cfg = config.load(tmp_path / "params.yaml")
    assert names(cfg) == LIBRARY
    with open(tmp_path / "data/episodes/mission_0000.mcap", "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert json.loads(meta["lfo"]["controllers"]) == list(LIBRARY)
    labels = pq.read_table(tmp_path / "data/labels/labels.parquet")
    mu = np.stack([labels.column(f"mu_{c}").to_numpy() for c in LIBRARY], -1)
    np.testing.assert_allclose(mu.sum(-1), 1.0, atol=1e-9)  # a sixth mode in the IMM bank
    assert json.loads(labels.schema.metadata[b"lfo.controllers"]) == list(LIBRARY)
    label = json.loads((tmp_path / "reports/label/metrics.json").read_text())
    assert set(label["online"]["per_controller"]) == set(LIBRARY)
    assert label["online"]["per_controller"]["rendezvous"] is None  # F never runs it: no occurrences
    model = next((tmp_path / "data/models/imm").iterdir())
    policy = MLPPolicy(model, layout_from_config(cfg))
    assert policy.layout.controllers == LIBRARY
    assert policy.logits(np.zeros((1, policy.layout.width))).shape == (1, 6)  # one output per controller
    ev = json.loads((tmp_path / "reports/evaluate/detail.json").read_text())
    assert set(ev["policies"]["phi_rand"]["imitation"]["per_controller"]) == set(LIBRARY)
    check = tmp_path / "check.json"
    done = subprocess.run(["lfo", "scenario-check", "--episodes", "2", "--workers", "1", "--json", str(check)],
                          cwd=tmp_path, env=env, capture_output=True, text=True)
    assert done.returncode in (0, 1), done.stderr  # 1: not meaningful (2 episodes are no evidence)
    rep = json.loads(check.read_text())
    assert "held_rendezvous" in rep["policies"] and set(rep["policies"]["expert"]["controller_share"]) == set(LIBRARY)
    assert "every policy run (F, Phi_RAND, the 6 held controllers)" in rep["verdict"]["checks"]
    # editing the controller's module makes DVC re-run the pipeline
    with open(tmp_path / "tests/rendezvous.py", "a") as f:
        f.write("# edited\n")
    assert "simulate" in _run(["dvc", "status"], tmp_path, env)


def test_an_export_refuses_an_added_controller(six_cfg, tmp_path):
    from lfo.testbed.export import TestbedError, export
    with pytest.raises(TestbedError, match="'tests.rendezvous': not a built-in controller"):
        export(six_cfg, "expert", tmp_path / "x", episodes=1, progress=False)
    assert not (tmp_path / "x").exists()


def test_the_scenario_checks_share_is_over_the_controllers_f_runs():
    """F never runs an added controller: its zero share does not fail the check."""
    from lfo.evaluation.scenario import verdict
    share = {c: 0.2 for c in CONTROLLERS} | {"rendezvous": 0.0}
    rep = {"missions": 20, "policies": {"expert": {"mission_performance": 0.9, "controller_share": share,
                                                   "collisions": 0, "arena_exits": 0, "qp_infeasible": 0,
                                                   "episodes": 400}}}
    checks = verdict(rep)["checks"]
    assert checks["every controller >= 3% of F's time"]
    rep["policies"]["expert"]["controller_share"]["star"] = 0.01
    assert not verdict(rep)["checks"]["every controller >= 3% of F's time"]


def test_a_formation_with_its_own_field_is_not_stacked(six_cfg):
    """The bank stacks only formations that keep Formation's field; one that overrides it is
    evaluated alone, so the IMM models what the team runs."""
    from lfo.world.controllers.circle import Circle

    class Swirl(Circle):
        name = "swirl"

        def velocity(self, p, e):
            u = super().velocity(p, e)
            return u + 0.1 * np.stack([-p[..., 1], p[..., 0]], -1)

        def jacobian(self, p, e):
            J = super().jacobian(p, e)
            n = p.shape[-2]
            for i in range(n):
                J[..., i, 0, i, 1] -= 0.1
                J[..., i, 1, i, 0] += 0.1
            return J

    base = Library.from_config(six_cfg)
    lib = Library(base.controllers + (Swirl(six_cfg),), six_cfg.controllers.si_speed_max)
    assert_bank_is_each_controller(lib, np.random.default_rng(5), batch=3)
