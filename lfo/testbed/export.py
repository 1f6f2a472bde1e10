"""lfo on the real Robotarium: export an experiment folder its simulator accepts, check
it in the installed rps, import its recording as an episode MCAP.

* :func:`export` writes ``OUT/``: ``main.py`` (rps's API only), ``experiment.json``
  (the params, the mission, where the policy came from), ``policy.npz`` (a learned
  policy's file, copied as it is: docs/data.md) and ``lfo_runtime/``, the parts of
  lfo it runs, generated from lfo's own source files at export time (:data:`RUNTIME`):
  modules copied as they are, or with named top-level definitions left out (config
  without its YAML reader, imitator without torch) or swapped (robotarium's quadprog
  solve replaced by :func:`lfo.testbed.qp.barrier_filter_cvxopt`).  It imports numpy, (cvxopt) and rps
  only.  Before writing, the experiment is dry-run on lfo's own robot model
  (:class:`lfo.testbed.runtime.ModelRobotarium`): an ``--episodes`` that does not
  end within ``testbed.time_limit_s`` is refused.
* :func:`check` runs ``python OUT/main.py --no-figure --fast`` and parses rps's verdict.
* :func:`read_run` / :func:`import_run`: the recording (``RUN/*.npy``, ``run.json``)
  back to a :class:`lfo.world.mission.MissionRecord` and an MCAP ``extract`` accepts.
"""
from __future__ import annotations

import ast
import hashlib
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from . import runtime as tx
from ..config import Config, from_dict, replace
from ..errors import LfoError
from ..io import catalog, files
from ..io.recording import EXPERIMENT, POLICY, RUN_META, ArrayFileError, read_array, read_run_meta
from ..world.mission import DEMONSTRATION, EVALUATION, MissionRecord, aggregate, summarize

FORMAT = "lfo-robotarium-1"
RUNTIME = "lfo_runtime"
PACKAGE = Path(__file__).resolve().parents[1]
#: policies an export can run: the expert F and the learned ones (their variant under --models)
EXPORTED = ("expert", "learned")


def exportable() -> tuple[str, ...]:
    """The names of the policies an export can run (the registry's F and learned ones)."""
    from ..world.policies import of_kind
    return tuple(e.name for e in of_kind(*EXPORTED))


def _variant(policy: str) -> str:
    from ..world.policies import entry
    return entry(policy).variant


#: the runtime's modules, by path in the package (the exported tree mirrors it, so their relative
#: imports hold): top-level names left out (None: copied as it is), or ("keep", names)
RUNTIME_MODULES: dict[str, Any] = {
    "__init__": None, "errors": None, "world/__init__": None, "world/expert": None, "world/policies": None,
    **{f"world/controllers/{p.stem}": None for p in sorted((PACKAGE / "world" / "controllers").glob("*.py"))},
    "world/intruders": None, "world/mission": None, "testbed/__init__": None, "testbed/runtime": None,
    "learning/__init__": None, "io/__init__": None, "io/atomic": None, "io/files": None, "io/policy_file": None,
    "io/recording": None,
    "config": {"yaml", "_Loader", "_refuse_duplicates", "read_yaml", "load"},
    "world/robot": {"quadprog", "barrier_filter", "_solve_barrier_qp"},
    "learning/imitator": ("keep", {"FeatureLayout", "layout_from_config", "feature_names", "features"}),
    "learning/serving": ("keep", {"mlp_logits"}),
}
#: modules the runtime may import (the Robotarium's libraries, and the standard library)
ALLOWED_IMPORTS = ("numpy", "scipy", "matplotlib", "cvxopt", "rps")
#: everything an export writes into OUT/ (a re-export replaces a folder holding only these)
EXPORT_FILES = ("main.py", EXPERIMENT, POLICY, RUNTIME)
_TORCH = {"torch", "nn", "pandas", "mlflow", "PythonModel"}  # left out of kept imports


class TestbedError(LfoError):
    """An export, a check or an import cannot be done; the message names the file, field and value."""


