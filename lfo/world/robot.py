"""Robotarium-faithful robot model: unicycle kinematics, wheel limits, SI->unicycle
map and barrier certificates (docs/design.md section 2).

Conventions (axis glossary in :mod:`lfo`): ``pose`` is ``[..., robot, 3]`` with
``(x, y, theta)``; SI points and velocities are ``[..., robot, 2]``.  Every function
returns new arrays and never mutates its inputs.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
import quadprog

from ..config import Arena, Barrier, Robot

try:  # the engine's compiled kernels (numba); the Robotarium runtime carries no such module
    from . import kernels as _kernels
except ImportError:  # pragma: no cover - numba absent, or the exported runtime: numpy
    _kernels = None


def _compiled() -> bool:
    """Whether the batched paths run :mod:`lfo.world.kernels` (numba present and
    ``$LFO_ENGINE_KERNEL`` not "numpy"); both paths are tested equal bit for bit."""
    return _kernels is not None and _kernels.enabled()

#: Barrier QP status codes.
QP_OK, QP_INFEASIBLE = 0, 1
#: the barrier's certification tolerance (a solution may exceed a row by tol (1 + |b|))
CERTIFY_TOL = 1e-7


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
    fused (the heading's cosine and sine computed once).  The simulator's step.
    One team ([robot, 3]) is stepped on plain floats, where numpy's per-call cost
    would dominate; both paths are tested equal to the composed maps."""
    r, half, lim = robot.wheel_radius, robot.base_length / 2.0, robot.wheel_speed_max
    kw = half / (robot.projection_distance * r)
    step = robot.dt * r / 2.0
    turn = step / half
    if pose.ndim == 3 and len(pose) == 1:  # a batch of one team
        return drive(pose[0], u[0], robot)[None]
    if pose.ndim == 2:
        out = []
        for (x, y, th), (ux, uy) in zip(pose.tolist(), u.tolist()):
            c, s = math.cos(th), math.sin(th)
            v, w = (c * ux + s * uy) / r, (c * uy - s * ux) * kw  # wheel-speed units
            right, left = min(max(v + w, -lim), lim), min(max(v - w, -lim), lim)
            v = step * (right + left)  # dt * linear speed
            th = th + turn * (right - left)
            out.append((x + v * c, y + v * s, math.pi - (math.pi - th) % (2.0 * math.pi)))
        return np.array(out)
    if pose.ndim == 3 and _compiled():
        out = np.empty(pose.shape)
        _kernels.drive(np.ascontiguousarray(pose, float), np.ascontiguousarray(u, float), _drive_constants(robot), out)
        return out
    th = pose[..., 2]
    c, s = np.cos(th), np.sin(th)
    ux, uy = u[..., 0], u[..., 1]
    v = (c * ux + s * uy) / r  # wheel-speed units
    w = (c * uy - s * ux) * kw
    right = np.minimum(np.maximum(v + w, -lim), lim)
    left = np.minimum(np.maximum(v - w, -lim), lim)
    v = step * (right + left)  # dt * linear speed
    out = np.empty_like(pose)
    out[..., 0] = pose[..., 0] + v * c
    out[..., 1] = pose[..., 1] + v * s
    out[..., 2] = wrap_angle(th + turn * (right - left))
    return out


def project_to_wheels(u: np.ndarray, theta: np.ndarray, robot: Robot) -> np.ndarray:
    """The SI command closest to ``u`` (Euclidean, per robot) that both wheels realise
    within +-wheel_speed_max at headings ``theta``; commands already within the limits
    are returned as they are.

    In the robot's frame, (v, l) = (h.u, h_perp.u) with h the heading, the wheels'
    limits are the rhombus |v| + k |l| <= r * wheel_speed_max with k = base_length / 2d
    (max(|v + k l|, |v - k l|) = |v| + k |l|); the frame is orthonormal, so the
    projection onto the rhombus, done there in closed form, is the projection of u.
    It is what the barrier QP's wheel rows alone give (tested against a QP solver),
    and what :func:`barrier_filter` certifies whenever it satisfies the barrier rows."""
    c, s = np.cos(theta), np.sin(theta)
    k = robot.base_length / (2.0 * robot.projection_distance)
    cap = robot.wheel_radius * robot.wheel_speed_max
    v, lat = c * u[..., 0] + s * u[..., 1], c * u[..., 1] - s * u[..., 0]
    x, y = np.abs(v), np.abs(lat)
    outside = x + k * y > cap
    t = np.maximum(x + k * y - cap, 0.0) / (1.0 + k * k)
    a, b = x - t, y - k * t  # onto the edge a + k b = cap ...
    a, b = np.where(b < 0.0, cap, np.where(a < 0.0, 0.0, a)), np.where(b < 0.0, 0.0, np.where(a < 0.0, cap / k, b))
    a, b = np.copysign(a, v), np.copysign(b, lat)  # ... or its nearer vertex
    return np.where(outside[..., None], np.stack([c * a - s * b, s * a + c * b], -1), u)


