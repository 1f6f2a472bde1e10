"""The mission engine now vs the engine of a reference commit and vs the Robotarium's own
simulator, side by side in one run, one core each (BLAS threads pinned to 1):

* this tree: the missions stepped as one batch (``run_missions``), mission-steps per
  second of whole expert missions (observation, F, controllers, barrier QP, unicycles,
  intruders, recording);
* the reference commit: the same missions, its engine (one mission at a time before
  issue 25), and whether the two gave the same records (a digest of every array);
* rps: the released Robotarium simulator's robot step alone -- its unicycle barrier
  with boundary + ``set_velocities`` + ``Robotarium.step`` -- on the nominal commands
  of this tree's records (untimed), per step.

The reference is read from git (``git archive <commit> lfo``), never copied into the
repository; the default is the last commit before issue 25's work.

    python benchmarks/bench_engine.py [--reference 983cde5] [--missions 25] [--episodes 2] [--repeats 3]

A reference from before issue 24's layout (e.g. fd3e1e0) runs its own flat ``lfo.mission`` module.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference import reference_tree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = "983cde5"  # the last commit before issue 25: the per-mission engine it is measured against

#: what each side runs: its own lfo (PYTHONPATH), the same params and missions
MEASURE = r"""
import hashlib, json, sys, time
import numpy as np
import os
import lfo
from lfo import config
if os.path.isdir(os.path.join(lfo.__path__[0], "world")):  # the layout since issue 24
    from lfo.world.expert import Expert
    from lfo.world import mission as engine
else:  # a reference from before it (never mixed with this tree's modules)
    from lfo.expert import Expert
    from lfo import mission as engine
params, missions, episodes, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
cfg = config.replace(config.load(params), **{"mission.episodes_per_mission": episodes})
world = engine.World(cfg)
batched = hasattr(engine, "run_missions")


def run_all():
    if batched:
        return engine.run_missions(cfg, list(range(missions)), Expert(cfg), world=world)
    return [engine.run_mission(cfg, m, Expert(cfg), world=world) for m in range(missions)]


engine.run_mission(cfg, 99, Expert(cfg), world=world)  # warm-up: imports, caches
best = float("inf")
for _ in range(repeats):  # the best of the repeats: the least disturbed by the machine
    digest, steps, t0 = hashlib.sha256(), 0, time.perf_counter()
    for rec in run_all():
        steps += len(rec.t)
        for a in rec[2:]:
            digest.update(np.ascontiguousarray(a).tobytes())
    best = min(best, time.perf_counter() - t0)
print(json.dumps({"steps": steps, "seconds": best, "digest": digest.hexdigest()[:16], "batched": batched}))
"""

#: rps's robot step (barrier + set_velocities + step) on this tree's recorded nominal commands
RPS = r"""
import json, sys, time
import numpy as np
from lfo import config
from lfo.world.expert import Expert
from lfo.world.mission import World, run_mission
from lfo.world.robot import projected_points
from rps.robotarium import Robotarium
from rps.utilities.barrier_certificates import create_unicycle_barrier_certificate_with_boundary
from rps.utilities.transformations import create_si_to_uni_mapping
params, episodes, steps_max = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
cfg = config.replace(config.load(params), **{"mission.episodes_per_mission": episodes})
lib, d = World(cfg).library, cfg.robot.projection_distance
rec = run_mission(cfg, 0, Expert(cfg))
r = Robotarium(number_of_robots=cfg.team.n_robots, show_figure=False, sim_in_real_time=False,
               initial_conditions=rec.pose[0].T.copy())
si_to_uni, _ = create_si_to_uni_mapping(projection_distance=d)
barrier = create_unicycle_barrier_certificate_with_boundary()
ids, spent, n = np.arange(cfg.team.n_robots), 0.0, min(len(rec.t), steps_max)
for k in range(n):
    x = r.get_poses()
    u = lib.saturated(int(rec.controller[k]), projected_points(x.T, d), rec.e_act[k])
    t0 = time.perf_counter()
    r.set_velocities(ids, barrier(si_to_uni(u.T.copy(), x), x))
    r.step()
    spent += time.perf_counter() - t0
print(json.dumps({"steps": n, "seconds": spent}))
"""


def _pinned_env(pythonpath: Path) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(pythonpath))
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        env[var] = "1"
    return env


def measure(tree: Path, params: Path, missions: int, episodes: int, repeats: int) -> dict:
    out = subprocess.run([sys.executable, "-c", MEASURE, str(params), str(missions), str(episodes), str(repeats)],
                         env=_pinned_env(tree), capture_output=True, text=True, cwd=tree)
    if out.returncode != 0:
        raise SystemExit(f"bench_engine: the run with lfo from {tree} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure_rps(params: Path, episodes: int, steps: int) -> dict | None:
    out = subprocess.run([sys.executable, "-c", RPS, str(params), str(episodes), str(steps)],
                         env=_pinned_env(ROOT), capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        print(f"rps step not measured (is robotarium-python-simulator installed?):\n{out.stderr[-500:]}")
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=REFERENCE, help="the commit whose engine is the baseline")
    ap.add_argument("--missions", type=int, default=25, help="missions per side (the same ones; one batch here)")
    ap.add_argument("--episodes", type=int, default=2, help="episodes per mission")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per side (the best is reported)")
    ap.add_argument("--rps-steps", type=int, default=1500, help="rps robot steps timed")
    ap.add_argument("--params", default=str(ROOT / "params.yaml"))
    args = ap.parse_args()
    params = Path(args.params).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        tree = reference_tree(args.reference, Path(tmp), params)
        ref = measure(tree, tree / "params.yaml", args.missions, args.episodes, args.repeats)
    now = measure(ROOT, params, args.missions, args.episodes, args.repeats)
    rps = measure_rps(params, args.episodes, args.rps_steps)
    if ref["steps"] != now["steps"]:
        print(f"note: the two engines ran different step counts ({ref['steps']} vs {now['steps']})")
    rows = [(f"reference {args.reference}" + (" (batched)" if ref["batched"] else " (per mission)"), ref),
            (f"this tree ({args.missions} missions as one batch)" if now["batched"] else "this tree", now)]
    if rps is not None:
        rows.append(("rps robot step alone (barrier + step)", rps))
    print(f"{'one core':46s}{'steps':>9s}{'seconds':>9s}{'steps/s':>10s}{'us/step':>9s}  records")
    for name, r in rows:
        rate = r["steps"] / r["seconds"]
        print(f"{name:46s}{r['steps']:9d}{r['seconds']:9.2f}{rate:10.0f}{1e6 / rate:9.1f}  {r.get('digest', '')}")
    rate = {k: v["steps"] / v["seconds"] for k, v in (("ref", ref), ("now", now))}
    same = "identical" if ref["digest"] == now["digest"] else "DIFFERENT"
    print(f"this tree / reference: {rate['now'] / rate['ref']:.2f}x per mission-step; records {same}")
    if rps is not None:
        print(f"this tree / rps's robot step: {rate['now'] / (rps['steps'] / rps['seconds']):.1f}x per mission-step "
              f"(target >= 100x; the whole mission step here against rps's robot step alone)")


if __name__ == "__main__":
    main()
