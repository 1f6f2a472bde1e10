"""The whole pipeline, this tree beside a reference commit, in one run: a fresh clone of
each (no DVC cache, no dvc.lock, no reports), a full ``dvc repro`` at the params' scale,
then a no-op ``dvc repro``; per stage the wall time and peak memory each stage recorded
in its ``reports/**/*timing.json`` (the stage process and its largest worker), side by
side with the ratio.  The two runs go one after the other (2 cores: never together).

    python benchmarks/bench_repro.py [--reference 983cde5] [--no-reference]

Targets (issue 25, 2 cores): full repro <= 180 s, no-op <= 1.5 s, simulate + extract <= 30 s,
each train stage <= 20 s, evaluate <= 45 s, no stage above 2 GiB.  A fresh clone's repro
includes compiling the numba kernels into its own cache.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = "983cde5"  # the last commit before issue 25


def _timings(repo: Path) -> dict[str, dict]:
    out = {}
    for p in sorted((repo / "reports").rglob("*timing.json")):
        stage = p.parent.name if p.name == "timing.json" else f"{p.parent.name}_{p.name[:-len('_timing.json')]}"
        out[stage] = json.loads(p.read_text())
    return out


def run(commit: str, into: Path) -> dict:
    env = dict(os.environ, LFO_TRACKING=os.environ.get("LFO_TRACKING", "1"))
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    # the clone's own lfo, not the one this environment has installed (an editable install of
    # another checkout would otherwise run in both clones' stages)
    env["PYTHONPATH"] = str(into)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    subprocess.run(["git", "clone", "-q", str(ROOT), str(into)], check=True)
    subprocess.run(["git", "checkout", "-q", commit], cwd=into, check=True)
    (into / "dvc.lock").unlink(missing_ok=True)
    shutil.rmtree(into / "reports", ignore_errors=True)
    walls = {}
    for label in ("full", "no-op"):
        t0 = time.perf_counter()
        subprocess.run(["dvc", "repro", "-q"], cwd=into, env=env, check=True)
        walls[label] = time.perf_counter() - t0
    return {"walls": walls, "stages": _timings(into)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=REFERENCE, help="the baseline commit")
    ap.add_argument("--no-reference", action="store_true", help="this tree only")
    args = ap.parse_args()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        res["now"] = run(head, Path(tmp) / "now")
        if not args.no_reference:
            res["ref"] = run(args.reference, Path(tmp) / "ref")
    ref = res.get("ref", {"walls": {}, "stages": {}})
    now = res["now"]
    print(f"{'stage':22s}{'wall s':>9s}{'ref s':>9s}{'ratio':>7s}{'peak MiB':>10s}{'workers':>9s}{'ref MiB':>9s}")
    for stage in now["stages"]:
        n, r = now["stages"][stage], ref["stages"].get(stage, {})
        rw = r.get("wall_seconds")
        peak = max(n.get("peak_rss_mib", 0), n.get("peak_worker_rss_mib", 0))
        rpeak = max(r.get("peak_rss_mib", 0), r.get("peak_worker_rss_mib", 0)) if r else None
        print(f"{stage:22s}{n['wall_seconds']:9.1f}{rw if rw else float('nan'):9.1f}"
              f"{(rw / n['wall_seconds']) if rw else float('nan'):7.2f}{n.get('peak_rss_mib', float('nan')):10.0f}"
              f"{n.get('peak_worker_rss_mib', float('nan')):9.0f}{rpeak if rpeak else float('nan'):9.0f}"
              + ("  over 2 GiB" if peak > 2048 else ""))
    for label in ("full", "no-op"):
        rw = ref["walls"].get(label)
        print(f"{label + ' dvc repro':22s}{now['walls'][label]:9.1f}{rw if rw else float('nan'):9.1f}"
              f"{(rw / now['walls'][label]) if rw else float('nan'):7.2f}")
    print(f"this tree {head} vs {args.reference}; targets: full <= 180 s, no-op <= 1.5 s")


if __name__ == "__main__":
    main()
