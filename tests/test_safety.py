"""The IMM's safety filter (lfo.inference.safety) against independent references: quadprog for the
QP, the simulator's own barrier rows, central finite differences for the Jacobian."""
import numpy as np
import pytest
import quadprog

from lfo.inference import safety
from lfo.config import Arena
from lfo.world.controllers import N_CONTROLLERS, Library
from lfo.world.robot import barrier_constraints


def _teams(rng, K, spread=0.15, n=5):
    """K compact teams (pairs near the safety radius, some inside it) and commands."""
    p = rng.normal(0.0, spread, (K, n, 2)) + rng.normal(0.0, 0.3, (K, 1, 2))
    u0 = rng.normal(0.0, 0.15, (K, n, 2))
    return p, u0


def _quadprog(u0, A, b):
    x, _, _, _, lam, iact = quadprog.solve_qp(np.eye(len(u0)), u0, -A.T, -b, 0)
    return x, lam


def test_pair_rows_are_the_simulators(cfg):
    rng = np.random.default_rng(3)
    p, _ = _teams(rng, 20)
    rows = safety.pair_rows(p, cfg.barrier)
    d = cfg.robot.projection_distance
    far = Arena(x_min=-1e3, x_max=1e3, y_min=-1e3, y_max=1e3)
    for k in range(len(p)):
        th = rng.uniform(-np.pi, np.pi, 5)  # any heading: centres d behind the SI points
        pose = np.concatenate([p[k] - d * np.stack([np.cos(th), np.sin(th)], -1), th[:, None]], axis=1)
        qp = barrier_constraints(pose, cfg.barrier, far, cfg.robot)
        np.testing.assert_allclose(rows.A[k], qp.A[:10], rtol=0, atol=1e-14)
        np.testing.assert_allclose(rows.b[k], qp.b[:10], rtol=1e-12, atol=1e-15)


