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
from lfo.world.controllers import CONTROLLERS, Library, LibraryError, names

from .conftest import ROOT, SIXTH, with_sixth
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
    from lfo.world.expert import Expert
    d = cfg.to_dict()
    d["controllers"]["library"] = ["cyclic_pursuit", "leader_follower", "circle", "wedge"]
    with pytest.raises(LibraryError, match="lacks 'star'"):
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
