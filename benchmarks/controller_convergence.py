"""How often each controller reaches its formation in the full simulator (unicycles,
wheel limits, barrier certificates, no intruders), from the same kinds of start as
tests/test_controllers.py: uniform random starts at N = 5 for cyclic pursuit, the
chain and the wedge, starts near the formation otherwise.  A measurement, not a test:
the rates behind the test's comments and the README.

    python benchmarks/controller_convergence.py [--starts 12] [--seconds 40] [--robots 5 8]
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

from lfo import config
from lfo.world.mission import World
from lfo.world.robot import projected_points

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
import test_controllers as tc  # noqa: E402  (the test's start rules and tolerance)


def converged(world: World, j: int, pose: np.ndarray, seconds: float) -> bool:
    cfg, none = world.cfg, np.zeros((0, 2))
    for _ in range(int(seconds / cfg.robot.dt)):
        pose, _ = world.team_step(pose, j, none)
    p = projected_points(pose, cfg.robot.projection_distance)
    c = world.library.controllers[j]
    return c.formation_error(p) < tc.TOL and c.leader_error(p, none) < tc.TOL


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=12)
    ap.add_argument("--seconds", type=float, default=tc.CONVERGE_S)
    ap.add_argument("--robots", type=int, nargs="+", default=[5, 8])
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args()
    base = config.load(args.params)
    print(f"{'robots':>6s}  {'controller':16s}{'start':>8s}  converged within {args.seconds:g} s (tolerance {tc.TOL} m)")
    for n in args.robots:
        cfg = config.for_team(base, n)
        world = World(cfg)
        for j, c in enumerate(world.library.controllers):
            uniform = tc._global(cfg, c)
            missed = [s for s in range(args.starts)
                      if not converged(world, j, tc._start(cfg, world.library, j, np.random.default_rng(100 + s)),
                                       args.seconds)]
            print(f"{n:>6d}  {c.name:16s}{'uniform' if uniform else 'near':>8s}  "
                  f"{args.starts - len(missed)} of {args.starts}" + (f"  (missed seeds {[100 + s for s in missed]})" if missed else ""),
                  flush=True)


if __name__ == "__main__":
    main()
