"""lfo on the Robotarium: constants against rps's source, the exported runtime against
lfo (quadprog's barrier, the torch model, the expert), the exported folder in rps with
lfo, torch, quadprog, yaml, pandas and mlflow unimportable, the current simulator's (V2)
interface, the recording back into an MCAP extract accepts, bad inputs."""
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lfo.world.controllers import N_CONTROLLERS
from lfo import config
from lfo.testbed import export as testbed
from lfo.testbed import runtime as tx
from lfo.world.expert import Expert, expert_policy
from lfo.learning.imitator import TRAIN, VALIDATION, MLPPolicy, features, layout_from_config, save_policy, train_policy
from lfo.world.mission import EVALUATION, World, run_mission
from lfo.world.robot import barrier_filter, projected_points, unicycle_step

rps_robotarium = pytest.importorskip("rps.robotarium")
pytest.importorskip("cvxopt")

BLOCKED = ("lfo", "torch", "quadprog", "yaml", "pandas", "mlflow", "pyarrow", "mcap", "tqdm")
BLOCKER = f"""
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {BLOCKED!r}:
            raise ImportError("blocked for this test: " + name)
sys.meta_path.insert(0, _Block())
"""


def _run_blocked(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCKER + code], cwd=cwd, capture_output=True, text=True,
                          env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"})


@pytest.fixture(scope="module")
def short_cfg(cfg):
    return config.replace(cfg, **{"mission.n_missions": 1})


@pytest.fixture(scope="module")
def tiny_models(cfg, tmp_path_factory):
    """A Phi trained for a few epochs on the expert's choices of one short mission,
    saved as data/models/imm/policy.npz would be; and its training result."""
    c = config.replace(cfg, **{"mission.episodes_per_mission": 3})
    rec = run_mission(c, 0, Expert(c))
    layout = layout_from_config(cfg)
    X = features(layout, projected_points(rec.pose, 0.05), rec.e_hat)
    split = np.where(np.arange(len(X)) % 5 == 0, VALIDATION, TRAIN)
    import dataclasses
    res = train_policy(X, rec.controller.astype(np.int64), split, dataclasses.replace(cfg.train, epochs=3), N_CONTROLLERS)
    root = tmp_path_factory.mktemp("models")
    for variant in ("gt", "imm"):
        (root / variant).mkdir()
        save_policy(root / variant / "policy.npz", res, layout, cfg.train, variant)
    return root, res


# ------------------------------------------------------------ constants, step, QP
def test_constants_equal_the_released_rps_and_the_testbed_wheel_base_bounds_its_angular_clip(cfg):
    from rps.robotarium import Robotarium
    r = Robotarium(number_of_robots=1, show_figure=False, initial_conditions=np.zeros((3, 1)))
    rb, a = cfg.robot, cfg.arena
    assert (rb.dt, rb.v_max, rb.diameter, rb.wheel_radius, rb.base_length) == (
        r.time_step, r.max_linear_velocity, r.robot_diameter, r.wheel_radius, r.base_length)
    assert rb.wheel_speed_max == pytest.approx(r.max_wheel_velocity, rel=1e-12)
    assert [a.x_min, a.y_min, a.x_max - a.x_min, a.y_max - a.y_min] == pytest.approx(r.boundaries)
    # wheel rows at 0.11: |w| <= 2 r wheel_max / 0.11, exactly the released rps's own angular clip
    w_max = 2 * rb.wheel_radius * rb.wheel_speed_max / cfg.testbed.base_length
    assert w_max == pytest.approx(r.max_angular_velocity, rel=1e-12)


