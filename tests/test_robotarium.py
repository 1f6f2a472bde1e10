import dataclasses
import zlib

import numpy as np
import pytest
from cvxopt import matrix, solvers

from lfo.mission import initial_poses
from lfo.robotarium import (QP_INFEASIBLE, QP_OK, _nominal_is_safe, barrier_constraints,
                            barrier_filter, drive, projected_points, saturate_wheels, si_to_unicycle, unicycle_step,
                            wrap_angle)


def test_wrap_angle_range():
    th = np.linspace(-20, 20, 4001)
    w = wrap_angle(th)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(th), atol=1e-12)
    assert wrap_angle(np.array([np.pi, -np.pi]))[1] == pytest.approx(np.pi)


def test_si_to_unicycle_moves_the_projected_point_at_u(cfg):
    """Without saturation, the projected point's velocity equals the SI command (to O(dt))."""
    rng = np.random.default_rng(1)
    pose = initial_poses(rng, cfg)
    u = rng.uniform(-0.02, 0.02, (5, 2))
    d, dt = cfg.robot.projection_distance, 1e-6
    vw = si_to_unicycle(u, pose, d)
    moved = projected_points(unicycle_step(pose, vw, dt), d)
    np.testing.assert_allclose((moved - projected_points(pose, d)) / dt, u, atol=1e-6)


def test_wheel_saturation_clips_each_wheel(cfg):
    r = cfg.robot
    vw = np.array([[0.5, 0.0], [0.0, 30.0], [0.1, 1.0], [-0.3, -5.0]])
    out = saturate_wheels(vw, r)
    right = (out[:, 0] + r.base_length / 2 * out[:, 1]) / r.wheel_radius
    left = (out[:, 0] - r.base_length / 2 * out[:, 1]) / r.wheel_radius
    assert np.all(np.abs(right) <= r.wheel_speed_max + 1e-12)
    assert np.all(np.abs(left) <= r.wheel_speed_max + 1e-12)
    np.testing.assert_allclose(out[2], vw[2])  # within limits: untouched
    assert out[0, 0] == pytest.approx(r.wheel_speed_max * r.wheel_radius)


def test_drive_is_the_composed_robot_model(cfg):
    """drive() fuses SI -> unicycle, wheel saturation and Euler; it must equal them composed,
    inside and far outside the wheel limits, also over a leading batch axis."""
    rng = np.random.default_rng(3)
    r = cfg.robot
    pose = np.concatenate([rng.uniform(-1, 1, (50, 5, 2)), rng.uniform(-np.pi, np.pi, (50, 5, 1))], -1)
    for scale in (0.01, 0.3, 5.0):
        u = rng.normal(0, scale, (50, 5, 2))
        composed = unicycle_step(pose, saturate_wheels(si_to_unicycle(u, pose, r.projection_distance), r), r.dt)
        np.testing.assert_allclose(drive(pose, u, r), composed, rtol=0, atol=1e-13)


def test_nominal_safety_shortcut_equals_the_constraint_matrix(cfg):
    """barrier_filter skips the QP when u_nom already satisfies A u <= b; the float test
    must agree with the matrix form on random states, on both sides of the boundary."""
    rng = np.random.default_rng(4)
    a = cfg.arena
    verdicts = []
    for _ in range(3000):
        p = np.stack([rng.uniform(a.x_min, a.x_max, 5), rng.uniform(a.y_min, a.y_max, 5)], -1)
        u = rng.normal(0, 0.1, (5, 2))
        qp = barrier_constraints(p, cfg.barrier, cfg.arena)
        verdicts.append(_nominal_is_safe(u, p, cfg.barrier, cfg.arena))
        assert verdicts[-1] == bool(np.all(qp.A @ u.reshape(-1) <= qp.b))
    assert 0.2 < np.mean(verdicts) < 0.8  # both outcomes exercised


