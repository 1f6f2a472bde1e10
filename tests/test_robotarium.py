import zlib

import numpy as np
import pytest
import quadprog
from cvxopt import matrix, solvers

from lfo.world.mission import initial_poses
from lfo.world.robot import QP_INFEASIBLE, QP_OK, _projected_nominal, barrier_constraints, barrier_filter, drive, projected_points, project_to_wheels, saturate_wheels, si_to_unicycle, unicycle_step, wrap_angle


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
        for m in range(0, 50, 7):  # one team: the plain-float path
            np.testing.assert_allclose(drive(pose[m], u[m], r), composed[m], rtol=0, atol=1e-13)


def _random_poses(rng, cfg, shape):
    a = cfg.arena
    return np.stack([rng.uniform(a.x_min, a.x_max, shape), rng.uniform(a.y_min, a.y_max, shape),
                     rng.uniform(-np.pi, np.pi, shape)], -1)


def _wheel_speeds(u, pose, r):
    """Both wheels' angular speeds of SI command u, through the robot model's own maps."""
    vw = si_to_unicycle(u, pose, r.projection_distance)
    half = r.base_length / 2
    return (vw[..., 0] + half * vw[..., 1]) / r.wheel_radius, (vw[..., 0] - half * vw[..., 1]) / r.wheel_radius


def test_wheel_projection_is_the_closest_realisable_command(cfg):
    """project_to_wheels (closed form) equals a QP solve (quadprog) of min ||u - u_nom||^2
    over the wheel rows alone, leaves commands within the limits untouched and is
    realised unclipped."""
    rng = np.random.default_rng(5)
    r, n = cfg.robot, 5
    wheel_rows = slice(n * (n - 1) // 2 + 4 * n, None)
    inside = 0
    for _ in range(200):
        pose = _random_poses(rng, cfg, n)
        u = rng.normal(0, 0.15, (n, 2))
        out = project_to_wheels(u, pose[:, 2], r)
        qp = barrier_constraints(pose, cfg.barrier, cfg.arena, r)
        ref = quadprog.solve_qp(np.eye(2 * n), u.reshape(-1), -qp.A[wheel_rows].T, -qp.b[wheel_rows], 0)[0]
        np.testing.assert_allclose(out, ref.reshape(n, 2), atol=1e-12)
        right, left = _wheel_speeds(u, pose, r)
        ok = np.maximum(np.abs(right), np.abs(left)) <= r.wheel_speed_max
        np.testing.assert_array_equal(out[ok], u[ok])
        inside += ok.sum()
        vw = si_to_unicycle(out, pose, r.projection_distance)
        np.testing.assert_allclose(saturate_wheels(vw, r), vw, atol=1e-12)
    assert 0.1 < inside / (200 * n) < 0.9  # both cases exercised
    batched = _random_poses(rng, cfg, (7, n))  # and over a leading batch axis
    u = rng.normal(0, 0.3, (7, n, 2))
    np.testing.assert_allclose(project_to_wheels(u, batched[..., 2], r)[3], project_to_wheels(u[3], batched[3, :, 2], r))


def test_wall_rows_are_the_centres_euler_step(cfg):
    """Each wall row times u is the robot centre's velocity towards that wall, exactly as
    the robot model's Euler step moves it (finite difference of drive(), unclipped u)."""
    rng = np.random.default_rng(6)
    r, n = cfg.robot, 5
    n_pair = n * (n - 1) // 2
    for _ in range(50):
        pose = _random_poses(rng, cfg, n)
        u = project_to_wheels(rng.normal(0, 0.2, (n, 2)), pose[:, 2], r)
        qp = barrier_constraints(pose, cfg.barrier, cfg.arena, r)
        vel = (drive(pose, u, r)[:, :2] - pose[:, :2]) / r.dt  # [robot, 2]
        walls = (qp.A[n_pair:n_pair + 4 * n] @ u.reshape(-1)).reshape(4, n)
        np.testing.assert_allclose(walls, np.stack([vel[:, 0], -vel[:, 0], vel[:, 1], -vel[:, 1]]),
                                   atol=1e-13)
        wheels = (qp.A[n_pair + 4 * n:] @ u.reshape(-1)).reshape(n, 4) / r.wheel_radius
        right, left = _wheel_speeds(u, pose, r)
        np.testing.assert_allclose(wheels, np.stack([right, -right, left, -left], -1), atol=1e-10)


def test_nominal_safety_shortcut_equals_the_constraint_matrix(cfg):
    """barrier_filter skips the QP when the wheel-projected u_nom already satisfies the
    pair and wall rows of A u <= b; the float path must project as project_to_wheels does
    and agree with the matrix form on random states, on both sides of the boundary."""
    rng = np.random.default_rng(4)
    n = 5
    rows = n * (n - 1) // 2 + 4 * n
    verdicts = []
    for _ in range(3000):
        pose = _random_poses(rng, cfg, n)
        u = rng.normal(0, 0.1, (n, 2))
        qp = barrier_constraints(pose, cfg.barrier, cfg.arena, cfg.robot)
        projected, safe = _projected_nominal(u, pose, cfg.barrier, cfg.arena, cfg.robot)
        ref = project_to_wheels(u, pose[:, 2], cfg.robot)
        np.testing.assert_allclose(projected, ref, rtol=1e-13, atol=1e-16)
        verdicts.append(safe)
        assert safe == bool(np.all(qp.A[:rows] @ ref.reshape(-1) <= qp.b[:rows]))
    assert 0.2 < np.mean(verdicts) < 0.8  # both outcomes exercised


def _cvxopt_solve(u_nom, qp):
    # tight, but reachable: at 1e-13 cvxopt's interior point stalls ("unknown") on 2 of
    # this test's 40 states on an AVX-512 machine; at these it agrees to ~2e-9 with quadprog
    solvers.options.update({"show_progress": False, "abstol": 1e-11, "reltol": 1e-11,
                            "feastol": 1e-10, "maxiters": 200})
    n = u_nom.size
    sol = solvers.qp(matrix(2.0 * np.eye(n)), matrix(-2.0 * u_nom.reshape(-1)), matrix(qp.A),
                     matrix(qp.b))
    assert sol["status"] == "optimal"
    return np.array(sol["x"]).reshape(u_nom.shape)


def test_qp_matches_an_independent_solver(cfg):
    rng = np.random.default_rng(7)
    r = cfg.robot
    active = wheels_active = 0
    for trial in range(40):
        pose = initial_poses(rng, cfg, min_sep=0.25)
        p = projected_points(pose, r.projection_distance)
        # push everybody towards the centroid (and some towards walls) at full speed
        u_nom = 0.2 * (p.mean(0) - p) / np.maximum(np.linalg.norm(p.mean(0) - p, axis=1, keepdims=True), 1e-9)
        u_nom += rng.normal(0, 0.1, u_nom.shape)
        before = u_nom.copy(), pose.copy()
        res = barrier_filter(u_nom, pose, cfg.barrier, cfg.arena, r)
        np.testing.assert_array_equal(u_nom, before[0])  # inputs untouched
        np.testing.assert_array_equal(pose, before[1])
        assert res.status == QP_OK
        qp = barrier_constraints(pose, cfg.barrier, cfg.arena, r)
        ref = _cvxopt_solve(u_nom, qp)
        np.testing.assert_allclose(res.u, ref, atol=1e-6)
        # the certified command is realised unclipped by the robot model
        vw = si_to_unicycle(res.u, pose, r.projection_distance)
        np.testing.assert_allclose(saturate_wheels(vw, r), vw, atol=1e-9)
        active += res.intervened
        wheels_active += np.any(np.abs(qp.A[-4 * 5:] @ res.u.reshape(-1) - qp.b[-4 * 5:]) < 1e-9)
    assert active >= 10 and wheels_active >= 5  # the comparison exercised active constraints


def test_infeasible_qp_stops_and_reports(cfg):
    # two projected points on top of each other: their pair row is 0 <= gamma h^3 < 0
    pose = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, np.pi], [0.0, 0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, -0.5, 0.0]])
    u_nom = np.full((5, 2), 0.1)
    res = barrier_filter(u_nom, pose, cfg.barrier, cfg.arena, cfg.robot)
    assert res.status == QP_INFEASIBLE and res.intervened
    np.testing.assert_array_equal(res.u, 0.0)


