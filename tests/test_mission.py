from functools import partial

import numpy as np

from lfo.expert import Expert
from lfo.mission import EVALUATION, run_mission
from lfo.parallel import imap_ordered


def _equal(a, b):
    for name, x, y in zip(a._fields, a, b):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            assert x == y, name


def _run(m, cfg):
    return run_mission(cfg, m, Expert(cfg))


def test_same_seed_same_arrays(tiny_cfg):
    _equal(run_mission(tiny_cfg, 1, Expert(tiny_cfg)), run_mission(tiny_cfg, 1, Expert(tiny_cfg)))


def test_mission_order_and_workers_do_not_matter(tiny_cfg):
    fn = partial(_run, cfg=tiny_cfg)
    forward = list(imap_ordered(fn, [0, 1, 2], workers=1))
    reverse = list(imap_ordered(fn, [2, 1, 0], workers=2))[::-1]
    alone = fn(2)
    for a, b in zip(forward, reverse):
        _equal(a, b)
    _equal(forward[2], alone)
    assert not np.array_equal(forward[0].pose[:10], forward[1].pose[:10])


def test_purposes_use_distinct_streams(tiny_cfg):
    a = run_mission(tiny_cfg, 0, Expert(tiny_cfg))
    b = run_mission(tiny_cfg, 0, Expert(tiny_cfg), purpose=EVALUATION)
    assert not np.array_equal(a.pose[0], b.pose[0])


def test_records_hold_noisy_observations(tiny_cfg):
    rec = run_mission(tiny_cfg, 0, Expert(tiny_cfg))
    from lfo.robotarium import projected_points
    p = projected_points(rec.pose, tiny_cfg.robot.projection_distance)
    np.testing.assert_allclose((rec.z - p).std(), tiny_cfg.noise.sigma_z, rtol=0.1)
    np.testing.assert_allclose((rec.e_hat - rec.intruder_pos).std(), tiny_cfg.noise.sigma_e, rtol=0.1)
    np.testing.assert_array_equal(rec.controller, rec.expert_choice)  # the expert drove