def pair_alpha(h: np.ndarray, barrier: Barrier) -> np.ndarray:
    """The pair rows' extended class-K function: gamma h^3 for h >= 0, recovery_rate h below."""
    return np.where(h >= 0.0, barrier.gamma * h ** 3, barrier.recovery_rate * h)


def pair_alpha_slope(h: np.ndarray, barrier: Barrier) -> np.ndarray:
    """d alpha / d h of :func:`pair_alpha`: 3 gamma h^2 for h >= 0, recovery_rate below."""
    return np.where(h >= 0.0, 3.0 * barrier.gamma * h * h, barrier.recovery_rate)


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) of every pair i < j, in the pair rows' order."""
    lay = _layout(n)
    return lay.ii, lay.jj


class BarrierQP(NamedTuple):
    """The barrier QP  min ||u - u_nom||^2  s.t.  A u <= b  (u flattened robot-major)."""

    A: np.ndarray  # [constraint, 2N]
    b: np.ndarray  # [constraint]


class _Layout(NamedTuple):
    ii: np.ndarray  # [pair] first robot of each pair (i < j)
    jj: np.ndarray  # [pair] second robot
    rows: np.ndarray  # [pair] 0..pair-1
    unit_rows: np.ndarray  # [8N] row of each wall (wall-major) then wheel (robot-major) entry
    unit_robots: np.ndarray  # [8N] the robot whose u that entry multiplies


_LAYOUTS: dict[int, _Layout] = {}
_WALL_AXIS = np.array([0, 0, 1, 1])  # +x, -x, +y, -y
_WALL_SIGN = np.array([1.0, -1.0, 1.0, -1.0])
_WHEEL_H = np.array([1.0, -1.0, 1.0, -1.0])  # wheel rows: +right, -right, +left, -left
_WHEEL_P = np.array([1.0, -1.0, -1.0, 1.0])  # (right = h + k h_perp, left = h - k h_perp)


def _layout(n: int) -> _Layout:
    lay = _LAYOUTS.get(n)
    if lay is None:
        ii, jj = np.triu_indices(n, k=1)
        n_pair, r = len(ii), np.arange(n)
        rows = np.concatenate([n_pair + np.arange(4 * n),  # wall w, robot i: n_pair + w n + i
                               n_pair + 4 * n + np.arange(4 * n)])  # robot i, wheel row q: ... + 4 i + q
        robots = np.concatenate([np.tile(r, 4), np.repeat(r, 4)])
        lay = _LAYOUTS.setdefault(n, _Layout(ii, jj, np.arange(n_pair), rows, robots))
    return lay


@functools.lru_cache(maxsize=16)
def _wall_limits(barrier: Barrier, arena: Arena) -> np.ndarray:
    """Limits of the robot centres, the walls less wall_margin, in the wall order
    (+x, -x, +y, -y): [x_max - m, x_min + m, y_max - m, y_min + m]."""
    m = barrier.wall_margin
    return np.array([arena.x_max - m, arena.x_min + m, arena.y_max - m, arena.y_min + m])