# ----------------------------------------------------------------- runtime source
def _names(node: ast.stmt) -> set[str]:
    if isinstance(node, ast.Import):
        return {a.name.split(".")[0] for a in node.names} | {a.asname for a in node.names if a.asname}
    if isinstance(node, ast.ImportFrom):
        return {(node.module or "").split(".")[0]} | {a.asname or a.name for a in node.names}
    if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
        return {node.name}
    if isinstance(node, (ast.Assign, ast.AnnAssign)):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target]
        return {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
    if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
        return {n.id for n in ast.walk(node.value.func) if isinstance(n, ast.Name)}
    return set()


def _is_docstring(node: ast.stmt) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def strip_source(source: str, drop: set[str] | None = None, keep: set[str] | None = None) -> str:
    """``source`` with the top-level statements naming anything in ``drop`` removed
    (or, with ``keep``, only the docstring, the imports not in ``drop`` and the
    statements naming something in ``keep``); every kept line is as it was."""
    drop = drop or set()
    lines = source.splitlines(keepends=True)
    gone: set[int] = set()
    for node in ast.parse(source).body:
        names = _names(node)
        if keep is not None:
            kept = _is_docstring(node) or (isinstance(node, (ast.Import, ast.ImportFrom)) and not names & drop) \
                or bool(names & keep)
        else:
            kept = not names & drop
        if not kept:
            first = min([node.lineno] + [dec.lineno for dec in getattr(node, "decorator_list", [])])
            gone |= set(range(first - 1, node.end_lineno))
    return "".join(line for i, line in enumerate(lines) if i not in gone)


def _definition(source: str, name: str) -> str:
    for node in ast.parse(source).body:
        if _names(node) == {name} and isinstance(node, ast.FunctionDef):
            return "\n".join(source.splitlines()[node.lineno - 1:node.end_lineno]) + "\n"
    raise KeyError(name)


#: the runtime's batched barrier (lfo.world.robot.barrier_filter_batch) solves an unsafe team's QP by cvxopt too
_RUNTIME_QP = '''

def _solve_barrier_qp(u_nom, pose, barrier, arena, robot, tol, qp=None):
    """One unsafe team's barrier QP, by cvxopt (the Robotarium has no quadprog)."""
    return barrier_filter_cvxopt(u_nom, pose, barrier, arena, robot)
'''


def runtime_sources() -> dict[str, str]:
    """File name -> text of ``lfo_runtime/``, generated from lfo's source files now."""
    out = {}
    for module, rule in RUNTIME_MODULES.items():
        src = files.read_text(PACKAGE / f"{module}.py")
        if isinstance(rule, tuple):
            body = strip_source(src, drop=_TORCH, keep=rule[1])
        elif rule is None:
            body = src
        else:
            body = strip_source(src, drop=rule)
        if module == "world/robot":  # the same QP, solved by cvxopt (no quadprog on the Robotarium)
            qp = _definition(files.read_text(PACKAGE / "testbed" / "qp.py"), "barrier_filter_cvxopt")
            body = body.rstrip("\n") + "\n\n\n# from lfo/testbed/qp.py\n" + qp + \
                "\n\nbarrier_filter = barrier_filter_cvxopt\n" + _RUNTIME_QP
        how = "copied" if rule is None else "with top-level definitions left out or swapped"
        out[f"{module}.py"] = f"# generated by lfo {__version__} from lfo/{module}.py ({how}); do not edit\n" + body
    return out


MAIN_PY = '''"""lfo experiment for the Robotarium: {title}.

Generated by lfo {version} (`lfo robotarium export`); the lfo code it runs is in
lfo_runtime/, generated from lfo's source at export time.  Only numpy, cvxopt and rps.

    python main.py [--no-figure] [--fast] [--out DIR]

Saves the recording (poses.npy, commands.npy, controller.npy, ..., run.json) into DIR
(default: the working directory) and ends with the simulator's own check.
"""
import os
import sys

import rps.robotarium as robotarium

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from lfo_runtime.testbed import runtime  # noqa: E402

runtime.main(robotarium.Robotarium, HERE, sys.argv[1:])
'''


# ------------------------------------------------------------------------ export
def _policy(policy: str, models: str | Path, cfg: Config):
    """A learned policy's file under ``models``: its bytes, what they hold
    (:func:`lfo.io.policy_file.read_policy`, refused unless saved for these params'
    feature layout) and where it came from (experiment.json's ``policy``)."""
    from ..io.policy_file import read_policy, read_policy_bytes
    from ..learning.imitator import layout_from_config
    layout = layout_from_config(cfg)
    path = catalog.policy_path(_variant(policy), models)
    if not path.is_file():
        raise TestbedError(f"{path}: missing (the trained {policy}; run the pipeline, or give --models)")
    data = read_policy_bytes(path)
    saved = read_policy(path, data, layout.controllers, layout.as_dict())
    origin = {"file": POLICY, "source": f"{_variant(policy)}/{catalog.POLICY_FILE}",
              "sha256": hashlib.sha256(data).hexdigest()}
    return data, saved, origin


def experiment_config(cfg: Config, episodes: int) -> Config:
    """The params of an exported mission: params.yaml with ``mission.episodes_per_mission``
    set to the exported number of episodes (what its MCAP records)."""
    return replace(cfg, **{"mission.episodes_per_mission": episodes})


def default_episodes(cfg: Config) -> int:
    """Half the episodes the time limit holds on average: floor(time_limit * attack_rate / 2)
    (10 at default params; a mission's length varies, about 2x between missions)."""
    return max(1, int(cfg.testbed.time_limit_s * cfg.intruders.attack_rate / 2))


def plan(cfg: Config, policy: str, episodes: int | None, mission: int, purpose: int | None
         ) -> tuple[Config, tx.Spec]:
    if policy not in exportable():
        raise TestbedError(f"--policy = {policy!r}: unknown policy (one of {', '.join(exportable())})")
    from ..world.controllers import BUILTIN
    added = [e for e in cfg.controllers.library if e not in BUILTIN]
    if added:  # lfo_runtime/ carries lfo's own modules only (docs/robotarium.md)
        raise TestbedError(f"controllers.library entry {added[0]!r}: not a built-in controller; an export runs "
                           f"lfo's own controllers only ({', '.join(BUILTIN)})")
    purpose = (DEMONSTRATION if policy == "expert" else EVALUATION) if purpose is None else purpose
    if purpose not in (DEMONSTRATION, EVALUATION):
        raise TestbedError(f"purpose = {purpose!r}: must be {DEMONSTRATION} (demonstration) or {EVALUATION} "
                           f"(evaluation)")
    if episodes is None:  # half of what fits on average: the pipeline's 20 fit 600 s in 17 of 50 missions
        episodes = default_episodes(cfg)
    if episodes < 1:
        raise TestbedError(f"--episodes = {episodes}: must be at least 1")
    if mission < 0:
        raise TestbedError(f"--mission = {mission}: must not be negative")
    tb = cfg.testbed
    if tb.base_length < cfg.robot.base_length:
        raise TestbedError(f"testbed.base_length = {tb.base_length}: below robot.base_length = "
                           f"{cfg.robot.base_length}, the exported wheel rows would not hold on the released rps")
    max_steps = int(math.floor(tb.time_limit_s / cfg.robot.dt + 1e-9))
    expected = episodes / cfg.intruders.attack_rate
    if expected > tb.time_limit_s:
        raise TestbedError(f"--episodes = {episodes}: expected {expected:.0f} s (episodes / intruders.attack_rate), "
                           f"more than testbed.time_limit_s = {tb.time_limit_s:g} s")
    return experiment_config(cfg, episodes), tx.Spec(policy, purpose, mission, episodes, max_steps)


def export(cfg: Config, policy: str, out_dir: str | Path, episodes: int | None = None, mission: int = 0,
           purpose: int | None = None, models: str | Path = catalog.MODELS, progress: bool = True) -> dict[str, Any]:
    """Write the experiment folder ``out_dir`` (atomically: built beside it, then renamed
    over it; an existing folder is replaced only if it is an lfo export).  Returns the
    dry run's summary."""
    ecfg, spec = plan(cfg, policy, episodes, mission, purpose)
    out_dir = Path(out_dir)
    if out_dir.exists():
        if not out_dir.is_dir() or (any(out_dir.iterdir()) and not (out_dir / EXPERIMENT).is_file()):
            raise TestbedError(f"{out_dir}: exists and is not an lfo experiment folder; give another OUT/")
        extra = sorted(p.name for p in out_dir.iterdir() if p.name not in EXPORT_FILES)
        if extra:  # e.g. a recording main.py or check saved there: never deleted by a re-export
            raise TestbedError(f"{out_dir / extra[0]}: not part of an export (a recording?); an export replaces "
                               f"only folders holding {', '.join(EXPORT_FILES)}: move it or give another OUT/")
    data, saved, origin = _policy(policy, models, cfg) if policy != "expert" else (None, None, None)
    mlp = tx.NumpyMLP(saved) if saved is not None else None
    dry = dry_run(ecfg, spec, mlp, progress)
    if len(dry["controller"]) >= spec.max_steps:
        raise TestbedError(f"--episodes = {spec.episodes}: mission {spec.mission} does not end within "
                           f"testbed.time_limit_s = {ecfg.testbed.time_limit_s:g} s ({spec.max_steps} steps) in "
                           f"lfo's robot model; export fewer episodes")
    summary = run_summary(dry, ecfg, spec)
    exp = {"format": FORMAT, "lfo_version": __version__, "spec": spec._asdict(), "params": ecfg.to_dict(),
           "policy": origin, "dry_run": summary}
    title = f"{policy}, {('demonstration', 'evaluation')[spec.purpose]} mission {spec.mission}, " \
            f"{spec.episodes} episodes"
    tree: dict[str, str | bytes] = {f"{RUNTIME}/{name}": text for name, text in runtime_sources().items()}
    tree["main.py"] = MAIN_PY.format(title=title, version=__version__)
    tree[EXPERIMENT] = json.dumps(exp, indent=1, sort_keys=True) + "\n"
    if data is not None:
        tree[POLICY] = data  # the very file training wrote
    from ..io.atomic import write_folder
    write_folder(out_dir, tree)
    return summary


def dry_run(ecfg: Config, spec: tx.Spec, mlp=None, progress: bool = False) -> dict[str, np.ndarray]:
    """The experiment on lfo's robot model (quadprog barrier), capped at the time limit."""
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=spec.max_steps, desc="dry run (lfo model)", unit="step", leave=False)
    try:
        return tx.run_experiment(tx.ModelRobotarium, ecfg, spec, mlp,
                                 on_step=(lambda k: bar.update(1)) if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()


# ---------------------------------------------------------------- the recording
def read_run(run_dir: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any], Config]:
    """A recording folder: its arrays, ``run.json`` and the params it ran under.
    Missing files, other dtypes or shapes raise :class:`TestbedError` naming them."""
    run_dir = Path(run_dir)
    meta_path = run_dir / RUN_META
    if not run_dir.is_dir():
        raise TestbedError(f"{run_dir}: not a folder (a recording: the .npy files and {RUN_META})")
    try:
        meta = read_run_meta(str(run_dir))
    except OSError as exc:
        raise TestbedError(f"{meta_path}: cannot read ({exc.strerror})") from exc
    except ValueError as exc:
        raise TestbedError(f"{meta_path}: not JSON ({exc})") from exc
    for key in ("format", "spec", "params", "steps"):
        if key not in meta:
            raise TestbedError(f"{meta_path}: missing field {key!r}")
    if meta["format"] != FORMAT:
        raise TestbedError(f"{meta_path}: format = {meta['format']!r}, expected {FORMAT!r}")
    cfg = from_dict(meta["params"], str(meta_path))
    try:
        spec = tx.Spec(**meta["spec"])
    except TypeError as exc:
        raise TestbedError(f"{meta_path}: spec = {meta['spec']!r}: {exc}") from exc
    n, m = cfg.team.n_robots, cfg.intruders.n_intruders
    T = meta["steps"]
    out = {}
    for name, (dtype, shape) in {**tx.RECORDING, tx.ATTACKS: ("int64", None)}.items():
        path = run_dir / f"{name}.npy"
        try:
            arr = read_array(str(path))
        except ArrayFileError as exc:
            raise TestbedError(f"{path}: {exc}") from exc
        except OSError as exc:
            raise TestbedError(f"{path}: missing or unreadable ({exc})") from exc
        except ValueError as exc:
            raise TestbedError(f"{path}: not a numpy array file ({exc})") from exc
        want = (None, 5) if shape is None else (T,) + tuple({"a": n + m, "n": n, "m": m}.get(s, s) for s in shape)
        if arr.ndim != len(want) or any(w is not None and a != w for a, w in zip(arr.shape, want)):
            shown = tuple("A" if w is None else w for w in want)
            raise TestbedError(f"{path}: shape = {arr.shape}, expected {shown} (steps = {T}, {n} defenders, "
                               f"{m} intruders)")
        if arr.dtype != np.dtype(dtype):
            raise TestbedError(f"{path}: dtype = {arr.dtype}, expected {dtype}")
        if arr.dtype.kind == "f" and not np.isfinite(arr[~np.isnan(arr)] if name == "z" else arr).all():
            raise TestbedError(f"{path}: non-finite values")
        out[name] = arr
    def in_range(name: str, arr: np.ndarray, lo: int, hi: int, what: str) -> None:
        if arr.size and (arr.min() < lo or arr.max() > hi):
            bad = int(arr.min()) if arr.min() < lo else int(arr.max())
            raise TestbedError(f"{run_dir / name}: {what} = {bad}: not in {lo}..{hi}")

    from ..world.controllers import names
    for name in ("controller", "expert_choice"):
        in_range(f"{name}.npy", out[name], 0, len(names(cfg)) - 1, name)
    in_range("intruder_modes.npy", out["intruder_modes"], 0, 2, "intruder mode")
    in_range("episode.npy", out["episode"], 0, 10 ** 9, "episode")
    if len(out["episode"]) > 1 and (np.diff(out["episode"]) < 0).any():
        raise TestbedError(f"{run_dir / 'episode.npy'}: episode numbers decrease (a recording's are non-decreasing)")
    a = out[tx.ATTACKS]
    if len(a):
        for col, (lo, hi, what) in enumerate(((0, max(T - 1, 0), "attack start step"), (0, m - 1, "attack intruder"),
                                             (-1, T, "attack end step"), (0, 2, "attack outcome"),
                                             (0, 10 ** 9, "attack episode"))):
            in_range(tx.ATTACKS + ".npy", a[:, col], lo, hi, what)
    return out, {**meta, "spec": spec}, cfg


