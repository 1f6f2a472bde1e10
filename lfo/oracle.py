"""filterpy 2.0 as an independent reference for the IMM (tests and benchmarks only).

filterpy's IMMEstimator calls ``predict()`` and ``update(z)`` on its filters without
the EKF's extra arguments, so the stock ExtendedKalmanFilter cannot sit inside it.
:class:`ModeEKF` is the small subclass that linearises at the (mixed) mean it is
given, with the mode's controller and the current environment e_hat.
"""
from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, IMMEstimator

from .controllers import Library


class ModeEKF(ExtendedKalmanFilter):
    def __init__(self, library: Library, mode: int, dt: float, Q: np.ndarray, R: np.ndarray):
        n = 2 * library.n
        super().__init__(dim_x=n, dim_z=n)
        self.library, self.mode, self.dt = library, mode, dt
        self.Q, self.R = Q.copy(), R.copy()
        self.e_hat = np.zeros((0, 2))

    def predict(self, u=0):
        lib, n = self.library, 2 * self.library.n
        p = self.x.reshape(lib.n, 2)
        u_sat, J = lib.saturated_with_jacobian(self.mode, p, self.e_hat)
        self.F = np.eye(n) + self.dt * J.reshape(n, n)
        self.x = self.x + self.dt * u_sat.reshape(n)
        self.P = self.F @ self.P @ self.F.T + self.Q
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def update(self, z, R=None, args=(), hx_args=(), residual=np.subtract):
        n = len(self.x)
        super().update(z, HJacobian=lambda x: np.eye(n), Hx=lambda x: x, R=R)


def filterpy_imm(library: Library, dt: float, pi: np.ndarray, Q: np.ndarray, R: np.ndarray,
                 z0: np.ndarray) -> IMMEstimator:
    filters = []
    for j in range(pi.shape[0]):
        f = ModeEKF(library, j, dt, Q, R)
        f.x = z0.copy()
        f.P = R.copy()
        filters.append(f)
    return IMMEstimator(filters, np.full(pi.shape[0], 1.0 / pi.shape[0]), pi)


def run_filterpy(library: Library, dt: float, pi: np.ndarray, Q: np.ndarray, R: np.ndarray,
                 z: np.ndarray, e_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One sequence z [T, n], e_hat [T, n_intruders, 2] -> (mu [T, M], x_hat [T, n]) in
    lfo's alignment (row 0: the initial state)."""
    imm = filterpy_imm(library, dt, pi, Q, R, z[0])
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