def barrier_constraints(pose: np.ndarray, barrier: Barrier, arena: Arena, robot: Robot) -> BarrierQP:
    """The rows of the barrier QP at ``pose`` [robot, 3] (or a batch of teams
    [team, robot, 3], each team's rows bit for bit its own call's), in this order:

    - pairs, on the projected points p: -2 (p_i - p_j).(u_i - u_j) <= alpha(h_ij) with
      h_ij = ||p_i - p_j||^2 - R^2 and the class-K function alpha(h) = gamma h^3 for
      h >= 0, recovery_rate * h for h < 0.  The cubic alone pushes back almost nothing
      once h < 0 (at h = -0.016, about 1e-3 m/s), so a pair pressed against the barrier
      random-walked inside it under process noise (added after the barrier); the linear
      branch makes h return to 0 at ``recovery_rate`` (dh/dt >= -recovery_rate h);
    - walls, on the robot centres c_i (one per robot per wall, in the order +x, -x, +y,
      -y; 4N rows, wall-major): n.(dc_i/dt) <= wall_gamma * max(h, 0)^3 with h the
      distance of c_i to the wall less wall_margin.  The centre moves at
      dc_i/dt = v_i h_i = h_i h_i^T u_i, which is linear in u_i and is exactly the
      robot's forward-Euler step, so the row holds in discrete time too;
    - wheels (4N rows, robot-major): +-right_i and +-left_i <= wheel_speed_max (times
      wheel_radius, in m/s), linear in u_i at heading theta_i.  They make the certified
      command one the robot realises unclipped.

    The safe stop u = 0 satisfies the wall and wheel rows in every state (hence the
    max(h, 0): a centre pushed past its limit by process noise is held, not made
    infeasible), and the pair rows whenever the pairs are apart."""
    lead = pose.shape[:-2]
    n = pose.shape[-2]
    lay = _layout(n)
    d = robot.projection_distance
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    if pose.ndim == 3 and _compiled():  # a batch of teams: A, h and the gaps by one kernel
        n_pair = len(lay.ii)
        A, h, gaps = np.empty((len(pose), n_pair + 8 * n, 2 * n)), np.empty((len(pose), n_pair)), np.empty((len(pose), 4 * n))
        _kernels.barrier_rows(np.ascontiguousarray(pose, float), c, s, d, robot.base_length / (2.0 * d), lay.ii, lay.jj,
                              _wall_limits(barrier, arena), A, h, gaps)
        return BarrierQP(A, _row_bounds(h, gaps, barrier, robot))
    heading, perp = np.empty(lead + (n, 2)), np.empty(lead + (n, 2))
    heading[..., 0], heading[..., 1], perp[..., 0], perp[..., 1] = c, s, -s, c
    centre = pose[..., :2]
    p = centre + d * heading
    diff = p[..., lay.ii, :] - p[..., lay.jj, :]  # [..., pair, 2]
    n_pair = diff.shape[-2]
    A = np.zeros(lead + (n_pair + 8 * n, n, 2))
    A[..., lay.rows, lay.ii, :] = -2.0 * diff
    A[..., lay.rows, lay.jj, :] = 2.0 * diff
    unit = np.empty(lead + (8 * n, 2))
    # walls [wall, robot, 2]: sign * h_axis * h;  wheels [robot, row, 2]: +-(h +- k h_perp)
    h_axis = np.moveaxis(heading, -1, -2)[..., _WALL_AXIS, :]  # [..., wall, robot]
    unit[..., :4 * n, :] = ((_WALL_SIGN[:, None] * h_axis)[..., None] * heading[..., None, :, :]
                            ).reshape(lead + (4 * n, 2))
    k = robot.base_length / (2.0 * d)
    unit[..., 4 * n:, :] = (_WHEEL_H[:, None] * heading[..., :, None, :]
                            + (k * _WHEEL_P)[:, None] * perp[..., :, None, :]).reshape(lead + (4 * n, 2))
    A[..., lay.unit_rows, lay.unit_robots, :] = unit
    b = np.empty(lead + (n_pair + 8 * n,))
    b[..., :n_pair] = pair_alpha((diff * diff).sum(axis=-1) - barrier.safety_radius ** 2, barrier)
    c_axis = np.moveaxis(centre, -1, -2)[..., _WALL_AXIS, :]  # [..., wall, robot]
    gaps = _WALL_SIGN[:, None] * (_wall_limits(barrier, arena)[:, None] - c_axis)
    b[..., n_pair:n_pair + 4 * n] = barrier.wall_gamma * np.maximum(gaps.reshape(lead + (-1,)), 0.0) ** 3
    b[..., n_pair + 4 * n:] = robot.wheel_radius * robot.wheel_speed_max
    return BarrierQP(A.reshape(lead + (n_pair + 8 * n, 2 * n)), b)