def test_projection_equals_quadprog(cfg):
    rng = np.random.default_rng(0)
    p, u0 = _teams(rng, 600)
    rows = safety.pair_rows(p, cfg.barrier)
    assert (rows.b < 0).any() and (rows.b > 0).any()  # both branches of alpha
    sol = safety.project(u0.reshape(600, 10), rows.A, rows.b)
    assert (sol.status == safety.SOLVED).all()
    counts = np.bincount(sol.active.sum(-1))
    assert len(counts) >= 5 and counts[3:].sum() > 100  # many problems with several active rows
    for k in range(600):
        x, lam = _quadprog(u0[k].reshape(10), rows.A[k], rows.b[k])
        np.testing.assert_allclose(sol.u[k], x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(sol.lam[k], lam, rtol=0, atol=1e-8 * (1 + np.abs(lam).max()))
        np.testing.assert_array_equal(sol.active[k], lam > 1e-9 * (1 + np.abs(lam).max()))


def test_projection_does_not_depend_on_the_batch(cfg):
    rng = np.random.default_rng(1)
    p, u0 = _teams(rng, 50)
    rows = safety.pair_rows(p, cfg.barrier)
    whole = safety.project(u0.reshape(50, 10), rows.A, rows.b)
    for k in (0, 17, 49):
        one = safety.project(u0[k:k + 1].reshape(1, 10), rows.A[k:k + 1], rows.b[k:k + 1])
        assert one.u.tobytes() == whole.u[k:k + 1].tobytes()
        assert one.lam.tobytes() == whole.lam[k:k + 1].tobytes()


def test_infeasible_and_untouched_problems(cfg):
    a = np.array([1.0, 0.0])
    A = np.stack([np.stack([a, -a]), np.stack([a, np.array([0.0, 1.0])])])  # x <= -1, -x <= -1 | x <= -1, y <= -1
    b = np.array([[-1.0, -1.0], [-1.0, -1.0]])
    sol = safety.project(np.zeros((2, 2)), A, b)
    assert sol.status.tolist() == [safety.INFEASIBLE, safety.SOLVED]
    np.testing.assert_array_equal(sol.u[0], 0.0)
    np.testing.assert_allclose(sol.u[1], [-1.0, -1.0], atol=1e-15)
    # a command that breaks no row comes back as it was, Jacobian and all
    u0, J0 = np.full((1, 5, 2), 1e-3), np.random.default_rng(0).normal(size=(1, 5, 2, 5, 2))
    p = 0.5 * np.stack([np.cos(np.arange(5) * 1.2566), np.sin(np.arange(5) * 1.2566)], -1)[None]
    f = safety.filter_with_jacobian(u0, J0, p, cfg.barrier)
    assert not f.intervened.any() and f.u.tobytes() == u0.tobytes() and f.J.tobytes() == J0.tobytes()


def _filtered(lib, barrier, x, e):
    """u* and du*/dp of every controller at SI points x [robot, 2] (through bank())."""
    pp = np.repeat(x[None, None], N_CONTROLLERS, axis=1)
    u, J = lib.bank(pp, e[None])
    f = safety.filter_with_jacobian(u, J, pp, barrier)
    return f.u[0], f.J[0], f.intervened[0]


@pytest.mark.parametrize("j", range(N_CONTROLLERS))
def test_jacobian_matches_finite_differences(cfg, j):
    lib, barrier = Library.from_config(cfg), cfg.barrier
    rng = np.random.default_rng(10 + j)
    e = np.array([[0.7, 0.3], [-0.9, 0.6], [0.2, -0.95]])
    checked, eps = 0, 1e-7
    for _ in range(40):
        x = rng.normal(0.0, 0.15, (5, 2)) + rng.normal(0.0, 0.3, 2)
        u, J, hit = _filtered(lib, barrier, x, e)
        if not hit[j]:
            continue
        fd = np.empty((5, 2, 5, 2))
        for i in range(5):
            for a in range(2):
                d = np.zeros((5, 2))
                d[i, a] = eps
                fd[:, :, i, a] = (_filtered(lib, barrier, x + d, e)[0][j] - _filtered(lib, barrier, x - d, e)[0][j]) / (2 * eps)
        np.testing.assert_allclose(J[j], fd, rtol=0, atol=5e-7 * (1 + np.abs(fd).max()))
        # and it is not the unfiltered Jacobian
        J0 = lib.bank(np.repeat(x[None, None], N_CONTROLLERS, axis=1), e[None])[1][0, j]
        assert np.abs(J[j] - J0).max() > 1e-3
        checked += 1
    assert checked >= 10


def test_a_problem_finished_by_the_last_allowed_step_is_solved(cfg):
    rng = np.random.default_rng(5)
    p, u0 = _teams(rng, 40)
    rows = safety.pair_rows(p, cfg.barrier)
    hard = int(np.argmax(safety.project(u0.reshape(40, 10), rows.A, rows.b).active.sum(-1)))
    one = (u0[hard:hard + 1].reshape(1, 10), rows.A[hard:hard + 1], rows.b[hard:hard + 1])
    free = safety.project(*one)
    steps = free.iterations - 1  # the last iteration only found nothing left to add
    assert steps >= 3 and free.status[0] == safety.SOLVED
    exact = safety.project(*one, max_iterations=steps)
    assert exact.status[0] == safety.SOLVED and exact.u.tobytes() == free.u.tobytes()
    short = safety.project(*one, max_iterations=steps - 1)
    assert short.status[0] == safety.NOT_CONVERGED


def test_a_result_that_breaks_a_row_is_not_called_solved(cfg):
    """Two robots 1e-10 m apart: the pair row is all but degenerate; whatever the iterate,
    it is verified against every row and not reported SOLVED when it breaks one."""
    p = np.array([[[0.0, 0.0], [1e-10, 0.0], [0.5, 0.0], [0.0, 0.5], [-0.5, 0.0]]])
    u0 = np.zeros((1, 10))
    rows = safety.pair_rows(p, cfg.barrier)
    sol = safety.project(u0, rows.A, rows.b)
    violation = ((np.einsum("kmn,kn->km", rows.A, sol.u) - rows.b) / (1 + np.abs(rows.b))).max()
    assert (sol.status[0] == safety.SOLVED) == (violation <= 1e-9)
    assert sol.status[0] != safety.SOLVED