def _cvxopt_solve(u_nom, qp):
    solvers.options.update({"show_progress": False, "abstol": 1e-13, "reltol": 1e-13,
                            "feastol": 1e-13, "maxiters": 200})
    n = u_nom.size
    sol = solvers.qp(matrix(2.0 * np.eye(n)), matrix(-2.0 * u_nom.reshape(-1)), matrix(qp.A),
                     matrix(qp.b))
    assert sol["status"] == "optimal"
    return np.array(sol["x"]).reshape(u_nom.shape)


def test_qp_matches_an_independent_solver(cfg):
    rng = np.random.default_rng(7)
    active = 0
    for trial in range(40):
        p = projected_points(initial_poses(rng, cfg, min_sep=0.25), cfg.robot.projection_distance)
        # push everybody towards the centroid (and some towards walls) at full speed
        u_nom = 0.2 * (p.mean(0) - p) / np.maximum(np.linalg.norm(p.mean(0) - p, axis=1, keepdims=True), 1e-9)
        u_nom += rng.normal(0, 0.1, u_nom.shape)
        before = u_nom.copy(), p.copy()
        res = barrier_filter(u_nom, p, cfg.barrier, cfg.arena)
        np.testing.assert_array_equal(u_nom, before[0])  # inputs untouched
        np.testing.assert_array_equal(p, before[1])
        assert res.status == QP_OK
        ref = _cvxopt_solve(u_nom, barrier_constraints(p, cfg.barrier, cfg.arena))
        np.testing.assert_allclose(res.u, ref, atol=1e-6)
        active += res.intervened
    assert active >= 10  # the comparison exercised active constraints


def test_infeasible_qp_stops_and_reports(cfg):
    # walls closer than twice the wall margin: every robot violates a wall constraint
    narrow = dataclasses.replace(cfg.arena, x_min=-0.1, x_max=0.1)
    p = np.array([[0.0, 0.0], [0.0, 0.5], [0.0, -0.5], [0.05, 0.8], [-0.05, -0.8]])
    u_nom = np.full((5, 2), 0.1)
    res = barrier_filter(u_nom, p, cfg.barrier, narrow)
    assert res.status == QP_INFEASIBLE and res.intervened
    np.testing.assert_array_equal(res.u, 0.0)


@pytest.mark.parametrize("attack", ["centroid", "random", "walls", "reverse"])
def test_barrier_keeps_robots_apart_and_inside(cfg, attack):
    """Adversarial nominal commands through the whole robot model (SI -> unicycle, wheel
    limits, Euler): centres never closer than one diameter, bodies never outside."""
    rng = np.random.default_rng(zlib.crc32(attack.encode()))  # hash() of a str varies per process
    d, a, rad = cfg.robot.projection_distance, cfg.arena, cfg.robot.diameter / 2
    worst = np.inf
    for rollout in range(6):
        pose = initial_poses(rng, cfg)
        for k in range(600):
            p = projected_points(pose, d)
            if attack == "centroid":
                u = p.mean(0) - p
            elif attack == "random":
                u = rng.normal(size=p.shape)
            elif attack == "walls":
                u = np.sign(p) + rng.normal(0, 0.3, p.shape)
            else:  # drive each robot backwards towards the others (back-to-back)
                heading = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1)
                u = -heading * 0.2 + 0.3 * (p.mean(0) - p)
            u = 0.2 * u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
            res = barrier_filter(u, p, cfg.barrier, cfg.arena)
            pose = drive(pose, res.u, cfg.robot)
            xy = pose[:, :2]
            sep = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(5) * 9
            worst = min(worst, sep.min())
            assert np.all(xy[:, 0] - rad >= a.x_min) and np.all(xy[:, 0] + rad <= a.x_max)
            assert np.all(xy[:, 1] - rad >= a.y_min) and np.all(xy[:, 1] + rad <= a.y_max)
    assert worst >= cfg.robot.diameter, worst
