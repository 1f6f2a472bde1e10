"""Robotarium-faithful robot model: unicycle kinematics, wheel limits, SI->unicycle
map and barrier certificates (DESIGN.md section 2).

Conventions (axis glossary in :mod:`lfo`): ``pose`` is ``[..., robot, 3]`` with
``(x, y, theta)``; SI points and velocities are ``[..., robot, 2]``.  Every function
returns new arrays and never mutates its inputs.
"""
from __future__ import annotations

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
    return pose[..., :2] + d * np.stack([np.cos(th), np.sin(th)], axis=-1)


def si_to_unicycle(u: np.ndarray, pose: np.ndarray, d: float) -> np.ndarray:
    """Near-identity diffeomorphism: SI velocity of the projected point -> (v, w).

    v = cos(th) ux + sin(th) uy,  w = (-sin(th) ux + cos(th) uy) / d.
    Returns ``[..., robot, 2]`` with (v [m/s], w [rad/s]).
    """
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    v = c * u[..., 0] + s * u[..., 1]
    w = (-s * u[..., 0] + c * u[..., 1]) / d
    return np.stack([v, w], axis=-1)


def saturate_wheels(vw: np.ndarray, robot: Robot) -> np.ndarray:
    """Clip each wheel's angular speed to +-wheel_speed_max (as the Robotarium does),
    then map back to (v, w).  (v, w) are never clipped separately."""
    r, half = robot.wheel_radius, robot.base_length / 2.0
    right = (vw[..., 0] + half * vw[..., 1]) / r
    left = (vw[..., 0] - half * vw[..., 1]) / r
    lim = robot.wheel_speed_max
    right, left = np.clip(right, -lim, lim), np.clip(left, -lim, lim)
    return np.stack([r * (right + left) / 2.0, r * (right - left) / (2.0 * half)], axis=-1)


def unicycle_step(pose: np.ndarray, vw: np.ndarray, dt: float) -> np.ndarray:
    """Forward Euler with the heading from before the step; heading wrapped to (-pi, pi]."""
    th = pose[..., 2]
    out = np.empty_like(pose)
    out[..., 0] = pose[..., 0] + dt * vw[..., 0] * np.cos(th)
    out[..., 1] = pose[..., 1] + dt * vw[..., 0] * np.sin(th)
    out[..., 2] = wrap_angle(th + dt * vw[..., 1])
    return out


def saturate_norm(u: np.ndarray, limit: float) -> np.ndarray:
    """sat(u): scale each robot's velocity so that its norm is at most ``limit`` (a copy)."""
    norm = np.linalg.norm(u, axis=-1, keepdims=True)
    scale = np.minimum(1.0, limit / np.maximum(norm, 1e-300))
    return u * scale


class BarrierQP(NamedTuple):
    """The barrier QP  min ||u - u_nom||^2  s.t.  A u <= b  (u flattened robot-major)."""

    A: np.ndarray  # [constraint, 2N]
    b: np.ndarray  # [constraint]


def barrier_constraints(p: np.ndarray, barrier: Barrier, arena: Arena) -> BarrierQP:
    """Pair constraints -2 (p_i - p_j).(u_i - u_j) <= gamma h_ij^3 with
    h_ij = ||p_i - p_j||^2 - R^2, and one constraint per robot per wall:
    n.u_i <= wall_gamma * h^3 with h the distance of p_i to the wall less wall_margin."""
    n = p.shape[0]
    ii, jj = np.triu_indices(n, k=1)
    diff = p[ii] - p[jj]  # [pair, 2]
    h = np.einsum("pk,pk->p", diff, diff) - barrier.safety_radius ** 2
    n_pair = len(ii)
    A = np.zeros((n_pair + 4 * n, 2 * n))
    rows = np.arange(n_pair)
    A[rows, 2 * ii] = -2.0 * diff[:, 0]
    A[rows, 2 * ii + 1] = -2.0 * diff[:, 1]
    A[rows, 2 * jj] = 2.0 * diff[:, 0]
    A[rows, 2 * jj + 1] = 2.0 * diff[:, 1]
    b_pair = barrier.gamma * h ** 3
    m = barrier.wall_margin
    robots = np.arange(n)
    # walls: +x, -x, +y, -y
    h_wall = np.stack([arena.x_max - m - p[:, 0], p[:, 0] - (arena.x_min + m),
                       arena.y_max - m - p[:, 1], p[:, 1] - (arena.y_min + m)])  # [wall, robot]
    base = n_pair
    A[base + robots, 2 * robots] = 1.0
    A[base + n + robots, 2 * robots] = -1.0
    A[base + 2 * n + robots, 2 * robots + 1] = 1.0
    A[base + 3 * n + robots, 2 * robots + 1] = -1.0
    b_wall = barrier.wall_gamma * h_wall.reshape(-1) ** 3
    return BarrierQP(A, np.concatenate([b_pair, b_wall]))


class BarrierResult(NamedTuple):
    u: np.ndarray  # [robot, 2] safe SI velocities
    status: int  # QP_OK or QP_INFEASIBLE (then u is the safe stop, all zeros)
    intervened: bool  # the certificate changed the nominal command


_EYE_CACHE: dict[int, np.ndarray] = {}


def barrier_filter(u_nom: np.ndarray, p: np.ndarray, barrier: Barrier, arena: Arena,
                   tol: float = 1e-7) -> BarrierResult:
    """Minimally modify ``u_nom`` so that the barrier constraints hold (exact QP, quadprog).

    The solver status is checked and the solution verified against the constraints;
    an infeasible QP (or a solution that violates them beyond ``tol``) yields the
    safe command: stop.  The inputs are not modified.
    """
    n = p.shape[0]
    qp = barrier_constraints(p, barrier, arena)
    a = np.ascontiguousarray(u_nom, dtype=float).reshape(-1)
    if np.all(qp.A @ a <= qp.b):
        return BarrierResult(u_nom.copy(), QP_OK, False)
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
