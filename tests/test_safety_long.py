"""Safety under any policy (issue 16, item 3): the barrier pushes a pair back out once
process noise has put it inside, and each controller held for a whole mission (with
process noise, the way every policy runs) has 0 collisions, 0 arena exits and 0
infeasible QPs."""
import numpy as np
import pytest

from lfo import config
from lfo.world.controllers import CONTROLLERS, N_CONTROLLERS
from lfo.world.mission import DEMONSTRATION, run_mission, summarize
from lfo.world.policies import FixedPolicy
from lfo.world.robot import QP_OK, barrier_filter, drive, projected_points


@pytest.mark.parametrize("gap", [0.20, 0.18])
def test_a_pair_inside_the_barrier_is_pushed_back_out(cfg, gap):
    """Two projected points ``gap`` < R apart (h < 0, where process noise can put a pair
    that is pressed together), their nominal commands straight at each other: within
    5 s the barrier has them back at R.  With the cubic class-K term alone, the push
    back there is gamma h^3 ~ 1e-4 m^2/s and the pair stays inside (measured: 0.18 ->
    0.185 m in 5 s, 0.20 -> 0.201 m; with the linear branch both are back at 0.22 m)."""
    R, d = cfg.barrier.safety_radius, cfg.robot.projection_distance
    # robot 0 heads +x, robot 1 heads -x, projected points gap apart on the x axis; the
    # other three far away
    pose = np.array([[-gap / 2 - d, 0.0, 0.0], [gap / 2 + d, 0.0, np.pi],
                     [-1.0, 0.7, 0.0], [0.0, -0.7, 0.0], [1.0, 0.7, 0.0]])
    for _ in range(150):
        p = projected_points(pose, d)
        u = np.zeros((5, 2))
        u[0], u[1] = (p[1] - p[0]), (p[0] - p[1])
        u[:2] *= 0.2 / np.linalg.norm(u[0])
        res = barrier_filter(u, pose, cfg.barrier, cfg.arena, cfg.robot)
        assert res.status == QP_OK
        pose = drive(pose, res.u, cfg.robot)
    p = projected_points(pose, d)
    assert np.linalg.norm(p[0] - p[1]) >= R - 1e-3


# One whole mission per controller held throughout (about 20 000 steps, 10 minutes of
# simulated time, at the default params): the situations a held controller meets that
# F never puts it in (a star or wedge pressed against a wall, a chain pressed against
# the ring ...), with the process noise every mission has.
@pytest.mark.parametrize("j", range(len(CONTROLLERS)), ids=CONTROLLERS)
def test_each_controller_held_for_a_whole_mission_is_safe(cfg, j):
    rec = run_mission(cfg, 1, FixedPolicy(j, f"held_{j}", N_CONTROLLERS), DEMONSTRATION)
    s = summarize(rec, cfg)
    assert s.steps >= 10000
    assert (s.collisions, s.arena_exits, s.qp_infeasible) == (0, 0, 0), s
    assert s.min_separation >= cfg.robot.diameter
