"""Cost curves: (1) wall time and peak memory of simulate + extract + label against the
number of demonstration episodes, with the fitted exponent (1 = linear); (2) per-step
cost of simulation and of the IMM against the team size N, with its growth.

    python benchmarks/bench_scaling.py                       # 250 ... 4000 episodes, N = 5, 8, 12
    python benchmarks/bench_scaling.py --episodes 250 500 --teams 5 8

Each stage runs as its own `lfo` command (as DVC runs it) on this machine's cores
(or on $LFO_DASK_SCHEDULER); peak memory is the largest sum of resident memory over
the stage's process and its workers, sampled every 50 ms.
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

import numpy as np
import psutil
import yaml

from lfo import config

STAGES = ("simulate", "extract", "label")


def _run_sampled(cmd: list[str]) -> tuple[float, float]:
    """(wall seconds, peak MiB of the process tree)."""
    t0 = time.perf_counter()
    env = {**os.environ, "LFO_TRACKING": "0"}  # no MLflow runs from a benchmark
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    root, peak = psutil.Process(proc.pid), 0
    while proc.poll() is None:
        try:
            rss = sum(p.memory_info().rss for p in [root, *root.children(recursive=True)])
            peak = max(peak, rss)
        except psutil.Error:
            pass
        time.sleep(0.05)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr.read()[-3000:]}")
    return time.perf_counter() - t0, peak / 2**20


def _fit(x, y) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def episode_curve(cfg, sizes, workdir: Path):
    lfo = [sys.executable, "-m", "lfo.pipeline.cli"]
    rows = []
    for episodes in sizes:
        per = cfg.mission.episodes_per_mission
        c = config.replace(cfg, **{"mission.n_missions": max(1, episodes // per)})
        d = workdir / f"e{episodes}"
        d.mkdir(parents=True, exist_ok=True)
        params = d / "params.yaml"
        params.write_text(yaml.safe_dump(json.loads(json.dumps(c.to_dict())), sort_keys=False))
        args = {
            "simulate": ["simulate", "--out", f"{d}/episodes", "--metrics", f"{d}/sim.json"],
            "extract": ["extract", "--episodes", f"{d}/episodes", "--out", f"{d}/obs", "--metrics", f"{d}/ext.json"],
            "label": ["label", "--observations", f"{d}/obs/observations.parquet", "--truth", f"{d}/obs/truth.parquet",
                      "--out", f"{d}/labels.parquet", "--metrics", f"{d}/label.json", "--figure", f"{d}/inf.png",
                      "--timeline", f"{d}/tl.png"]}
        row = {"episodes": c.mission.n_missions * per}
        for s in STAGES:
            row[s] = _run_sampled([*lfo, *args[s], "--params", str(params)])
        row["steps"] = json.loads((d / "sim.json").read_text())["steps"]
        rows.append(row)
        print(f"  {row['episodes']:>6d} episodes done", file=sys.stderr)
        for big in ("episodes", "obs"):  # the next size needs the disk more than these
            shutil.rmtree(d / big)
        (d / "labels.parquet").unlink()
    return rows


def team_curve(cfg, teams):
    from lfo.world.expert import Expert
    from lfo.io.tables import MissionObservations
    from lfo.inference.labelling import label_batch
    from lfo.world.mission import run_mission
    rows = []
    for n in teams:
        c = config.replace(config.for_team(cfg, n), **{"mission.episodes_per_mission": 4})
        run_mission(c, 0, Expert(c))  # warm-up
        t0 = time.perf_counter()
        rec = run_mission(c, 1, Expert(c))
        sim = (time.perf_counter() - t0) / len(rec.t)
        obs = MissionObservations(rec.mission, rec.episode, rec.z, rec.e_hat)
        t0 = time.perf_counter()
        label_batch([obs], c)
        imm1 = (time.perf_counter() - t0) / len(rec.t)
        t0 = time.perf_counter()
        label_batch([obs] * 8, c)
        imm8 = (time.perf_counter() - t0) / (8 * len(rec.t))
        rows.append({"n": n, "steps": len(rec.t), "sim_us": sim * 1e6, "imm1_us": imm1 * 1e6, "imm8_us": imm8 * 1e6})
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, nargs="*", default=[250, 500, 1000, 2000, 4000])
    ap.add_argument("--teams", type=int, nargs="*", default=[5, 8, 12])
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args()
    cfg = config.load(args.params)
    if args.episodes:
        with tempfile.TemporaryDirectory(prefix="lfo-scaling-") as tmp:
            rows = episode_curve(cfg, args.episodes, Path(tmp))
        print("simulate + extract + label against the number of episodes "
              f"(seconds / peak MiB of the stage's process tree; {psutil.cpu_count()} cores)")
        print(f"{'episodes':>9s}{'steps':>10s}" + "".join(f"{s + ' s':>12s}{s + ' MiB':>14s}" for s in STAGES)
              + f"{'total s':>10s}")
        for r in rows:
            print(f"{r['episodes']:>9d}{r['steps']:>10d}" + "".join(f"{r[s][0]:>12.1f}{r[s][1]:>14.0f}" for s in STAGES)
                  + f"{sum(r[s][0] for s in STAGES):>10.1f}")
        if len(rows) > 1:
            e = [r["episodes"] for r in rows]
            fits = ", ".join(f"{s} {_fit(e, [r[s][0] for r in rows]):.2f}" for s in STAGES)
            total = _fit(e, [sum(r[s][0] for s in STAGES) for r in rows])
            mem = ", ".join(f"{s} {_fit(e, [r[s][1] for r in rows]):.2f}" for s in STAGES)
            print(f"fitted exponent of time ~ episodes^a: total {total:.2f} ({fits}); 1 = linear")
            print(f"fitted exponent of peak memory ~ episodes^b: {mem}; 0 = bounded (streamed)")
    if args.teams:
        rows = team_curve(cfg, args.teams)
        print("\nper-step cost against the team size N (formation radii from config.for_team)")
        print(f"{'N':>4s}{'sim us/step':>14s}{'IMM us/step (1 mission)':>26s}{'IMM us/step (batch of 8)':>27s}")
        base = rows[0]
        for r in rows:
            print(f"{r['n']:>4d}{r['sim_us']:>10.0f} ({r['sim_us'] / base['sim_us']:.1f}x)"
                  f"{r['imm1_us']:>18.0f} ({r['imm1_us'] / base['imm1_us']:.1f}x)"
                  f"{r['imm8_us']:>19.0f} ({r['imm8_us'] / base['imm8_us']:.1f}x)")
        if len(rows) > 1:
            ns = [r["n"] for r in rows]
            print(f"fitted exponent of cost ~ N^c: simulation {_fit(ns, [r['sim_us'] for r in rows]):.2f}, "
                  f"IMM {_fit(ns, [r['imm1_us'] for r in rows]):.2f} (1 mission), "
                  f"{_fit(ns, [r['imm8_us'] for r in rows]):.2f} (batch of 8)")


if __name__ == "__main__":
    main()
