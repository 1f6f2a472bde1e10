"""Cyclic pursuit about c_B (docs/controllers.md).

With q_i = p_i - c_B (complex), omega = exp(2 pi i / N):
``u_i = k R(-pi/N) (q_{i+1} - q_i) - k_c mean(q) + k_r (r_cp^2 - |c1|^2) c1 omega^i``
with c1 = (1/N) sum_i q_i omega^-i the team's first Fourier mode.  In Fourier
coordinates the system decouples: the rotated pursuit has eigenvalue
``lambda_m = 2 k sin(pi m / N) exp(i (pi/2 + pi (m - 1)/N))`` on mode m, so modes
2..N-1 decay (Re < 0), mode 0 (the centroid) decays by the centring term, and mode 1
obeys the Stuart-Landau equation ``c1' = i Omega c1 + k_r (r^2 - |c1|^2) c1`` with
Omega = 2 k sin(pi / N): |c1| -> r_cp for any c1(0) != 0.  Hence the team converges to
the regular N-gon of radius r_cp about c_B, robots in index order counter-clockwise,
rotating at Omega rad/s (edge speed k * side).

Params (shared ``controllers`` section): r_cp, pursuit_gain, radius_gain, centre_gain.
"""
from __future__ import annotations

import numpy as np

from .base import Controller, regular_polygon


def _rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


class CyclicPursuit(Controller):
    name = "cyclic_pursuit"
    label = "cyclic pursuit"

    def __init__(self, cfg, params=None):
        super().__init__(cfg, params)
        c = cfg.controllers
        self.r_cp, self.pursuit_gain = c.r_cp, c.pursuit_gain
        self.radius_gain, self.centre_gain = c.radius_gain, c.centre_gain
        n = self.n
        # omega^i, exp(-i pi/N) k, the successor index
        omega = np.exp(2j * np.pi * np.arange(n) / n)
        self._const = (omega, omega.conj(), self.pursuit_gain * np.exp(-1j * np.pi / n), np.roll(np.arange(n), -1))
        self._phase = np.stack([_rot(2 * np.pi * i / n) for i in range(n)])  # R(2 pi i/N)
        self._linear = self._linear_jacobian()

    def velocity(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        # complex form: q_i = x_i + i y_i (c_B = origin), omega = exp(2 pi i / N)
        omega, omega_conj, k_rot, succ = self._const
        q = p[..., 0] + 1j * p[..., 1]
        u = k_rot * (q[..., succ] - q)
        u -= self.centre_gain * q.mean(axis=-1, keepdims=True)
        # one (1, N) @ (N, 1) product per team: the same dot whatever the batch (a batched
        # (B, N) @ (N,) goes through another BLAS kernel and rounds differently)
        c1 = (q[..., None, :] @ omega_conj[:, None])[..., 0, :] / self.n
        u += (self.radius_gain * (self.r_cp ** 2 - (c1.real ** 2 + c1.imag ** 2))) * c1 * omega
        out = np.empty(p.shape)
        out[..., 0], out[..., 1] = u.real, u.imag
        return out

    def _linear_jacobian(self) -> np.ndarray:
        """The constant part of the Jacobian (rotated pursuit and centring)."""
        n, k, rot = self.n, self.pursuit_gain, _rot(-np.pi / self.n)
        J = np.zeros((n, 2, n, 2))
        idx = np.arange(n)
        J[idx, :, (idx + 1) % n, :] += k * rot
        J[idx, :, idx, :] -= k * rot
        J -= (self.centre_gain / n) * np.eye(2)[:, None, :]
        return J

    def jacobian(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        n, phase, eye = self.n, self._phase, np.eye(2)
        c1 = np.einsum("iba,...ib->...a", phase, p) / n
        r2 = (c1 ** 2).sum(-1)[..., None, None]
        gp = self.radius_gain * ((self.r_cp ** 2 - r2) * eye - 2.0 * c1[..., :, None] * c1[..., None, :])
        # d w_i / d q_m = R(2 pi i/N) g'(c1) R(-2 pi m/N) / N
        left = (phase @ gp[..., None, :, :]) / n  # [..., i, a, c]
        return self._linear + np.einsum("...iac,mdc->...iamd", left, phase)

    def goal(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        return np.zeros(p.shape[:-2] + (2,))  # the ring's centre, c_B

    def shape(self) -> np.ndarray:
        return regular_polygon(self.n, self.r_cp)

    def formation_error(self, p: np.ndarray) -> np.ndarray:
        """The N-gon's pairwise-distance error, or the radius error about c_B if larger."""
        radius = np.abs(np.linalg.norm(p, axis=-1) - self.r_cp).max(axis=-1)
        return np.maximum(super().formation_error(p), radius)

    def leader_error(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The centroid's distance from c_B (cyclic pursuit has no leader)."""
        return np.linalg.norm(p.mean(axis=-2), axis=-1)


CONTROLLER = CyclicPursuit