def to_record(recording: dict[str, np.ndarray], cfg: Config, spec: tx.Spec) -> MissionRecord:
    """The recording as lfo's mission record (the defenders' poses; the intruders' e(k))."""
    n, T = cfg.team.n_robots, len(recording["controller"])
    a = recording[tx.ATTACKS]
    return MissionRecord(
        mission=spec.mission, seed=(cfg.seed, spec.purpose, spec.mission), t=np.arange(T) * cfg.robot.dt,
        episode=recording["episode"].astype(np.int32), pose=recording["poses"][:, :n].copy(),
        controller=recording["controller"], expert_choice=recording["expert_choice"],
        intruder_pos=recording["intruder_positions"], intruder_mode=recording["intruder_modes"],
        z=recording["z"], e_hat=recording["e_hat"], e_act=recording["e_act"],
        barrier_intervened=recording["barrier"][:, 0].copy(), qp_infeasible=recording["barrier"][:, 1].copy(),
        attack_start=a[:, 0].copy(), attack_intruder=a[:, 1].copy(), attack_end=a[:, 2].copy(),
        attack_outcome=a[:, 3].astype(np.int8), attack_episode=a[:, 4].copy())


def run_summary(recording: dict[str, np.ndarray], cfg: Config, spec: tx.Spec) -> dict[str, Any]:
    """Mission metrics of a recording (lfo's :func:`lfo.world.mission.aggregate`) and the
    testbed's own: all eight robots' smallest centre distance, the intruder robots' lag."""
    rec = to_record(recording, cfg, spec)
    out = aggregate([summarize(rec, cfg)])
    xy = recording["poses"][..., :2]
    ii, jj = np.triu_indices(xy.shape[1], 1)
    sep = np.linalg.norm(xy[:, ii] - xy[:, jj], axis=-1)
    n = cfg.team.n_robots
    from ..world.robot import projected_points
    lag = np.linalg.norm(projected_points(recording["poses"][:, n:], cfg.robot.projection_distance)
                         - recording["intruder_positions"], axis=-1)
    vw = recording["commands"]
    r, half = cfg.robot.wheel_radius, cfg.testbed.base_length / 2
    wheels = np.maximum(np.abs(vw[..., 0] + half * vw[..., 1]), np.abs(vw[..., 0] - half * vw[..., 1])) / r
    out.update({"seconds": len(rec.t) * cfg.robot.dt, "min_separation_all_robots": float(sep.min()) if sep.size else None,
                "intruder_robot_lag_max": float(lag.max()) if lag.size else None,
                "intruder_robot_lag_mean": float(lag.mean()) if lag.size else None,
                "max_wheel_speed": float(wheels.max()) if wheels.size else None,
                "barrier_interventions": int(recording["barrier"][:, 0].sum())})
    return out


