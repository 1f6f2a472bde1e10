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


def cvxopt_barrier(u_nom, pose, barrier, arena, robot):
    """The Robotarium reference: the same QP (pair, wall and wheel rows), solved by
    cvxopt at loose tolerances, every step."""
    solvers.options.update({"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50})
    qp = barrier_constraints(pose, barrier, arena, robot)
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
    ap.add_argument("--missions", type=int, default=1, help="missions per timed round")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds, each timing both simulators back to back (the machine's load drifts)")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args()
    cfg = config.load(args.params)
    sims = [("lfo (quadprog, exact)", World(cfg)),
            ("robotarium-style cvxopt (1e-2, 50 it)", World(cfg, barrier=cvxopt_barrier))]
    rates: dict[str, list[float]] = {name: [] for name, _ in sims}
    steps: dict[str, int] = {}
    for _ in range(args.rounds):
        for name, world in sims:
            n, sec = _time(cfg, world, args.missions)
            rates[name].append(n / sec)
            steps[name] = n
    print(f"{'simulator':40s}{'steps':>8s}{'median steps/s':>16s}{'best':>10s}{'worst':>10s}")
    for name, _ in sims:
        r = rates[name]
        print(f"{name:40s}{steps[name]:>8d}{np.median(r):>16.0f}{max(r):>10.0f}{min(r):>10.0f}")
    ours, ref = (np.array(rates[name]) for name, _ in sims)
    per_round = ours / ref
    print(f"speed-up of lfo over the cvxopt baseline: {np.median(ours) / np.median(ref):.1f}x median "
          f"(per round {', '.join(f'{x:.1f}' for x in per_round)}; target >= 10x); "
          f"{args.missions} mission(s) per round, {cfg.team.n_robots} robots, barrier certificates on, "
          f"whole mission step (expert, controllers, barrier QP, unicycle, intruders, noise, recording)")


if __name__ == "__main__":
    main()
