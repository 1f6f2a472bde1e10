"""Why missions lose points on the Robotarium set-up: F on the exported experiment run on
lfo's own robot model (the same loop and robots rps runs; it matched rps to 3e-6 m),
with the intruders' robots in the barrier (as exported) and with them left out of it
(the defenders' barrier alone; the intruders' commands only projected onto their wheels).

    python benchmarks/testbed_intruder_barrier.py [--missions 8] [--episodes 5]
"""
from __future__ import annotations

import argparse

import numpy as np

from lfo import config
from lfo.testbed import export as testbed
from lfo.testbed import runtime as tx
from lfo.world.robot import BarrierResult, project_to_wheels


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--missions", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args()
    cfg = config.replace(config.load(args.params), **{"mission.n_missions": args.missions})
    n = cfg.team.n_robots
    exported = tx.barrier_filter

    def defenders_only(u, pose, barrier, arena, robot):
        res = exported(u[:n], pose[:n], barrier, arena, robot)
        return BarrierResult(np.concatenate([res.u, project_to_wheels(u[n:], pose[n:, 2], robot)]), res.status,
                             res.intervened)

    for name, fn in (("intruder robots in the barrier (exported)", exported),
                     ("intruder robots out of the barrier", defenders_only)):
        tx.barrier_filter = fn
        th = br = 0
        for m in range(args.missions):
            ecfg, spec = testbed.plan(cfg, "expert", args.episodes, m, None)
            s = testbed.run_summary(tx.run_experiment(tx.ModelRobotarium, ecfg, spec), ecfg, spec)
            th, br = th + s["thwarted"], br + s["breached"]
        print(f"{name:45s} F thwart rate {th / (th + br):.3f} ({th}/{th + br}), demonstration missions "
              f"0-{args.missions - 1}, {args.episodes} episodes each")
    tx.barrier_filter = exported


if __name__ == "__main__":
    main()