def import_run(run_dir: str | Path, out: str | Path, scene_every: int | None = None) -> dict[str, Any]:
    """The recording ``run_dir`` as the episode MCAP ``out`` (atomically), recorded under
    the params it ran under, with an origin metadata record (``lfo_origin``)."""
    from ..io.episodes import write_mission
    out = Path(out)
    if out.suffix != ".mcap" or str(out).endswith(("/", os.sep)):
        raise TestbedError(f"{out}: the output must be an .mcap file (e.g. data/testbed/mission_0000.mcap)")
    if out.resolve().parent == Path(run_dir).resolve():
        raise TestbedError(f"{out}: inside the recording folder {run_dir}; write the MCAP elsewhere")
    recording, meta, cfg = read_run(run_dir)
    spec = meta["spec"]
    rec = to_record(recording, cfg, spec)
    origin = {"origin": str(meta.get("origin", "robotarium")), "simulator": str(meta.get("simulator", "")),
              "run": str(Path(run_dir).resolve()), "exported_by": f"lfo {meta.get('lfo_version', '?')}",
              "testbed_base_length": str(cfg.testbed.base_length), "intruders": "robots tracking e(k)",
              "process_noise": "none injected", "steps": str(len(rec.t))}
    write_mission(out, rec, cfg, spec.policy, cfg.recording.scene_every if scene_every is None else scene_every,
                  origin=origin)
    return {**origin, "steps": len(rec.t), "policy": spec.policy, "mission": spec.mission}


