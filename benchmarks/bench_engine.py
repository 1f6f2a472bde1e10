"""The mission engine now vs the engine of a reference commit, side by side in one run:
mission-steps per second of whole expert missions (observation, F, controllers, barrier
QP, unicycles, intruders, recording), the same missions on both sides, BLAS threads
pinned to 1, and whether the two gave the same records (a digest of every array).

The reference is read from git (``git archive <commit> lfo``), never copied into the
repository; the default is the last commit before issue 25's work on the engine.

    python benchmarks/bench_engine.py [--reference 5f7950a] [--missions 2] [--episodes 4] [--repeats 3]

A reference from before issue 24's layout (e.g. fd3e1e0) runs its own flat ``lfo.mission`` module.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = "5f7950a"  # issue 24's last commit: the per-mission engine issue 25 is measured against

#: what each side runs: its own lfo (PYTHONPATH), the same params and missions
MEASURE = r"""
import hashlib, json, sys, time
import numpy as np
import os
import lfo
from lfo import config
if os.path.isdir(os.path.join(lfo.__path__[0], "world")):  # the layout since issue 24
    from lfo.world.expert import Expert
    from lfo.world.mission import World, run_mission
else:  # a reference from before it (never mixed with this tree's modules)
    from lfo.expert import Expert
    from lfo.mission import World, run_mission
params, missions, episodes, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
cfg = config.replace(config.load(params), **{"mission.episodes_per_mission": episodes})
world = World(cfg)
run_mission(cfg, 99, Expert(cfg), world=world)  # warm-up: imports, caches
best = float("inf")
for _ in range(repeats):  # the best of the repeats: the least disturbed by the machine
    digest, steps, t0 = hashlib.sha256(), 0, time.perf_counter()
    for m in range(missions):
        rec = run_mission(cfg, m, Expert(cfg), world=world)
        steps += len(rec.t)
        for a in rec[2:]:
            digest.update(np.ascontiguousarray(a).tobytes())
    best = min(best, time.perf_counter() - t0)
print(json.dumps({"steps": steps, "seconds": best, "digest": digest.hexdigest()[:16]}))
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


def reference_tree(commit: str, into: Path) -> Path:
    """``lfo/`` of ``commit`` extracted into ``into`` (from git, not the working tree)."""
    data = subprocess.run(["git", "archive", "--format=tar", commit, "lfo"], cwd=ROOT, capture_output=True)
    if data.returncode != 0:
        raise SystemExit(f"bench_engine: git archive {commit}: {data.stderr.decode().strip()}")
    with tarfile.open(fileobj=io.BytesIO(data.stdout)) as tar:
        tar.extractall(into, filter="data")
    return into


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=REFERENCE, help="the commit whose engine is the baseline")
    ap.add_argument("--missions", type=int, default=2, help="missions per side (the same ones)")
    ap.add_argument("--episodes", type=int, default=4, help="episodes per mission")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per side (the best is reported)")
    ap.add_argument("--params", default=str(ROOT / "params.yaml"))
    args = ap.parse_args()
    params = Path(args.params).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        ref = measure(reference_tree(args.reference, Path(tmp)), params, args.missions, args.episodes, args.repeats)
    now = measure(ROOT, params, args.missions, args.episodes, args.repeats)
    if ref["steps"] != now["steps"]:
        print(f"note: the two engines ran different step counts ({ref['steps']} vs {now['steps']})")
    rate = {k: v["steps"] / v["seconds"] for k, v in (("ref", ref), ("now", now))}
    print(f"{'engine':28s}{'mission-steps':>14s}{'seconds':>9s}{'steps/s':>10s}{'us/step':>9s}  records")
    for name, r, key in ((f"reference {args.reference}", ref, "ref"), ("this tree", now, "now")):
        print(f"{name:28s}{r['steps']:14d}{r['seconds']:9.2f}{rate[key]:10.0f}{1e6 / rate[key]:9.1f}  {r['digest']}")
    same = "identical" if ref["digest"] == now["digest"] else "DIFFERENT"
    print(f"ratio this tree / reference: {rate['now'] / rate['ref']:.2f}x; records {same}")


if __name__ == "__main__":
    main()