def test_lfo_robot_step_equals_rps_step():
    from rps.robotarium import Robotarium
    rng = np.random.default_rng(0)
    pose = np.stack([rng.uniform(-1, 1, 8), rng.uniform(-0.6, 0.6, 8), rng.uniform(-np.pi, np.pi, 8)], -1)
    r = Robotarium(number_of_robots=8, show_figure=False, sim_in_real_time=False, initial_conditions=pose.T.copy())
    for _ in range(50):
        vw = np.stack([rng.uniform(-0.1, 0.1, 8), rng.uniform(-1.5, 1.5, 8)], -1)
        x = r.get_poses().T.copy()
        r.set_velocities(np.arange(8), vw.T.copy())
        r.step()
        np.testing.assert_allclose(r.poses.T, unicycle_step(x, vw, 0.033), atol=1e-15, rtol=0)


def test_cvxopt_barrier_equals_quadprogs_on_a_missions_states(cfg):
    from lfo.testbed.qp import barrier_filter_cvxopt
    c = config.replace(cfg, **{"mission.episodes_per_mission": 2})
    rec = run_mission(c, 1, Expert(c))
    lib = World(c).library
    solved = 0
    for k in range(0, len(rec.t), 3):
        u = lib.saturated(int(rec.controller[k]), projected_points(rec.pose[k], 0.05), rec.e_act[k])
        a = barrier_filter(u, rec.pose[k], c.barrier, c.arena, c.robot)
        b = barrier_filter_cvxopt(u, rec.pose[k], c.barrier, c.arena, c.robot)
        assert a.status == b.status and a.intervened == b.intervened
        np.testing.assert_allclose(b.u, a.u, atol=1e-5, rtol=0)
        solved += a.intervened
    assert solved > 50  # the QP path, not only the fast path


# --------------------------------------------------------------------- runtime
def test_runtime_is_lfo_source_with_only_the_named_parts_changed():
    src = testbed.runtime_sources()
    lfo_dir = testbed.PACKAGE
    for module, rule in testbed.RUNTIME_MODULES.items():
        text = src[f"{module}.py"].split("\n", 1)[1]
        original = (lfo_dir / f"{module}.py").read_text()
        if rule is None:
            assert text == original
        else:  # every kept line is a line of lfo's file, in order
            lines = iter(original.splitlines())
            body = text.split("\n\n\n# from lfo/testbed/qp.py\n")[0]
            assert all(any(line == o for o in lines) for line in body.splitlines())
    assert "import yaml" not in src["config.py"] and "quadprog" not in src["world/robot.py"].split("# from lfo")[0]
    assert "torch" not in src["learning/imitator.py"].split("\n", 2)[2]
    assert "def barrier_filter_cvxopt" in src["world/robot.py"]
    # the appended solve is testbed_qp's own definition, as it is there
    appended = src["world/robot.py"].split("\n\n\n# from lfo/testbed/qp.py\n")[1]
    assert testbed._definition((lfo_dir / "testbed" / "qp.py").read_text(), "barrier_filter_cvxopt") in appended
    assert "def mlp_logits" in src["learning/serving.py"] and "import pandas" not in src["learning/serving.py"]


