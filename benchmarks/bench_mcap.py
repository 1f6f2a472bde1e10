"""The episode files now vs a reference commit's, side by side in one run: microseconds
per mission step to encode one mission (``encode_mission``: every channel, the scene
every ``recording.scene_every`` steps) and to decode it again (``read_mission``: what
extract does per file), the file's size, and whether both sides decoded the same record
(a digest of every array).  BLAS threads pinned to 1; the best of the repeats.

The reference is read from git (``git archive <commit> lfo``), never copied into the
repository; the default, 983cde5, is the last commit before issue 25's MCAP work
(protobuf objects and mcap's Writer).

    python benchmarks/bench_mcap.py [--reference 983cde5] [--episodes 6] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_engine import ROOT, _pinned_env  # noqa: E402
from reference import reference_tree  # noqa: E402

REFERENCE = "983cde5"

#: what each side runs: its own lfo (PYTHONPATH), the same params and mission
MEASURE = r"""
import hashlib, json, sys, time
import numpy as np
from lfo import config
from lfo.io.episodes import encode_mission, read_mission
from lfo.world.expert import Expert
from lfo.world.mission import run_mission
params, episodes, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
cfg = config.replace(config.load(params), **{"mission.episodes_per_mission": episodes})
rec = run_mission(cfg, 0, Expert(cfg))
every = cfg.recording.scene_every
data = encode_mission(rec, cfg, "expert", every)  # warm-up: imports, caches
read_mission("mission_0000.mcap", cfg, data)
enc = dec = float("inf")
for _ in range(repeats):
    t0 = time.perf_counter()
    data = encode_mission(rec, cfg, "expert", every)
    t1 = time.perf_counter()
    back = read_mission("mission_0000.mcap", cfg, data).record
    t2 = time.perf_counter()
    enc, dec = min(enc, t1 - t0), min(dec, t2 - t1)
digest = hashlib.sha256()
for a in back[2:]:
    digest.update(np.ascontiguousarray(a).tobytes())
same = all(np.asarray(x).tobytes() == np.asarray(y).tobytes() for x, y in zip(rec[2:], back[2:]))
print(json.dumps({"steps": len(rec.t), "encode": enc, "decode": dec, "bytes": len(data),
                  "digest": digest.hexdigest()[:16], "round_trip": same}))
"""


def measure(tree: Path, params: Path, episodes: int, repeats: int) -> dict:
    out = subprocess.run([sys.executable, "-c", MEASURE, str(params), str(episodes), str(repeats)],
                         env=_pinned_env(tree), capture_output=True, text=True, cwd=tree)
    if out.returncode != 0:
        raise SystemExit(f"bench_mcap: the run with lfo from {tree} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=REFERENCE, help="the commit whose episode files are the baseline")
    ap.add_argument("--episodes", type=int, default=6, help="episodes of mission 0 (6: 6517 steps at default params)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per side (the best is reported)")
    ap.add_argument("--params", default=str(ROOT / "params.yaml"))
    args = ap.parse_args()
    params = Path(args.params).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        tree = reference_tree(args.reference, Path(tmp), params)
        ref = measure(tree, tree / "params.yaml", args.episodes, args.repeats)
    now = measure(ROOT, params, args.episodes, args.repeats)
    if ref["steps"] != now["steps"]:
        print(f"note: the two sides ran different step counts ({ref['steps']} vs {now['steps']})")
    us = {k: {p: 1e6 * r[p] / r["steps"] for p in ("encode", "decode")} for k, r in (("ref", ref), ("now", now))}
    print(f"mission 0, {now['steps']} steps; us per step (best of {args.repeats}), threads pinned to 1")
    print(f"{'':12s}{'reference ' + args.reference:>20s}{'this tree':>12s}{'speed-up':>10s}")
    for p in ("encode", "decode"):
        print(f"{p:12s}{us['ref'][p]:20.1f}{us['now'][p]:12.1f}{us['ref'][p] / us['now'][p]:9.1f}x")
    print(f"{'file MB':12s}{ref['bytes'] / 1e6:20.2f}{now['bytes'] / 1e6:12.2f}")
    same = "identical" if ref["digest"] == now["digest"] else "DIFFERENT"
    print(f"decoded records {same} ({ref['digest']} / {now['digest']}); round trip exact: "
          f"reference {ref['round_trip']}, this tree {now['round_trip']}")


if __name__ == "__main__":
    main()
