"""filterpy 2.0 as an independent reference for the IMM (tests and benchmarks only).

filterpy's IMMEstimator calls ``predict()`` and ``update(z)`` on its filters without
the EKF's extra arguments, so the stock ExtendedKalmanFilter cannot sit inside it.
:class:`ModeEKF` is the small subclass that linearises at the (mixed) mean it is
given, with the mode's controller and the current environment e_hat.
"""
from __future__ import annotations

import numpy as np
import quadprog
from filterpy.kalman import ExtendedKalmanFilter, IMMEstimator

from lfo.config import Arena, Barrier, Robot
from lfo.world.controllers import Library
from lfo.world.robot import barrier_constraints


def safety_filtered(u0: np.ndarray, J0: np.ndarray, p: np.ndarray, barrier: Barrier) -> tuple[np.ndarray, np.ndarray]:
    """The safety-filtered command and its Jacobian for one team, written independently
    of :mod:`lfo.inference.safety`: the pair rows taken from the simulator's own
    :func:`lfo.world.robot.barrier_constraints` (at headings 0, centres d behind p), the QP
    solved by quadprog, and du*/dp from the KKT system of quadprog's active set,
    ``[[I, A_W^T], [A_W, 0]] [du; dlam] = [J0 - d(A^T lam)/dp; d(b_W - A_W u)/dp]``,
    with the row derivatives by finite loops over the pairs.  u0 [N, 2], J0 [N, 2, N, 2]."""
    N = len(p)
    n, d = 2 * N, 0.05
    robot = Robot(dt=0.033, v_max=0.2, diameter=0.11, wheel_radius=0.016, base_length=0.105,
                  wheel_speed_max=12.5, projection_distance=d)
    arena = Arena(x_min=-1e3, x_max=1e3, y_min=-1e3, y_max=1e3)
    pose = np.concatenate([p - [d, 0.0], np.zeros((N, 1))], axis=1)
    qp = barrier_constraints(pose, barrier, arena, robot)
    pairs = [(i, j) for i in range(N) for j in range(i + 1, N)]
    A, b = qp.A[:len(pairs)], qp.b[:len(pairs)]
    a = u0.reshape(n)
    if np.all(A @ a <= b + 1e-12 * (1.0 + np.abs(b))):
        return u0, J0
    u, _, _, _, lam, iact = quadprog.solve_qp(np.eye(n), a, -A.T, -b, 0)
    act = sorted(int(r) - 1 for r in iact if r > 0)
    # d(A^T lam)/dp and d(A_W u - b_W)/dp, pair by pair
    dAtl = np.zeros((n, n))
    dg = np.zeros((len(act), n))
    U = u.reshape(N, 2)
    for r, (i, j) in enumerate(pairs):
        dAtl[2 * i:2 * i + 2, 2 * i:2 * i + 2] -= 2.0 * lam[r] * np.eye(2)
        dAtl[2 * i:2 * i + 2, 2 * j:2 * j + 2] += 2.0 * lam[r] * np.eye(2)
        dAtl[2 * j:2 * j + 2, 2 * j:2 * j + 2] -= 2.0 * lam[r] * np.eye(2)
        dAtl[2 * j:2 * j + 2, 2 * i:2 * i + 2] += 2.0 * lam[r] * np.eye(2)
    for row, r in enumerate(act):
        i, j = pairs[r]
        diff = p[i] - p[j]
        h = diff @ diff - barrier.safety_radius ** 2
        slope = 3.0 * barrier.gamma * h * h if h >= 0.0 else barrier.recovery_rate
        g = -2.0 * (U[i] - U[j]) - 2.0 * slope * diff
        dg[row, 2 * i:2 * i + 2], dg[row, 2 * j:2 * j + 2] = g, -g
    Aw = A[act]
    w = len(act)
    kkt = np.block([[np.eye(n), Aw.T], [Aw, np.zeros((w, w))]])
    rhs = np.concatenate([J0.reshape(n, n) - dAtl, -dg])
    du = np.linalg.solve(kkt, rhs)[:n]
    return U, du.reshape(N, 2, N, 2)


class ModeEKF(ExtendedKalmanFilter):
    def __init__(self, library: Library, mode: int, dt: float, Q: np.ndarray, R: np.ndarray,
                 barrier: Barrier | None = None):
        n = 2 * library.n
        super().__init__(dim_x=n, dim_z=n)
        self.library, self.mode, self.dt, self.barrier = library, mode, dt, barrier
        self.Q, self.R = Q.copy(), R.copy()
        self.e_hat = np.zeros((0, 2))

    def predict(self, u=0):
        lib, n = self.library, 2 * self.library.n
        p = self.x.reshape(lib.n, 2)
        u_sat, J = lib.saturated_with_jacobian(self.mode, p, self.e_hat)
        if self.barrier is not None:
            u_sat, J = safety_filtered(u_sat, J, p, self.barrier)
        self.F = np.eye(n) + self.dt * J.reshape(n, n)
        self.x = self.x + self.dt * u_sat.reshape(n)
        self.P = self.F @ self.P @ self.F.T + self.Q
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def update(self, z, R=None, args=(), hx_args=(), residual=np.subtract):
        n = len(self.x)
        super().update(z, HJacobian=lambda x: np.eye(n), Hx=lambda x: x, R=R)


def filterpy_imm(library: Library, dt: float, pi: np.ndarray, Q: np.ndarray, R: np.ndarray,
                 z0: np.ndarray, barrier: Barrier | None = None) -> IMMEstimator:
    filters = []
    for j in range(pi.shape[0]):
        f = ModeEKF(library, j, dt, Q, R, barrier)
        f.x = z0.copy()
        f.P = R.copy()
        filters.append(f)
    return IMMEstimator(filters, np.full(pi.shape[0], 1.0 / pi.shape[0]), pi)


def run_filterpy(library: Library, dt: float, pi: np.ndarray, Q: np.ndarray, R: np.ndarray,
                 z: np.ndarray, e_hat: np.ndarray, barrier: Barrier | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One sequence z [T, n], e_hat [T, n_intruders, 2] -> (mu [T, M], x_hat [T, n]) in
    lfo's alignment (row 0: the initial state); ``barrier``: safety-filtered mode models."""
    imm = filterpy_imm(library, dt, pi, Q, R, z[0], barrier)
    T = len(z)
    mu = np.empty((T, pi.shape[0]))
    xh = np.empty((T, z.shape[1]))
    mu[0], xh[0] = imm.mu, z[0]
    for k in range(1, T):
        for f in imm.filters:
            f.e_hat = e_hat[k - 1]
        imm.predict()
        imm.update(z[k])
        mu[k], xh[k] = imm.mu, imm.x
    return mu, xh
