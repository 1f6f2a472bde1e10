"""Robotarium-faithful robot model: unicycle kinematics, wheel limits, SI->unicycle
map and barrier certificates (DESIGN.md section 2).

Conventions (axis glossary in :mod:`lfo`): ``pose`` is ``[..., robot, 3]`` with
``(x, y, theta)``; SI points and velocities are ``[..., robot, 2]``.  Every function
returns new arrays and never mutates its inputs.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import quadprog

from .config import Arena, Barrier, Robot

#: Barrier QP status codes.
QP_OK, QP_INFEASIBLE = 0, 1


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - theta, 2.0 * np.pi)


def projected_points(pose: np.ndarray, d: float) -> np.ndarray:
    """SI points steered by the controllers: centre + d * (cos theta, sin theta)."""
    th = pose[..., 2]
    out = pose[..., :2].copy()
    out[..., 0] += d * np.cos(th)
    out[..., 1] += d * np.sin(th)
    return out


def si_to_unicycle(u: np.ndarray, pose: np.ndarray, d: float) -> np.ndarray:
    """Near-identity diffeomorphism: SI velocity of the projected point -> (v, w).

    v = cos(th) ux + sin(th) uy,  w = (-sin(th) ux + cos(th) uy) / d.
    Returns ``[..., robot, 2]`` with (v [m/s], w [rad/s]).
    """
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    out = np.empty(u.shape)
    out[..., 0] = c * u[..., 0] + s * u[..., 1]
    out[..., 1] = (c * u[..., 1] - s * u[..., 0]) / d
    return out


def saturate_wheels(vw: np.ndarray, robot: Robot) -> np.ndarray:
    """Clip each wheel's angular speed to +-wheel_speed_max (as the Robotarium does),
    then map back to (v, w).  (v, w) are never clipped separately."""
    r, half = robot.wheel_radius, robot.base_length / 2.0
    right = (vw[..., 0] + half * vw[..., 1]) / r
    left = (vw[..., 0] - half * vw[..., 1]) / r
    lim = robot.wheel_speed_max
    right, left = np.minimum(np.maximum(right, -lim), lim), np.minimum(np.maximum(left, -lim), lim)
    out = np.empty(vw.shape)
    out[..., 0] = r * (right + left) / 2.0
    out[..., 1] = r * (right - left) / (2.0 * half)
    return out


def unicycle_step(pose: np.ndarray, vw: np.ndarray, dt: float) -> np.ndarray:
    """Forward Euler with the heading from before the step; heading wrapped to (-pi, pi]."""
    th = pose[..., 2]
    out = np.empty_like(pose)
    out[..., 0] = pose[..., 0] + dt * vw[..., 0] * np.cos(th)
    out[..., 1] = pose[..., 1] + dt * vw[..., 0] * np.sin(th)
    out[..., 2] = wrap_angle(th + dt * vw[..., 1])
    return out


def drive(pose: np.ndarray, u: np.ndarray, robot: Robot) -> np.ndarray:
    """One step of the robots under SI command ``u``:
    ``unicycle_step(pose, saturate_wheels(si_to_unicycle(u, pose, d), robot), dt)``
    fused (the heading's cosine and sine computed once).  The simulator's step."""
    th = pose[..., 2]
    c, s = np.cos(th), np.sin(th)
    ux, uy = u[..., 0], u[..., 1]
    r, half, lim = robot.wheel_radius, robot.base_length / 2.0, robot.wheel_speed_max
    v = (c * ux + s * uy) / r  # wheel-speed units
    w = (c * uy - s * ux) * (half / (robot.projection_distance * r))
    right = np.minimum(np.maximum(v + w, -lim), lim)
    left = np.minimum(np.maximum(v - w, -lim), lim)
    step = robot.dt * r / 2.0
    v = step * (right + left)  # dt * linear speed
    out = np.empty_like(pose)
    out[..., 0] = pose[..., 0] + v * c
    out[..., 1] = pose[..., 1] + v * s
    out[..., 2] = wrap_angle(th + (step / half) * (right - left))
    return out


class BarrierQP(NamedTuple):
    """The barrier QP  min ||u - u_nom||^2  s.t.  A u <= b  (u flattened robot-major)."""

    A: np.ndarray  # [constraint, 2N]
    b: np.ndarray  # [constraint]


class _Layout(NamedTuple):
    ii: np.ndarray  # [pair] first robot of each pair (i < j)
    jj: np.ndarray  # [pair] second robot
    rows: np.ndarray  # [pair] 0..pair-1
    walls: np.ndarray  # [4N, 2N] wall rows


_LAYOUTS: dict[int, _Layout] = {}


def _layout(n: int) -> _Layout:
    lay = _LAYOUTS.get(n)
    if lay is None:
        ii, jj = np.triu_indices(n, k=1)
        walls = np.zeros((4 * n, 2 * n))
        r = np.arange(n)
        walls[r, 2 * r] = 1.0
        walls[n + r, 2 * r] = -1.0
        walls[2 * n + r, 2 * r + 1] = 1.0
        walls[3 * n + r, 2 * r + 1] = -1.0
        lay = _LAYOUTS.setdefault(n, _Layout(ii, jj, np.arange(len(ii)), walls))
    return lay


@functools.lru_cache(maxsize=16)
def _wall_limits(barrier: Barrier, arena: Arena) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) upper and lower limits of the SI points: the walls less wall_margin."""
    m = barrier.wall_margin
    return np.array([arena.x_max - m, arena.y_max - m]), np.array([arena.x_min + m, arena.y_min + m])


def barrier_constraints(p: np.ndarray, barrier: Barrier, arena: Arena) -> BarrierQP:
    """Pair constraints -2 (p_i - p_j).(u_i - u_j) <= gamma h_ij^3 with
    h_ij = ||p_i - p_j||^2 - R^2, and one constraint per robot per wall:
    n.u_i <= wall_gamma * h^3 with h the distance of p_i to the wall less wall_margin
    (walls in the order +x, -x, +y, -y)."""
    n = p.shape[0]
    lay = _layout(n)
    diff = p[lay.ii] - p[lay.jj]  # [pair, 2]
    n_pair = len(diff)
    A = np.zeros((n_pair + 4 * n, n, 2))
    A[lay.rows, lay.ii] = -2.0 * diff
    A[lay.rows, lay.jj] = 2.0 * diff
    A = A.reshape(n_pair + 4 * n, 2 * n)
    A[n_pair:] = lay.walls
    hi, lo = _wall_limits(barrier, arena)
    b = np.empty(n_pair + 4 * n)
    b[:n_pair] = barrier.gamma * ((diff * diff).sum(axis=1) - barrier.safety_radius ** 2) ** 3
    w = b[n_pair:].reshape(4, n)
    w[0::2] = (hi - p).T  # +x, +y
    w[1::2] = (p - lo).T  # -x, -y
    b[n_pair:] = barrier.wall_gamma * b[n_pair:] ** 3
    return BarrierQP(A, b)


class BarrierResult(NamedTuple):
    u: np.ndarray  # [robot, 2] safe SI velocities
    status: int  # QP_OK or QP_INFEASIBLE (then u is the safe stop, all zeros)
    intervened: bool  # the certificate changed the nominal command


_EYE_CACHE: dict[int, np.ndarray] = {}


def _nominal_is_safe(u: np.ndarray, p: np.ndarray, barrier: Barrier, arena: Arena) -> bool:
    """The constraints of :func:`barrier_constraints` evaluated at u without building A.

    Plain floats: for one team's state this is three times faster than the same
    test in numpy (whose per-call cost dominates at these sizes); tested equal to
    ``A u <= b`` on random states."""
    P, U = p.tolist(), u.tolist()
    n, g, r2 = len(P), barrier.gamma, barrier.safety_radius ** 2
    for i in range(n):
        (xi, yi), (ui, vi) = P[i], U[i]
        for j in range(i + 1, n):
            dx, dy = xi - P[j][0], yi - P[j][1]
            h = dx * dx + dy * dy - r2
            if -2.0 * (dx * (ui - U[j][0]) + dy * (vi - U[j][1])) > g * h ** 3:
                return False
    wg = barrier.wall_gamma
    (x1, y1), (x0, y0) = (lim.tolist() for lim in _wall_limits(barrier, arena))
    for (x, y), (ux, uy) in zip(P, U):
        if (ux > wg * (x1 - x) ** 3 or -ux > wg * (x - x0) ** 3
                or uy > wg * (y1 - y) ** 3 or -uy > wg * (y - y0) ** 3):
            return False
    return True


def barrier_filter(u_nom: np.ndarray, p: np.ndarray, barrier: Barrier, arena: Arena,
                   tol: float = 1e-7) -> BarrierResult:
    """Minimally modify ``u_nom`` so that the barrier constraints hold (exact QP, quadprog).

    The solver status is checked and the solution verified against the constraints;
    an infeasible QP (or a solution that violates them beyond ``tol``) yields the
    safe command: stop.  The inputs are not modified.
    """
    n = p.shape[0]
    if _nominal_is_safe(u_nom, p, barrier, arena):  # then it is the QP's solution
        return BarrierResult(u_nom.copy(), QP_OK, False)
    qp = barrier_constraints(p, barrier, arena)
    a = np.ascontiguousarray(u_nom, dtype=float).reshape(-1)
    G = _EYE_CACHE.get(n)
    if G is None:
        G = _EYE_CACHE.setdefault(n, np.eye(2 * n))
    try:
        sol = quadprog.solve_qp(G, a, -qp.A.T, -qp.b, 0)[0]
    except ValueError:  # quadprog: "constraints are inconsistent, no solution"
        return BarrierResult(np.zeros_like(u_nom), QP_INFEASIBLE, True)
    scale = 1.0 + np.abs(qp.b)
    if not np.all(qp.A @ sol - qp.b <= tol * scale):
        return BarrierResult(np.zeros_like(u_nom), QP_INFEASIBLE, True)
    return BarrierResult(sol.reshape(n, 2), QP_OK, True)
