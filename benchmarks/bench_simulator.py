"""Simulator steps per second: lfo's exact QP (quadprog) vs the Robotarium's cvxopt
solve (reltol = feastol = 1e-2, 50 iterations), same mission, same params, one run;
then the robot step alone beside rps itself (the Robotarium's released simulator:
its unicycle barrier with boundary + ``set_velocities`` + ``Robotarium.step``), both
closed loop on the same nominal commands (lfo's controllers, untimed).

    python benchmarks/bench_simulator.py [--missions 2]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from cvxopt import matrix, solvers

from lfo import config
from lfo.world.expert import Expert
from lfo.world.mission import World, run_mission
from lfo.world.robot import QP_INFEASIBLE, QP_OK, BarrierResult, barrier_constraints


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


def robot_steps_per_second(cfg, missions: int) -> tuple[float, float, int]:
    """(lfo steps/s, rps steps/s, steps): the robot step only -- lfo's barrier_filter + drive
    vs rps's create_unicycle_barrier_certificate_with_boundary (its defaults) +
    set_velocities + step -- each closed loop from the mission's initial poses, the
    nominal SI command from the recorded controller and intruder view (untimed)."""
    from rps.robotarium import Robotarium
    from rps.utilities.barrier_certificates import create_unicycle_barrier_certificate_with_boundary
    from rps.utilities.transformations import create_si_to_uni_mapping

    from lfo.world.robot import barrier_filter, drive, projected_points
    lib = World(cfg).library
    d = cfg.robot.projection_distance
    t_lfo = t_rps = 0.0
    steps = 0
    for m in range(missions):
        rec = run_mission(cfg, m, Expert(cfg))
        pose = rec.pose[0].copy()
        r = Robotarium(number_of_robots=cfg.team.n_robots, show_figure=False, sim_in_real_time=False,
                       initial_conditions=rec.pose[0].T.copy())
        si_to_uni, _ = create_si_to_uni_mapping(projection_distance=d)
        uni_barrier = create_unicycle_barrier_certificate_with_boundary()
        ids = np.arange(cfg.team.n_robots)
        for k in range(len(rec.t)):
            j, e = int(rec.controller[k]), rec.e_act[k]
            u = lib.saturated(j, projected_points(pose, d), e)
            t0 = time.perf_counter()
            pose = drive(pose, barrier_filter(u, pose, cfg.barrier, cfg.arena, cfg.robot).u, cfg.robot)
            t_lfo += time.perf_counter() - t0
            x = r.get_poses()
            u = lib.saturated(j, projected_points(x.T, d), e)
            t0 = time.perf_counter()
            dxu = uni_barrier(si_to_uni(u.T.copy(), x), x)
            r.set_velocities(ids, dxu)
            r.step()
            t_rps += time.perf_counter() - t0
        steps += len(rec.t)
    return steps / t_lfo, steps / t_rps, steps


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
    try:
        ours, theirs, n = robot_steps_per_second(cfg, args.missions)
    except ImportError:
        print("rps (robotarium-python-simulator) is not installed: no side-by-side with the Robotarium's simulator")
        return
    print(f"robot step alone, {n} steps: lfo (barrier QP + unicycle) {ours:.0f} steps/s, rps (its unicycle barrier "
          f"with boundary + set_velocities + Robotarium.step) {theirs:.0f} steps/s: lfo {ours / theirs:.1f}x faster; "
          f"lfo's whole mission step ({np.median(rates[sims[0][0]]):.0f} steps/s) is "
          f"{np.median(rates[sims[0][0]]) / theirs:.1f}x rps's robot step alone")


if __name__ == "__main__":
    main()