def _row_bounds(h: np.ndarray, gaps: np.ndarray, barrier: Barrier, robot: Robot) -> np.ndarray:
    """b [team, row] of :func:`barrier_constraints` from the kernels' squared pair distances
    ``h`` [team, pair] and signed wall gaps [team, 4N]: numpy's class-K functions (its
    ``h ** 3``), the wheel rows' bound."""
    n_pair, n4 = h.shape[-1], gaps.shape[-1]
    b = np.empty((len(h), n_pair + 2 * n4))
    b[:, :n_pair] = pair_alpha(h - barrier.safety_radius ** 2, barrier)
    b[:, n_pair:n_pair + n4] = barrier.wall_gamma * np.maximum(gaps, 0.0) ** 3
    b[:, n_pair + n4:] = robot.wheel_radius * robot.wheel_speed_max
    return b


class BarrierResult(NamedTuple):
    u: np.ndarray  # [robot, 2] safe SI velocities, within the wheel limits
    status: int  # QP_OK or QP_INFEASIBLE (then u is the safe stop, all zeros)
    intervened: bool  # a pair or wall row changed the (wheel-projected) nominal command


_EYE_CACHE: dict[int, np.ndarray] = {}


def _projected_nominal(u: np.ndarray, pose: np.ndarray, barrier: Barrier, arena: Arena,
                       robot: Robot) -> tuple[list, bool]:
    """:func:`project_to_wheels` of ``u`` (as nested lists) and whether it satisfies the
    pair and wall rows of :func:`barrier_constraints` (the wheel rows it satisfies by
    construction), without building A.

    Plain floats: for one team's state this is several times faster than the same
    steps in numpy (whose per-call cost dominates at these sizes); tested equal to
    ``project_to_wheels`` and to those rows of ``A u <= b`` on random states."""
    X, d = pose.tolist(), robot.projection_distance
    k, cap = robot.base_length / (2.0 * d), robot.wheel_radius * robot.wheel_speed_max
    kk, wg = 1.0 + k * k, barrier.wall_gamma
    x1, x0, y1, y0 = _wall_limits(barrier, arena).tolist()
    P, U, safe = [], [], True
    for (x, y, th), (ux, uy) in zip(X, u.tolist()):
        c, s = math.cos(th), math.sin(th)
        v, lat = c * ux + s * uy, c * uy - s * ux
        ax, ay = abs(v), abs(lat)
        if ax + k * ay > cap:  # outside the wheels' rhombus: onto its edge or a vertex
            t = (ax + k * ay - cap) / kk
            ax, ay = ax - t, ay - k * t
            if ay < 0.0:
                ax, ay = cap, 0.0
            elif ax < 0.0:
                ax, ay = 0.0, cap / k
            v, lat = math.copysign(ax, v), math.copysign(ay, lat)
            ux, uy = c * v - s * lat, s * v + c * lat
        P.append((x + d * c, y + d * s))
        U.append([ux, uy])
        if safe:  # the centre's velocity v h against the wall it heads for: <= wg max(gap, 0)^3
            vx, vy = v * c, v * s
            gx = x1 - x if vx > 0.0 else x - x0
            gy = y1 - y if vy > 0.0 else y - y0
            safe = ((vx == 0.0 or (gx > 0.0 and abs(vx) <= wg * gx * gx * gx))
                    and (vy == 0.0 or (gy > 0.0 and abs(vy) <= wg * gy * gy * gy)))
    if not safe:
        return U, False
    n, g, kr, r2 = len(P), barrier.gamma, barrier.recovery_rate, barrier.safety_radius ** 2
    for i in range(n):
        (xi, yi), (ui, vi) = P[i], U[i]
        for j in range(i + 1, n):
            dx, dy = xi - P[j][0], yi - P[j][1]
            h = dx * dx + dy * dy - r2
            if -2.0 * (dx * (ui - U[j][0]) + dy * (vi - U[j][1])) > (g * h * h * h if h >= 0.0 else kr * h):
                return U, False
    return U, True