def test_exported_runtime_computes_lfos_controls_without_lfo(cfg, tiny_models, tmp_path):
    """In an interpreter where lfo, torch and quadprog cannot be imported, the exported
    runtime's barrier (cvxopt), expert and MLP give what lfo gives: quadprog's solution,
    lfo's F, the torch model's logits."""
    folder = tmp_path / "exp"
    testbed.export(config.replace(cfg, **{"mission.n_missions": 1}), "phi_imm", folder, episodes=1,
                   models=tiny_models[0], progress=False)
    c = config.replace(cfg, **{"mission.episodes_per_mission": 2})
    rec = run_mission(c, 2, Expert(c))
    lib = World(c).library
    ks = np.arange(0, len(rec.t), 7)
    poses, e = rec.pose[ks], rec.e_act[ks]
    p = projected_points(poses, 0.05)
    u = np.stack([lib.saturated(int(rec.controller[k]), p[i], e[i]) for i, k in enumerate(ks)])
    np.savez(tmp_path / "in.npz", poses=poses, e=e, u=u, p=p)
    code = f"""
import json, sys
import numpy as np
sys.path.insert(0, {str(folder)!r})
from lfo_runtime.testbed import runtime as tx
from lfo_runtime.config import from_dict
from lfo_runtime.world.robot import barrier_filter
from lfo_runtime.world.expert import expert_policy
from lfo_runtime.learning.imitator import features
from lfo_runtime.io.policy_file import read_policy
exp = json.load(open({str(folder / 'experiment.json')!r}))
cfg = from_dict(exp["params"])
z = np.load({str(tmp_path / 'in.npz')!r})
res = [barrier_filter(z["u"][i], z["poses"][i], cfg.barrier, cfg.arena, cfg.robot) for i in range(len(z["u"]))]
mlp = tx.NumpyMLP(read_policy({str(folder / 'policy.npz')!r}))
np.savez({str(tmp_path / 'out.npz')!r}, u=np.stack([r.u for r in res]), status=[r.status for r in res],
         expert=[int(expert_policy(z["p"][i], z["e"][i], cfg)) for i in range(len(z["u"]))],
         logits=mlp.logits(features(mlp.layout, z["p"], z["e"])))
bad = [m for m in {BLOCKED!r} if m in sys.modules]
print("loaded blocked:", bad)
"""
    out = _run_blocked(code, tmp_path)
    assert out.returncode == 0, out.stderr
    assert "loaded blocked: []" in out.stdout
    got = np.load(tmp_path / "out.npz")
    ref = [barrier_filter(u[i], poses[i], cfg.barrier, cfg.arena, cfg.robot) for i in range(len(u))]
    np.testing.assert_array_equal(got["status"], [r.status for r in ref])
    np.testing.assert_allclose(got["u"], np.stack([r.u for r in ref]), atol=1e-5, rtol=0)
    np.testing.assert_array_equal(got["expert"], [int(expert_policy(p[i], e[i], cfg)) for i in range(len(u))])
    import torch
    root, trained = tiny_models
    mlp = MLPPolicy(root / "imm" / "policy.npz", layout_from_config(cfg))
    assert (folder / "policy.npz").read_bytes() == (root / "imm" / "policy.npz").read_bytes()  # the very file
    X = features(mlp.layout, p, e)
    np.testing.assert_array_equal(got["logits"], mlp.logits(X))  # the same reader, the same forward pass
    with torch.no_grad():
        want = trained.model(torch.as_tensor((X - trained.mean) / trained.std, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(got["logits"], want, atol=1e-4, rtol=0)
    assert (got["logits"].argmax(-1) == want.argmax(-1)).mean() > 0.99


# ------------------------------------------------------------- in rps, no lfo
@pytest.mark.parametrize("policy", ["expert", "phi_imm"])
def test_export_runs_in_rps_without_lfo_with_no_errors_and_imports_back(policy, short_cfg, tiny_models, tmp_path):
    folder = tmp_path / policy
    dry = testbed.export(short_cfg, policy, folder, episodes=1, models=tiny_models[0], progress=False)
    code = f"""
import runpy, sys
sys.argv = ["main.py", "--no-figure", "--fast", "--out", {str(tmp_path / 'run')!r}]
runpy.run_path("main.py", run_name="__main__")
print("loaded blocked:", [m for m in {BLOCKED!r} if m in sys.modules])
"""
    out = _run_blocked(code, folder)
    assert out.returncode == 0, out.stderr
    assert "No errors in your simulation! Acceptance of your experiment is likely!" in out.stdout
    assert "loaded blocked: []" in out.stdout
    v = testbed.parse_verdict(out.stdout)
    assert v["ok"] and (v["boundary"], v["collision"], v["actuator"]) == (0, 0, 0)
    recording, meta, rcfg = testbed.read_run(tmp_path / "run")
    m = testbed.run_summary(recording, rcfg, meta["spec"])
    assert m["episodes"] == 1 and m["attacks"] >= 1 and m["collisions"] == 0
    # rps ran what lfo's model predicted (same controllers; poses to the QP solvers' agreement)
    assert m["steps"] == dry["steps"]
    if policy == "expert":
        model = testbed.dry_run(*testbed.plan(short_cfg, "expert", 1, 0, None))
        np.testing.assert_array_equal(recording["controller"], model["controller"])
        np.testing.assert_allclose(recording["poses"], model["poses"], atol=1e-4, rtol=0)
    # import: an MCAP that extract accepts, saying where it came from
    from lfo.io.extraction import extract
    from lfo.io.catalog import mission_path
    mcap = mission_path(tmp_path / "episodes", 0)
    testbed.import_run(tmp_path / "run", mcap)
    assert testbed.read_origin(mcap)["origin"] == "robotarium"
    if policy == "expert":
        ecfg = testbed.experiment_config(short_cfg, 1)
        got = extract(ecfg, tmp_path / "episodes", tmp_path / "obs", workers=1)
        assert got["rows_observations"] == m["steps"]
    else:
        from lfo.io.episodes import read_mission
        mf = read_mission(mcap, testbed.experiment_config(short_cfg, 1))
        assert mf.policy == "phi_imm" and mf.record.seed[1] == EVALUATION


def test_check_command_prints_rps_verdict_and_metrics(short_cfg, tmp_path, capsys):
    from lfo.pipeline.cli import main
    params = tmp_path / "params.yaml"
    import yaml
    params.write_text(yaml.safe_dump(json.loads(json.dumps(short_cfg.to_dict()))))
    assert main(["robotarium", "export", "--params", str(params), "--episodes", "1", str(tmp_path / "x")]) == 0
    assert main(["robotarium", "check", str(tmp_path / "x"), "--json",
                 str(tmp_path / "c.json")]) == 0
    text = capsys.readouterr().out
    assert "rps: No errors in your simulation!" in text and "rps verdict OK (boundary 0, collision 0, actuator 0)" in text
    assert json.loads((tmp_path / "c.json").read_text())["metrics"]["collisions"] == 0


class _V2Like(rps_robotarium.Robotarium):
    """The current simulator's interface on the released one: keyword arguments only,
    skip_initialization, debug() instead of call_at_scripts_end()."""

    seen: list = []

    def __init__(self, **kwargs):
        _V2Like.seen.append(dict(kwargs))
        if not kwargs.pop("skip_initialization", False):
            raise AssertionError("main.py should skip the drive-on phase where the simulator offers it")
        super().__init__(**kwargs)

    def call_at_scripts_end(self):
        raise AssertionError("the current simulator has debug()")

    def debug(self):
        _V2Like.seen.append("debug")


def test_the_current_simulators_interface_is_used_where_it_exists(short_cfg):
    ecfg, spec = testbed.plan(short_cfg, "expert", 1, 0, None)
    rec = tx.run_experiment(_V2Like, ecfg, spec._replace(max_steps=150))
    assert set(_V2Like.seen[0]) == {"number_of_robots", "show_figure", "initial_conditions", "sim_in_real_time",
                                    "skip_initialization"}
    assert _V2Like.seen[-1] == "debug"
    # the commands also hold the wheel limits at V2's 0.11 m wheel base
    vw, rb = rec["commands"], ecfg.robot
    for base in (0.105, 0.11):
        wheels = np.maximum(abs(vw[..., 0] + base / 2 * vw[..., 1]), abs(vw[..., 0] - base / 2 * vw[..., 1]))
        assert (wheels / rb.wheel_radius <= rb.wheel_speed_max).all()


# ---------------------------------------------------------------- bad input
def test_export_refuses_what_cannot_run(short_cfg, tmp_path):
    with pytest.raises(testbed.TestbedError, match="--policy = 'phi_nope'"):
        testbed.export(short_cfg, "phi_nope", tmp_path / "a")
    with pytest.raises(testbed.TestbedError, match="testbed.time_limit_s = 600"):
        testbed.export(short_cfg, "expert", tmp_path / "a", episodes=30)
    with pytest.raises(testbed.TestbedError, match="imm/policy.npz: missing"):
        testbed.export(short_cfg, "phi_imm", tmp_path / "a", models=tmp_path / "none")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "notes.txt").write_text("mine")
    with pytest.raises(testbed.TestbedError, match="not an lfo experiment folder"):
        testbed.export(short_cfg, "expert", tmp_path / "b", episodes=1)
    assert not any(p.name.startswith(".a.") for p in tmp_path.iterdir())  # no temp folder left


def test_main_py_runs_with_its_default_figure_flag(short_cfg, tmp_path):
    """`python main.py` as the Robotarium runs it (with rps's figure, here off-screen):
    the released rps cannot draw with matplotlib >= 3.10, and main.py must still run."""
    testbed.export(short_cfg, "expert", tmp_path / "x", episodes=1, progress=False)
    out = subprocess.run([sys.executable, "main.py", "--fast"], cwd=tmp_path / "x", capture_output=True, text=True,
                         env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert "No errors in your simulation! Acceptance of your experiment is likely!" in out.stdout
    assert (tmp_path / "x" / "run.json").is_file()  # saved in the working directory, as on the Robotarium


def test_a_re_export_never_deletes_a_recording(short_cfg, tmp_path):
    out = tmp_path / "x"
    testbed.export(short_cfg, "expert", out, episodes=1, progress=False)
    testbed.export(short_cfg, "expert", out, episodes=1, progress=False)  # an export replaces an export
    (out / "poses.npy").write_bytes(b"a recording")
    with pytest.raises(testbed.TestbedError, match=r"x/poses.npy: not part of an export"):
        testbed.export(short_cfg, "expert", out, episodes=1, progress=False)
    assert (out / "poses.npy").read_bytes() == b"a recording"


def test_export_is_deterministic(short_cfg, tiny_models, tmp_path):
    for name in ("a", "b"):
        testbed.export(short_cfg, "phi_gt", tmp_path / name, episodes=1, models=tiny_models[0], progress=False)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert files and all((tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes() for f in files)


def test_import_names_the_bad_file(short_cfg, tmp_path):
    ecfg, spec = testbed.plan(short_cfg, "expert", 1, 0, None)
    rec = tx.run_experiment(tx.ModelRobotarium, ecfg, spec._replace(max_steps=40))
    meta = {"format": testbed.FORMAT, "spec": spec._replace(max_steps=40)._asdict(), "params": ecfg.to_dict(),
            "steps": 40}
    tx.save_recording(str(tmp_path / "run"), rec, json.loads(json.dumps(meta)))
    testbed.import_run(tmp_path / "run", tmp_path / "ok.mcap")
    np.save(tmp_path / "run" / "poses.npy", rec["poses"][:, :5])
    with pytest.raises(testbed.TestbedError, match=r"poses.npy: shape = \(40, 5, 3\), expected \(40, 8, 3\)"):
        testbed.import_run(tmp_path / "run", tmp_path / "x.mcap")
    (tmp_path / "run" / "poses.npy").unlink()
    with pytest.raises(testbed.TestbedError, match="poses.npy: missing"):
        testbed.read_run(tmp_path / "run")
    np.save(tmp_path / "run" / "poses.npy", rec["poses"])
    np.save(tmp_path / "run" / "controller.npy", rec["controller"].astype(np.int64))
    with pytest.raises(testbed.TestbedError, match="controller.npy: dtype = int64, expected int8"):
        testbed.read_run(tmp_path / "run")
    np.save(tmp_path / "run" / "controller.npy", rec["controller"])
    for name, bad, message in (("intruder_modes", lambda a: np.full_like(a, 9), "intruder_modes.npy: intruder mode = 9"),
                               ("expert_choice", lambda a: np.full_like(a, -7), "expert_choice.npy: expert_choice = -7"),
                               ("episode", lambda a: np.full_like(a, -3), "episode.npy: episode = -3")):
        good = rec[name]
        np.save(tmp_path / "run" / f"{name}.npy", bad(good).astype(good.dtype))
        with pytest.raises(testbed.TestbedError, match=message):
            testbed.import_run(tmp_path / "run", tmp_path / "x.mcap")
        np.save(tmp_path / "run" / f"{name}.npy", good)
    if len(rec["attacks"]):
        a = rec["attacks"].copy()
        a[0, 1] = -1
        np.save(tmp_path / "run" / "attacks.npy", a)
        with pytest.raises(testbed.TestbedError, match="attacks.npy: attack intruder = -1"):
            testbed.read_run(tmp_path / "run")
        np.save(tmp_path / "run" / "attacks.npy", rec["attacks"])
    for target in ("x.npy", "run/m.mcap"):
        with pytest.raises(testbed.TestbedError, match="must be an .mcap file|inside the recording folder"):
            testbed.import_run(tmp_path / "run", tmp_path / target)
    assert not (tmp_path / "run" / "m.mcap").exists()
    (tmp_path / "run" / "run.json").write_text("{}")
    with pytest.raises(testbed.TestbedError, match="run.json: missing field 'format'"):
        testbed.read_run(tmp_path / "run")
    assert not (tmp_path / "x.mcap").exists()


def test_hostile_recording_arrays_run_nothing_and_allocate_nothing_claimed(short_cfg, tmp_path):
    """An object array (a pickle whose loading creates a marker file) is refused and never
    unpickled; a header claiming terabytes is refused before anything that size exists."""
    from .hostile import assert_payload_is_live, npy_claiming, object_npy, peak_bytes
    ecfg, spec = testbed.plan(short_cfg, "expert", 1, 0, None)
    rec = tx.run_experiment(tx.ModelRobotarium, ecfg, spec._replace(max_steps=20))
    meta = {"format": testbed.FORMAT, "spec": spec._replace(max_steps=20)._asdict(), "params": ecfg.to_dict(),
            "steps": 20}
    run = tmp_path / "run"
    tx.save_recording(str(run), rec, json.loads(json.dumps(meta)))
    marker = tmp_path / "payload_ran"
    for name, data, message in (
            ("poses", object_npy(marker), r"poses.npy: dtype object: Python objects, a pickle: refused, never unpickled"),
            ("z", npy_claiming((2 ** 40, 5, 2)), r"z.npy: header claims shape \(1099511627776, 5, 2\) of float64 "
                                                 r"\(88\.0 TB\), but 16 bytes follow it")):
        good = (run / f"{name}.npy").read_bytes()
        (run / f"{name}.npy").write_bytes(data)
        peak, err = peak_bytes(lambda: testbed.import_run(run, tmp_path / "x.mcap"))
        assert isinstance(err, testbed.TestbedError) and re.search(message, str(err)), err
        assert str(err).startswith(str(run / f"{name}.npy")) and "\n" not in str(err), err
        assert peak < 4 << 20 and not marker.exists() and not (tmp_path / "x.mcap").exists(), (name, peak)
        (run / f"{name}.npy").write_bytes(good)
    testbed.import_run(run, tmp_path / "ok.mcap")  # the recording itself was fine
    assert_payload_is_live(tmp_path / "live")


def test_an_export_that_does_not_end_in_the_time_limit_is_refused_by_its_dry_run(short_cfg, tmp_path):
    c = config.replace(short_cfg, **{"testbed.time_limit_s": 60.0})
    assert testbed.plan(c, "expert", None, 0, None)[1].episodes == 1  # the default: half of 60 s x 0.035/s
    assert testbed.plan(short_cfg, "expert", None, 0, None)[1].episodes == 10
    # 2 episodes: expected 57 s, within 60; mission 0's take 70 s in lfo's model
    with pytest.raises(testbed.TestbedError, match=r"mission 0 does not end within testbed.time_limit_s = 60 s"):
        testbed.export(c, "expert", tmp_path / "a", episodes=2, progress=False)
    assert not (tmp_path / "a").exists()
