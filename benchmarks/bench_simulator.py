"""Simulator steps per second: lfo's exact QP (quadprog) vs the Robotarium's cvxopt
solve (reltol = feastol = 1e-2, 50 iterations), same mission, same params, one run.

    python benchmarks/bench_simulator.py [--missions 2]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from cvxopt import matrix, solvers

from lfo import config
from lfo.expert import Expert
from lfo.mission import World, run_mission
from lfo.robotarium import QP_INFEASIBLE, QP_OK, BarrierResult, barrier_constraints


def cvxopt_barrier(u_nom, p, barrier, arena):
    """The Robotarium reference: cvxopt at loose tolerances, every step."""
    solvers.options.update({"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50})
    qp = barrier_constraints(p, barrier, arena)
    n = u_nom.size
    sol = solvers.qp(matrix(2.0 * np.eye(n)), matrix(-2.0 * u_nom.reshape(-1)), matrix(qp.A), matrix(qp.b))
    if sol["status"] != "optimal":
        return BarrierResult(np.zeros_like(u_nom), QP_INFEASIBLE, True)
    u = np.array(sol["x"]).reshape(u_nom.shape)
    return BarrierResult(u, QP_OK, not np.allclose(u, u_nom))


def _time(cfg, world, missions):
    steps, t0 = 0, time.perf_counter()
    for m in range(missions):
        steps += len(run_mission(cfg, m, Expert(cfg), world=world).t)
    return steps, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--missions", type=int, default=2)
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args()
    cfg = config.load(args.params)
    rows = []
    for name, world in [("lfo (quadprog, exact)", World(cfg)),
                        ("robotarium-style cvxopt (1e-2, 50 it)", World(cfg, barrier=cvxopt_barrier))]:
        steps, sec = _time(cfg, world, args.missions)
        rows.append((name, steps, sec, steps / sec))
    print(f"{'simulator':40s}{'steps':>10s}{'seconds':>10s}{'steps/s':>12s}")
    for name, steps, sec, rate in rows:
        print(f"{name:40s}{steps:>10d}{sec:>10.2f}{rate:>12.0f}")
    print(f"speed-up of lfo over the cvxopt baseline: {rows[0][3] / rows[1][3]:.1f}x "
          f"(target >= 10x); one 5-robot mission, {cfg.team.n_robots} robots, barrier certificates on")


if __name__ == "__main__":
    main()
