"""simulate + extract at the params' scale (default: the paper's 1000 episodes) on this
machine: wall time and episodes per second, with 1 worker and with all cores side by side.

    python benchmarks/bench_simulate_extract.py [--workers-list 1,2] [--missions N]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from lfo import config
from lfo.io.extraction import extract
from lfo.parallel import default_workers
from lfo.world.demonstrations import simulate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--missions", type=int, default=None, help="override mission.n_missions")
    ap.add_argument("--workers-list", default=f"{default_workers()}")
    args = ap.parse_args()
    cfg = config.load(args.params)
    if args.missions:
        cfg = config.replace(cfg, **{"mission.n_missions": args.missions})
    episodes = cfg.mission.n_missions * cfg.mission.episodes_per_mission
    print(f"{'workers':>8s}{'simulate s':>12s}{'extract s':>11s}{'total s':>9s}{'episodes/s':>12s}")
    for w in (int(x) for x in args.workers_list.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            simulate(cfg, Path(tmp) / "episodes", w)
            t1 = time.perf_counter()
            extract(cfg, Path(tmp) / "episodes", Path(tmp) / "obs", w)
            t2 = time.perf_counter()
        print(f"{w:>8d}{t1 - t0:>12.1f}{t2 - t1:>11.1f}{t2 - t0:>9.1f}{episodes / (t2 - t0):>12.1f}")
    print(f"{episodes} episodes; target: simulate + extract under 180 s on this 2-core machine")


if __name__ == "__main__":
    main()