def test_a_centre_past_its_wall_limit_is_held_not_stopped(cfg):
    """Process noise can push a centre past x_max - wall_margin; the QP stays feasible
    and forbids moving further out (it does not stop the whole team)."""
    r, a, m = cfg.robot, cfg.arena, cfg.barrier.wall_margin
    pose = np.array([[a.x_max - m + 0.002, 0.0, 0.3], [0.0, 0.5, 0.0], [0.0, -0.5, 0.0],
                     [-0.6, 0.0, 0.0], [0.6, 0.6, 0.0]])
    u_nom = np.tile([[0.2, 0.05]], (5, 1))  # everybody towards +x
    res = barrier_filter(u_nom, pose, cfg.barrier, cfg.arena, r)
    assert res.status == QP_OK and res.intervened
    after = drive(pose, res.u, r)
    assert after[0, 0] <= pose[0, 0] + 1e-12  # held
    assert np.all(after[1:, 0] > pose[1:, 0])  # the others still move


@pytest.mark.parametrize("attack", ["centroid", "random", "walls", "reverse", "turn"])
def test_barrier_keeps_robots_apart_and_inside(cfg, attack):
    """Adversarial nominal commands through the whole robot model (SI -> unicycle, wheel
    limits, Euler): centres never closer than one diameter, bodies never outside.
    ``reverse`` drives backwards (the projected point trails the body) and ``turn``
    turns at the wheel limit while heading for the walls: the attacks under which wall
    rows on the projected points, and commands clipped by the wheels, let bodies out."""
    rng = np.random.default_rng(zlib.crc32(attack.encode()))  # hash() of a str varies per process
    d, a, rad = cfg.robot.projection_distance, cfg.arena, cfg.robot.diameter / 2
    worst = np.inf
    for rollout in range(6):
        pose = initial_poses(rng, cfg)
        for k in range(600):
            p = projected_points(pose, d)
            heading = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1)
            if attack == "centroid":
                u = p.mean(0) - p
            elif attack == "random":
                u = rng.normal(size=p.shape)
            elif attack == "walls":
                u = np.sign(p) + rng.normal(0, 0.3, p.shape)
            elif attack == "turn":
                u = np.stack([-heading[:, 1], heading[:, 0]], -1) + np.sign(p)
            else:  # drive each robot backwards towards the others (back-to-back)
                u = -heading * 0.2 + 0.3 * (p.mean(0) - p)
            u = 0.2 * u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
            res = barrier_filter(u, pose, cfg.barrier, cfg.arena, cfg.robot)
            assert res.status == QP_OK
            pose = drive(pose, res.u, cfg.robot)
            xy = pose[:, :2]
            sep = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(5) * 9
            worst = min(worst, sep.min())
            assert np.all(xy[:, 0] - rad >= a.x_min) and np.all(xy[:, 0] + rad <= a.x_max)
            assert np.all(xy[:, 1] - rad >= a.y_min) and np.all(xy[:, 1] + rad <= a.y_max)
    assert worst >= cfg.robot.diameter, worst