def barrier_filter(u_nom: np.ndarray, pose: np.ndarray, barrier: Barrier, arena: Arena,
                   robot: Robot, tol: float = CERTIFY_TOL) -> BarrierResult:
    """Minimally modify ``u_nom`` (SI velocities of the projected points) so that the
    barrier constraints hold at ``pose`` and the robot can realise the command (exact
    QP, quadprog).

    ``u_nom`` is first projected onto the wheel limits (:func:`project_to_wheels`); if
    that satisfies the pair and wall rows it is the QP's solution, otherwise the QP of
    :func:`barrier_constraints` is solved (objective still ||u - u_nom||^2).  The solver status is checked and
    the solution verified against every row; an infeasible QP (or a solution that
    violates a row beyond ``tol``) yields the safe command: stop.  The inputs are not
    modified.
    """
    projected, safe = _projected_nominal(u_nom, pose, barrier, arena, robot)
    if safe:  # then it is the QP's solution
        return BarrierResult(np.array(projected), QP_OK, False)
    return _solve_barrier_qp(u_nom, pose, barrier, arena, robot, tol)


def _solve_barrier_qp(u_nom: np.ndarray, pose: np.ndarray, barrier: Barrier, arena: Arena, robot: Robot,
                      tol: float, qp: BarrierQP | None = None) -> BarrierResult:
    """The exact QP of :func:`barrier_constraints` (``qp``: its rows, when the caller built
    them) for one team whose wheel-projected nominal command violates a pair or wall row
    (quadprog), checked against every row."""
    n = pose.shape[0]
    qp = barrier_constraints(pose, barrier, arena, robot) if qp is None else qp
    a = np.ascontiguousarray(u_nom, dtype=float).reshape(-1)
    G = _EYE_CACHE.get(n)
    if G is None:
        G = _EYE_CACHE.setdefault(n, np.eye(2 * n))
    try:
        # G = I is its own inverse Cholesky factor: passed as factorized (the same solution, bit
        # for bit, tested; quadprog skips the factorisation)
        sol = quadprog.solve_qp(G, a, -qp.A.T, -qp.b, 0, True)[0]
    except ValueError:  # quadprog: "constraints are inconsistent, no solution"
        return BarrierResult(np.zeros((n, 2)), QP_INFEASIBLE, True)
    if not _certified(qp.A, qp.b, sol, tol):
        return BarrierResult(np.zeros((n, 2)), QP_INFEASIBLE, True)
    return BarrierResult(sol.reshape(n, 2), QP_OK, True)


def _certified(A: np.ndarray, b: np.ndarray, sol: np.ndarray, tol: float) -> np.ndarray:
    """Whether the QP's solution ``sol`` [..., 2N] satisfies every row ``A sol <= b`` [...,
    row] to within ``tol`` (1 + |b|), over any leading team axes (one matrix-vector product
    per team, as for one team alone: tested)."""
    return np.all(np.matmul(A, sol[..., None])[..., 0] - b <= tol * (1.0 + np.abs(b)), axis=-1)