def read_origin(path: str | Path) -> dict[str, str]:
    """The ``lfo_origin`` metadata record of an episode MCAP ({} for lfo's own runs)."""
    from ..io.episodes import read_origin
    return read_origin(path)


# ------------------------------------------------------------------------- check
_RPS_ERRORS = {"boundary": r"(\d+) iteration\(s\) robots were outside the boundaries",
               "collision": r"(\d+) iteration\(s\) where robots collided",
               "actuator": r"(\d+) iteration\(s\) where the actuator limits were exceeded"}
_V2_ERRORS = {"collision": r"(\d+) time steps where robots were too close",
              "boundary": r"(\d+) time steps where robots were outs",
              "actuator": r"WARNING: (\d+) out of"}
NO_ERRORS = ("No errors in your simulation! Acceptance of your experiment is likely!",
             "No errors or warnings in your simulation!")


def parse_verdict(text: str) -> dict[str, Any]:
    """rps's end-of-script output -> {ok, boundary, collision, actuator, lines}."""
    counts = {k: 0 for k in _RPS_ERRORS}
    for table in (_RPS_ERRORS, _V2_ERRORS):
        for key, pattern in table.items():
            m = re.search(pattern, text)
            if m:
                counts[key] = int(m.group(1))
    start = max(text.rfind("##### DEBUG OUTPUT #####"), text.rfind("Your simulation took"))
    lines = [line.strip() for line in text[start:].splitlines() if line.strip()] if start >= 0 else []
    ok = any(s in text for s in NO_ERRORS) and not any(counts.values())
    return {"ok": ok, **counts, "lines": lines}