def projected_nominal_batch(u: np.ndarray, pose: np.ndarray, barrier: Barrier, arena: Arena,
                            robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_projected_nominal` over a batch of teams: ``u [team, robot, 2]`` and
    ``pose [team, robot, 3]`` -> (the wheel-projected command [team, robot, 2], whether it
    satisfies every pair and wall row [team]).  The compiled kernel
    (:func:`lfo.world.kernels.projected_nominal`: the one-team arithmetic, line for line) or,
    without it, :func:`_projected_nominal` team by team: bit for bit the same (tested)."""
    if _compiled():
        d = robot.projection_distance
        k, cap = robot.base_length / (2.0 * d), robot.wheel_radius * robot.wheel_speed_max
        x1, x0, y1, y0 = _wall_limits(barrier, arena).tolist()
        U, safe = np.empty(u.shape), np.empty(len(pose), bool)
        _kernels.projected_nominal(np.ascontiguousarray(u, float), np.ascontiguousarray(pose, float), k, cap,
                                   1.0 + k * k, barrier.wall_gamma, x1, x0, y1, y0, d, barrier.safety_radius ** 2,
                                   barrier.gamma, barrier.recovery_rate, U, safe)
        return U, safe
    teams = [_projected_nominal(u[t], pose[t], barrier, arena, robot) for t in range(len(pose))]
    return np.array([t[0] for t in teams], float).reshape(u.shape), np.array([t[1] for t in teams], bool)


class BatchBarrier(NamedTuple):
    u: np.ndarray  # [team, robot, 2] safe SI velocities
    intervened: np.ndarray  # [team] bool
    infeasible: np.ndarray  # [team] bool: the QP had no solution (that team stopped safely)


def barrier_filter_batch(u_nom: np.ndarray, pose: np.ndarray, barrier: Barrier, arena: Arena,
                         robot: Robot, tol: float = CERTIFY_TOL) -> BatchBarrier:
    """:func:`barrier_filter` for a batch of teams ``[team, robot, ...]``: the wheel
    projection and the row check vectorised over the teams, the exact QP only for the
    teams whose projected nominal command violates a row (:func:`_solve_barrier_qp`).  Each team's result
    is bit for bit the one-team call's (tested)."""
    if len(pose) == 1:  # one team: plain floats (numpy's per-call cost dominates at this size)
        res = barrier_filter(u_nom[0], pose[0], barrier, arena, robot, tol)
        return BatchBarrier(res.u[None], np.array([res.intervened]), np.array([res.status == QP_INFEASIBLE]))
    if _compiled():
        return _barrier_filter_compiled(u_nom, pose, barrier, arena, robot, tol)
    u, safe = projected_nominal_batch(u_nom, pose, barrier, arena, robot)
    intervened = ~safe
    infeasible = np.zeros(len(u), bool)
    unsafe = np.flatnonzero(intervened)
    if not len(unsafe):
        return BatchBarrier(u, intervened, infeasible)
    rows = barrier_constraints(pose[unsafe], barrier, arena, robot)  # every unsafe team's rows at once
    for i, t in enumerate(unsafe.tolist()):
        res = _solve_barrier_qp(u_nom[t], pose[t], barrier, arena, robot, tol, BarrierQP(rows.A[i], rows.b[i]))
        u[t], infeasible[t] = res.u, res.status == QP_INFEASIBLE
    return BatchBarrier(u, intervened, infeasible)


def _barrier_filter_compiled(u_nom: np.ndarray, pose: np.ndarray, barrier: Barrier, arena: Arena, robot: Robot,
                             tol: float, work: "BarrierWork | None" = None) -> BatchBarrier:
    """:func:`barrier_filter_batch` by the engine's kernels: the wheel projection, the row
    check and the rows of the teams that fail it in one call (:func:`lfo.world.kernels.barrier_check`),
    numpy's cubes of their class-K arguments, their bounds and QPs by the QP solver's own routine
    in one call (:func:`lfo.world.kernels.barrier_solve`), numpy's A sol, then the check of
    :func:`_solve_barrier_qp` (:func:`lfo.world.kernels.barrier_certify`).  The same bits as
    the team-by-team path (tested).  ``work``: buffers and constants kept across the steps of
    a batch (:class:`BarrierWork`; the result's arrays are then views of its buffers, valid
    until the next call)."""
    B, n = pose.shape[0], pose.shape[1]
    if work is None:
        work = BarrierWork(B, n, barrier, arena, robot)
    u, safe, unsafe, A, h, gaps = work.u[:B], work.safe[:B], work.unsafe, work.A, work.h, work.gaps
    u_nom = np.ascontiguousarray(u_nom, float)
    count = _kernels.barrier_check(u_nom, np.ascontiguousarray(pose, float), work.check, work.ii, work.jj, work.limits,
                                   u, safe, unsafe, A, h, gaps)
    infeasible = np.zeros(B, bool)
    if count:
        idx, A, h, gaps = unsafe[:count], A[:count], h[:count], gaps[:count]  # h - R^2, max(gaps, 0)
        if not _kernels.QP_AVAILABLE:  # a QP solver build whose routine the kernel does not know: team by team
            b = np.empty((count, A.shape[1]))
            b[:, :h.shape[1]] = pair_alpha(h, barrier)
            b[:, h.shape[1]:h.shape[1] + 4 * n] = barrier.wall_gamma * gaps ** 3
            b[:, h.shape[1] + 4 * n:] = robot.wheel_radius * robot.wheel_speed_max
            for i, t in enumerate(idx.tolist()):
                res = _solve_barrier_qp(u_nom[t], pose[t], barrier, arena, robot, tol, BarrierQP(A[i], b[i]))
                u[t], infeasible[t] = res.u, res.status == QP_INFEASIBLE
            return BatchBarrier(u, ~safe, infeasible)
        b, sol, status = work.b[:count], work.sol[:count], work.status[:count]
        # numpy's h ** 3 (its SIMD pow: no bit-equal compiled twin), on arrays shaped as before
        _kernels.barrier_solve(u_nom, idx, A, h, h ** 3, gaps ** 3, work.bounds, b, sol, status)
        _kernels.barrier_certify(np.matmul(A, sol[..., None])[..., 0], b, sol, status, idx, tol, u, infeasible)
    return BatchBarrier(u, ~safe, infeasible)


class BarrierWork:
    """What :func:`_barrier_filter_compiled` needs for batches of up to B teams of n robots:
    its kernels' constants and work buffers, built once (a mission engine's batch keeps one)."""

    def __init__(self, B: int, n: int, barrier: Barrier, arena: Arena, robot: Robot):
        lay = _layout(n)
        m = len(lay.ii) + 8 * n
        self.B, self.n, self.ii, self.jj = B, n, lay.ii, lay.jj
        self.check, self.limits = _check_constants(barrier, arena, robot), _wall_limits(barrier, arena)
        self.bounds = _bound_constants(barrier, robot)
        self.u, self.safe, self.unsafe = np.empty((B, n, 2)), np.empty(B, bool), np.empty(B, np.int64)
        self.A, self.h, self.gaps = np.empty((B, m, 2 * n)), np.empty((B, len(lay.ii))), np.empty((B, 4 * n))
        self.b, self.sol, self.status = np.empty((B, m)), np.empty((B, 2 * n)), np.empty(B, np.int32)


@functools.lru_cache(maxsize=16)
def _bound_constants(barrier: Barrier, robot: Robot) -> np.ndarray:
    """(gamma, recovery_rate, wall_gamma, r w_max): the rows' bounds as
    :func:`lfo.world.kernels.barrier_solve` reads them (one read-only array)."""
    out = np.array([barrier.gamma, barrier.recovery_rate, barrier.wall_gamma,
                    robot.wheel_radius * robot.wheel_speed_max])
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=16)
def _check_constants(barrier: Barrier, arena: Arena, robot: Robot) -> np.ndarray:
    """The scalars :func:`lfo.world.kernels.barrier_check` reads, in its order (those of
    :func:`projected_nominal_batch`): k, cap, 1 + k^2, wall_gamma, the wall limits, d, R^2,
    gamma, recovery_rate; one read-only array (one kernel argument, not twelve)."""
    d = robot.projection_distance
    k, cap = robot.base_length / (2.0 * d), robot.wheel_radius * robot.wheel_speed_max
    x1, x0, y1, y0 = _wall_limits(barrier, arena).tolist()
    out = np.array([k, cap, 1.0 + k * k, barrier.wall_gamma, x1, x0, y1, y0, d, barrier.safety_radius ** 2,
                    barrier.gamma, barrier.recovery_rate])
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=16)
def _drive_constants(robot: Robot) -> np.ndarray:
    """(r, kw, step, turn, lim) of :func:`drive`, for its kernel (one read-only array)."""
    r, half = robot.wheel_radius, robot.base_length / 2.0
    step = robot.dt * r / 2.0
    out = np.array([r, half / (robot.projection_distance * r), step, step / half, float(robot.wheel_speed_max)])
    out.flags.writeable = False
    return out