def check(folder: str | Path, run_dir: str | Path | None = None, python: str = sys.executable,
          env: dict[str, str] | None = None, timeout: float | None = None) -> dict[str, Any]:
    """Run ``folder/main.py`` in ``python`` (the installed rps) without a window, not in
    real time; returns rps's verdict, the recording's mission metrics and the output."""
    folder = Path(folder)
    for name in ("main.py", "experiment.json"):
        if not (folder / name).is_file():
            raise TestbedError(f"{folder / name}: missing (not an lfo experiment folder: lfo robotarium export)")
    run_dir = Path(run_dir) if run_dir is not None else folder / "run"
    made = not run_dir.exists()
    files.make_folder(run_dir)
    env = {**os.environ, "MPLBACKEND": "Agg", **(env or {})}
    try:
        proc = subprocess.run([python, str((folder / "main.py").resolve()), "--no-figure", "--fast", "--out",
                               str(run_dir.resolve())], cwd=folder, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        proc = None
        failure = f"{folder / 'main.py'}: still running after {exc.timeout:g} s; stopped"
    else:
        failure = None if proc.returncode == 0 else (
            f"{folder / 'main.py'}: exited with status {proc.returncode}: "
            + " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:]))
    if failure is not None:
        if made and not any(run_dir.iterdir()):
            files.remove_empty_folder(run_dir)  # nothing recorded: leave no empty folder behind
        raise TestbedError(failure)
    verdict = parse_verdict(proc.stdout)
    recording, meta, cfg = read_run(run_dir)
    return {"verdict": verdict, "metrics": run_summary(recording, cfg, meta["spec"]), "run": str(run_dir),
            "stdout": proc.stdout, "spec": meta["spec"]._asdict()}


# ----------------------------------------------------------------------- compare
def compare(cfg: Config, missions: int, episodes: int, models: str | Path, work: str | Path,
            progress: bool = True) -> dict[str, Any]:
    """Item 4 of docs/robotarium.md: K expert demonstration missions run in
    rps (exported, checked, imported) and the same K in lfo; both extracted and labelled
    by the same IMM (inference accuracy, pooled and balanced); Phi_IMM on K evaluation
    missions in rps and in lfo (thwart rate).  Params: ``cfg`` with
    ``mission.n_missions = missions`` and ``mission.episodes_per_mission = episodes``."""
    from tqdm import tqdm

    from ..world.expert import Expert
    from ..io.extraction import extract
    from ..learning.imitator import MLPPolicy, layout_from_config
    from ..io.catalog import mission_path, policy_path
    from ..io.episodes import write_mission
    from ..io.tables import ObservationReader, read_truth_column
    from ..inference.labelling import label_missions
    from ..evaluation.metrics import accuracy_report, thwart_rate
    from ..world.controllers import names
    from ..world.mission import run_mission
    if missions < 1 or episodes < 1:
        raise TestbedError(f"--missions = {missions}, --episodes = {episodes}: both must be at least 1")
    work = Path(work)
    kcfg = replace(cfg, **{"mission.n_missions": missions, "mission.episodes_per_mission": episodes})
    out: dict[str, Any] = {"missions": missions, "episodes_per_mission": episodes, "seed": cfg.seed,
                           "verdicts": {}, "rps_metrics": {}, "inference": {}, "phi_imm": {}}
    bar = tqdm(total=4 * missions, desc="compare", unit="mission", disable=not progress)
    expert = {"rps": {"thwarted": [], "breached": [], "censored": []},
              "lfo": {"thwarted": [], "breached": [], "censored": []}}
    for m in range(missions):
        name = f"expert_{m:04d}"
        export(kcfg, "expert", work / "exports" / name, episodes, m, DEMONSTRATION, progress=False)
        res = check(work / "exports" / name, work / "runs" / name)
        out["verdicts"][name] = {k: res["verdict"][k] for k in ("ok", "boundary", "collision", "actuator")}
        out["rps_metrics"][name] = res["metrics"]
        import_run(res["run"], mission_path(work / "rps" / "episodes", m))
        bar.update()
        rec = run_mission(kcfg, m, Expert(kcfg), DEMONSTRATION)
        s = summarize(rec, kcfg)
        for k in expert["rps"]:
            expert["rps"][k].append(res["metrics"][k])
            expert["lfo"][k].append(getattr(s, k))
        write_mission(mission_path(work / "lfo" / "episodes", m), rec, kcfg, "expert", kcfg.recording.scene_every)
        bar.update()
    for side in ("rps", "lfo"):
        obs_dir = work / side / "observations"
        extract(kcfg, work / side / "episodes", obs_dir, workers=1)
        obs = ObservationReader(obs_dir / "observations.parquet", kcfg.team.n_robots, kcfg.intruders.n_intruders)
        truth = read_truth_column(obs_dir / "truth.parquet", "controller", obs.lengths)
        true, pred = [], {"online": [], "smoothed": []}
        for lab, _ in label_missions(kcfg, obs, workers=1):
            true.append(truth[lab.mission])
            for method in pred:
                pred[method].append(lab.labels[method])
        t = np.concatenate(true).astype(np.int64)
        out["inference"][side] = {"steps": int(len(t)), **{
            method: {k: v for k, v in accuracy_report(t, np.concatenate(p).astype(np.int64), names(kcfg)).items()
                     if k in ("accuracy", "balanced_accuracy", "per_controller")} for method, p in pred.items()}}
    policy_file = policy_path("imm", models)
    counts = {"rps": {"thwarted": [], "breached": [], "censored": []},
              "lfo": {"thwarted": [], "breached": [], "censored": []}}
    for m in range(missions):
        name = f"phi_imm_{m:04d}"
        export(kcfg, "phi_imm", work / "exports" / name, episodes, m, EVALUATION, models, progress=False)
        res = check(work / "exports" / name, work / "runs" / name)
        out["verdicts"][name] = {k: res["verdict"][k] for k in ("ok", "boundary", "collision", "actuator")}
        out["rps_metrics"][name] = res["metrics"]
        for k in counts["rps"]:
            counts["rps"][k].append(res["metrics"][k])
        bar.update()
        rec = run_mission(kcfg, m, MLPPolicy(policy_file, layout_from_config(kcfg), name="phi_imm"), EVALUATION)
        s = summarize(rec, kcfg)
        for k in counts["lfo"]:
            counts["lfo"][k].append(getattr(s, k))
        bar.update()
    bar.close()
    out["expert_demonstrations"] = {side: {"thwart_rate": thwart_rate(np.array(c["thwarted"]),
                                                                       np.add(c["thwarted"], c["breached"])),
                                           **{k: int(sum(v)) for k, v in c.items()}, "per_mission": c}
                                    for side, c in expert.items()}
    for side, c in counts.items():
        out["phi_imm"][side] = {"thwart_rate": thwart_rate(np.array(c["thwarted"]),
                                                           np.add(c["thwarted"], c["breached"])),
                                **{k: int(sum(v)) for k, v in c.items()}, "per_mission": c}
    return out
