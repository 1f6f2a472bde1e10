"""Compiled kernels (numba) for the mission engine's per-team arithmetic over a batch: the
barrier's wheel projection and row check, and the unicycle step.

Each kernel is the one-team plain-float path of :mod:`lfo.world.robot` written as a loop
over the teams: the same floating-point operations in the same order (no fast-math, so no
contraction into fused multiply-adds; ``math.cos``/``math.sin`` are the C library's, as
numpy's and Python's are here), so each team's result is bit for bit the numpy path's
(tested on random states, ``tests/test_batch_engine.py``).  The one-team plain-float
functions of :mod:`lfo.world.robot` stay the reference and the path wherever numba is
absent (the exported Robotarium runtime does not carry this module) or
``$LFO_ENGINE_KERNEL=numpy`` (then team by team for the row check; numpy's batched
unicycle step).  Compiled once per machine into numba's
cache (``__pycache__`` beside this file, else numba's user-wide cache, else none: a
read-only install compiles in memory): machine code only, never results.
"""
from __future__ import annotations

import ctypes
import importlib.metadata
import math
import os

import llvmlite.binding
import numba
import numpy as np
import quadprog
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

#: environment variable: "numpy" runs the engine without these kernels
KERNEL_ENV = "LFO_ENGINE_KERNEL"


_pinned: list[bool] = []  # enabled()'s answer while a mission engine runs (pinned())


def enabled() -> bool:
    """Whether the engine uses the compiled kernels (``$LFO_ENGINE_KERNEL`` not "numpy");
    inside :func:`pinned`, the answer read when it was entered."""
    if _pinned:
        return _pinned[-1]
    value = os.environ.get(KERNEL_ENV, "").strip()
    if value not in ("", "numba", "numpy"):
        raise ValueError(f"${KERNEL_ENV} must be 'numba' or 'numpy', got {value!r}")
    return value != "numpy"


class pinned:
    """``with pinned():`` reads ``$LFO_ENGINE_KERNEL`` once and :func:`enabled` returns that
    answer until the block ends (the mission engine asks several times a step; reading the
    environment each time cost a few microseconds a step)."""

    def __enter__(self):
        _pinned.append(enabled())
        return self

    def __exit__(self, *exc):
        _pinned.pop()


def _jit(fn):
    """numba.njit with the on-disk cache where there is somewhere to write it; in a read-only
    install with no writable cache (numba: "no locator available") it compiles in memory."""
    try:
        return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
    except RuntimeError:
        return numba.njit(cache=False, nogil=True, error_model="numpy")(fn)


@_jit
def projected_nominal(u, pose, k, cap, kk, wg, x1, x0, y1, y0, d, r2, g, kr, U, safe):
    """:func:`lfo.world.robot.projected_nominal_batch` into ``U`` [team, robot, 2] and
    ``safe`` [team]: per team, each robot's command projected onto its wheel limits, then
    whether every wall and pair row holds (the one-team `_projected_nominal`, line for line)."""
    B, n = pose.shape[0], pose.shape[1]
    px, py = np.empty(n), np.empty(n)
    for b in range(B):
        ok = True
        for i in range(n):
            x, y, th = pose[b, i, 0], pose[b, i, 1], pose[b, i, 2]
            ux, uy = u[b, i, 0], u[b, i, 1]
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
            px[i], py[i] = x + d * c, y + d * s
            U[b, i, 0], U[b, i, 1] = ux, uy
            if ok:  # the centre's velocity v h against the wall it heads for
                vx, vy = v * c, v * s
                gx = x1 - x if vx > 0.0 else x - x0
                gy = y1 - y if vy > 0.0 else y - y0
                ok = ((vx == 0.0 or (gx > 0.0 and abs(vx) <= wg * gx * gx * gx))
                      and (vy == 0.0 or (gy > 0.0 and abs(vy) <= wg * gy * gy * gy)))
        if ok:
            for i in range(n):
                for j in range(i + 1, n):
                    dx, dy = px[i] - px[j], py[i] - py[j]
                    h = dx * dx + dy * dy - r2
                    rhs = g * h * h * h if h >= 0.0 else kr * h
                    if -2.0 * (dx * (U[b, i, 0] - U[b, j, 0]) + dy * (U[b, i, 1] - U[b, j, 1])) > rhs:
                        ok = False
                        break
                if not ok:
                    break
        safe[b] = ok


@_jit
def drive(pose, u, consts, out):
    """:func:`lfo.world.robot.drive` into ``out`` [team, robot, 3] (its one-team float path);
    ``consts`` = (r, kw, step, turn, lim), the scalars as one array (numba's dispatch types
    each scalar argument, at about a microsecond apiece)."""
    r, kw, step, turn, lim = consts[0], consts[1], consts[2], consts[3], consts[4]
    for b in range(pose.shape[0]):
        for i in range(pose.shape[1]):
            x, y, th = pose[b, i, 0], pose[b, i, 1], pose[b, i, 2]
            ux, uy = u[b, i, 0], u[b, i, 1]
            c, s = math.cos(th), math.sin(th)
            v, w = (c * ux + s * uy) / r, (c * uy - s * ux) * kw  # wheel-speed units
            right, left = min(max(v + w, -lim), lim), min(max(v - w, -lim), lim)
            v = step * (right + left)  # dt * linear speed
            th = th + turn * (right - left)
            out[b, i, 0], out[b, i, 1] = x + v * c, y + v * s
            out[b, i, 2] = math.pi - (math.pi - th) % (2.0 * math.pi)  # numba's % is Python's


@_jit
def drive_noisy(pose, u, consts, noise, rows, out):
    """:func:`drive`, then the process noise of each team's slot ``rows[b]`` added to the
    centres (``noise`` [slot, robot, 2]): what :class:`lfo.world.mission.ModelBackend`'s
    ``drive(...)`` then ``new[..., :2] += noise[rows]`` does, the same two roundings."""
    drive(pose, u, consts, out)
    for b in range(pose.shape[0]):
        r = rows[b]
        for i in range(pose.shape[1]):
            out[b, i, 0] = out[b, i, 0] + noise[r, i, 0]
            out[b, i, 1] = out[b, i, 1] + noise[r, i, 1]


# ------------------------------------------------------------------ the controllers' fields
#: the formation goal rules :func:`formation_fields` compiles (a library entry of another kind
#: is -1: its numpy field, team by team as before)
CIRCLE_GOAL, NEAREST_GOAL, STAR_GOAL, WEDGE_GOAL = 0, 1, 2, 3


@_jit
def _clip(vx, vy, limit):
    """:func:`lfo.world.controllers.base.clip_norm` of one vector: np.hypot is the C library's
    hypot, as numba's math.hypot is; np.minimum / np.maximum with NaN passed through."""
    n = math.hypot(vx, vy)
    n = n if not n < 1e-300 else 1e-300
    f = limit / n
    f = 1.0 if f >= 1.0 else f
    return vx * f, vy * f


@_jit
def formation_fields(p, e, j, rule, A, D2, kf, kg, consts, out, done):
    """sat(f_j(p; e)) of the built-in formations (docs/controllers.md) for a batch of teams:
    ``p`` [team, robot, 2], ``e`` [team, intruder, 2], ``j`` [team] the controller of each
    team; per controller c of the library ``rule[c]`` (a ``*_GOAL`` code, -1: not compiled),
    its graph ``A[c]``, squared template ``D2[c]`` and gains ``kf[c]``, ``kg[c]``.  Writes
    ``out`` [team, robot, 2] and ``done`` [team] (False: controller j's rule is -1, left to
    the caller); returns how many teams it left.  ``consts`` = (leader, si_speed_max, r_r^2, r_R^2, r_block).

    The numpy arithmetic of :class:`lfo.world.controllers.base.Formation`'s velocity, its
    goal rules (:mod:`lfo.world.controllers.blocking` for star and wedge) and ``clip_norm``,
    element by element in the same order: numpy's sums over an axis of 2 to 8 elements run
    from the first element in order, and ``x ** 2`` is ``x * x`` (tested bit for bit)."""
    B, n, m = p.shape[0], p.shape[1], e.shape[1]
    l, smax, r_r2, r_R2, r_block = int(consts[0]), consts[1], consts[2], consts[3], consts[4]
    ux, uy, d2 = np.empty(n), np.empty(n), np.empty(max(m, 1))
    left = 0
    for b in range(B):
        c = j[b]
        kind = rule[c]
        if kind < 0:
            done[b] = False
            left += 1
            continue
        done[b] = True
        for i in range(n):  # distance_velocity: u_i = k sum_q W_iq (p_q - p_i)
            sx, sy = 0.0, 0.0
            for q in range(n):
                dx, dy = p[b, q, 0] - p[b, i, 0], p[b, q, 1] - p[b, i, 1]
                w = A[c, i, q] * (dx * dx + dy * dy - D2[c, i, q])
                if q == 0:
                    sx, sy = w * dx, w * dy
                else:
                    sx += w * dx
                    sy += w * dy
            ux[i], uy[i] = kf[c] * sx, kf[c] * sy
        if kind == CIRCLE_GOAL:  # the leader steers the centroid to c_B
            sx, sy = p[b, 0, 0], p[b, 0, 1]
            for i in range(1, n):
                sx += p[b, i, 0]
                sy += p[b, i, 1]
            gx, gy = p[b, l, 0] - sx / n, p[b, l, 1] - sy / n
        elif m == 0:
            gx, gy = 0.0, 0.0
        else:
            for q in range(m):
                d2[q] = e[b, q, 0] * e[b, q, 0] + e[b, q, 1] * e[b, q, 1]
            if kind == NEAREST_GOAL:  # the intruder nearest to c_B (argmin: the first)
                best = 0
                for q in range(1, m):
                    if d2[q] < d2[best]:
                        best = q
                gx, gy = e[b, best, 0], e[b, best, 1]
            else:  # blocking_post: the intruders seen (farther than r_r; all if none is)
                any_far = False
                for q in range(m):
                    if d2[q] > r_r2:
                        any_far = True
                best, low = 0, np.inf
                for q in range(m):
                    seen = d2[q] > r_r2 or not any_far
                    v = d2[q] if seen else np.inf
                    if v < low:
                        best, low = q, v
                gx, gy = e[b, best, 0], e[b, best, 1]
                if kind == WEDGE_GOAL:  # the centroid of those within r_R, if any
                    count, sx, sy = 0, 0.0, 0.0
                    for q in range(m):
                        inside = (d2[q] > r_r2 or not any_far) and d2[q] <= r_R2
                        f = 1.0 if inside else 0.0
                        count += 1 if inside else 0
                        if q == 0:
                            sx, sy = e[b, q, 0] * f, e[b, q, 1] * f
                        else:
                            sx += e[b, q, 0] * f
                            sy += e[b, q, 1] * f
                    if count > 0:
                        gx, gy = sx / count, sy / count
                gx, gy = _clip(gx, gy, r_block)
        ux[l] += kg[c] * (gx - p[b, l, 0])
        uy[l] += kg[c] * (gy - p[b, l, 1])
        for i in range(n):
            out[b, i, 0], out[b, i, 1] = _clip(ux[i], uy[i], smax)
    return left


# ------------------------------------------------------------------------ the intruders
@_jit
def _split(x):
    """Dekker's split of x into a high half of 26 bits and the rest (exact)."""
    t = x * 134217729.0  # 2 ** 27 + 1
    hi = t - (t - x)
    return hi, x - hi


@_jit
def _exact_square(x):
    """(hi, lo) with hi = fl(x * x) and hi + lo = x * x exactly (Dekker's product)."""
    hi = x * x
    xh, xl = _split(x)
    return hi, ((xh * xh - hi) + 2.0 * xh * xl) + xl * xl


@_jit
def py_hypot(x, y):
    """Python's ``math.hypot(x, y)`` for finite x, y, bit for bit (tested): CPython's
    vector norm (lossless scaling by a power of two, exact squares, compensated sums and
    one differential correction of the square root), not the C library's hypot that numpy
    and numba call.  The intruders' distances are Python's (docs/architecture.md)."""
    ax, ay = abs(x), abs(y)
    big = ax if ax > ay else ay
    if big == 0.0 or math.isinf(big):
        return big
    if math.isnan(x) or math.isnan(y):
        return np.nan
    mant, e = math.frexp(big)
    if e < -1023:  # pragma: no cover - subnormal coordinates
        return 2.2250738585072014e-308 * py_hypot(x / 2.2250738585072014e-308, y / 2.2250738585072014e-308)
    scale = math.ldexp(1.0, -e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (ax, ay):
        hi, lo = _exact_square(v * scale)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _exact_square(h)
    hi, lo = -hi, -lo
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    h += (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return h / scale


@_jit
def intruder_moves(pos, mode, target, centres, consts, new_pos, new_mode, outcome, draw):
    """The moves of :func:`lfo.world.intruders.step_intruders_batch` (its numpy arithmetic
    element by element, Python's hypot): ``pos``, ``target`` [mission, intruder, 2], ``mode``
    [mission, intruder], ``centres`` [mission, robot, 2] -> ``new_pos``, ``new_mode`` (without
    the new waypoints), ``outcome`` (THWARTED 0, BREACHED 1, else -1) and ``draw`` (a
    loiter or retreat waypoint reached: a new loiter waypoint is due); returns how many
    intruders need a new waypoint (an outcome or a draw).  ``consts`` = (the loiter, retreat
    and attack steps, capture_radius^2, r_B)."""
    d_loiter, d_retreat, d_attack, cap2, r_B = consts[0], consts[1], consts[2], consts[3], consts[4]
    B, M, n = pos.shape[0], pos.shape[1], centres.shape[1]
    due = 0
    for b in range(B):
        for q in range(M):
            md = mode[b, q]
            attack = md == 1
            gx = 0.0 if attack else target[b, q, 0]
            gy = 0.0 if attack else target[b, q, 1]
            dist = d_loiter if md == 0 else (d_retreat if md == 2 else d_attack)
            x, y = pos[b, q, 0], pos[b, q, 1]
            dx, dy = gx - x, gy - y
            h = py_hypot(dx, dy)
            reached = h <= dist
            if reached:
                nx, ny = gx, gy
            else:
                f = dist / h
                nx, ny = x + dx * f, y + dy * f
            new_pos[b, q, 0], new_pos[b, q, 1] = nx, ny
            new_mode[b, q] = 0 if (reached and md == 2) else md
            draw[b, q] = reached and not attack
            outcome[b, q] = -1
            if attack:
                for r in range(n):
                    ex, ey = centres[b, r, 0] - nx, centres[b, r, 1] - ny
                    if ex * ex + ey * ey <= cap2:  # within eps_d: a closed disc
                        outcome[b, q] = 0
                        break
                if outcome[b, q] < 0 and py_hypot(nx, ny) <= r_B:
                    outcome[b, q] = 1
                if outcome[b, q] >= 0:
                    new_mode[b, q] = 2
            due += 1 if (draw[b, q] or outcome[b, q] >= 0) else 0
    return due


# ------------------------------------------------------------------------ the barrier's rows
@_jit
def barrier_rows(pose, c, s, d, k, ii, jj, limits, A, h, gaps):
    """The arithmetic of :func:`lfo.world.robot.barrier_constraints` for a batch of teams
    but its class-K functions (numpy's ``h ** 3`` is kept, docs/architecture.md): ``pose``
    [team, robot, 3] and its headings' ``c``, ``s`` (numpy's cos and sin) -> ``A`` [team,
    row, 2N] (pairs, walls wall-major, wheels robot-major), each pair's ``h`` [team, pair]
    (||p_i - p_j||^2, less R^2 by the caller) and each wall's signed gap [team, 4N]
    (wall-major: +x, -x, +y, -y), each entry the numpy path's operations in order."""
    B, n = pose.shape[0], pose.shape[1]
    n_pair = ii.shape[0]
    px, py = np.empty(n), np.empty(n)
    for b in range(B):
        A[b] = 0.0
        for i in range(n):
            px[i], py[i] = pose[b, i, 0] + d * c[b, i], pose[b, i, 1] + d * s[b, i]
        for r in range(n_pair):
            i, j = ii[r], jj[r]
            dx, dy = px[i] - px[j], py[i] - py[j]
            A[b, r, 2 * i], A[b, r, 2 * i + 1] = -2.0 * dx, -2.0 * dy
            A[b, r, 2 * j], A[b, r, 2 * j + 1] = 2.0 * dx, 2.0 * dy
            h[b, r] = dx * dx + dy * dy
        for w in range(4):  # walls: sign * h_axis * heading on the centre; gap = sign * (limit - centre)
            sign = 1.0 if w % 2 == 0 else -1.0
            for i in range(n):
                ha = sign * (c[b, i] if w < 2 else s[b, i])
                r = n_pair + w * n + i
                A[b, r, 2 * i], A[b, r, 2 * i + 1] = ha * c[b, i], ha * s[b, i]
                gaps[b, w * n + i] = sign * (limits[w] - pose[b, i, w // 2])
        for i in range(n):  # wheels: +-right, +-left; right = h + k h_perp, left = h - k h_perp
            for q in range(4):
                wh = 1.0 if q % 2 == 0 else -1.0
                wp = k * (1.0 if q == 0 or q == 3 else -1.0)
                r = n_pair + 4 * n + 4 * i + q
                A[b, r, 2 * i] = wh * c[b, i] + wp * -s[b, i]
                A[b, r, 2 * i + 1] = wh * s[b, i] + wp * c[b, i]


# ------------------------------------------------------------------------ the barrier's QP
#: quadprog's solver routine, the one its ``solve_qp`` calls, by the address of its exported
#: symbol (registered under this name for the compiled code, so the cached kernel finds it)
_QPGEN2 = "lfo_quadprog_qpgen2"


def _qpgen2_address() -> int | None:
    """The address of quadprog's ``qpgen2_``, or None: no such symbol, or a quadprog outside
    the versions whose signature is the one declared below (0.1.10 to 0.1.x)."""
    try:
        version = tuple(int(x) for x in importlib.metadata.version("quadprog").split(".")[:3])
        if not (0, 1, 10) <= version < (0, 2):
            return None
        return ctypes.cast(ctypes.CDLL(quadprog.__file__).qpgen2_, ctypes.c_void_p).value
    except (AttributeError, OSError, ValueError, importlib.metadata.PackageNotFoundError):
        return None


#: whether :func:`barrier_qps` may be called (else the engine calls ``solve_qp`` team by team)
QP_AVAILABLE = _qpgen2_address() is not None
if QP_AVAILABLE:
    llvmlite.binding.add_symbol(_QPGEN2, _qpgen2_address())
# int qpgen2_(G, av, n, xv, lagr, obj, C, bv, q, meq, iact, nact, iter, work, factorized)
_qpgen2 = types.ExternalFunction(_QPGEN2, types.int32(
    types.voidptr, types.voidptr, types.int32, types.voidptr, types.voidptr, types.voidptr, types.voidptr,
    types.voidptr, types.int32, types.int32, types.voidptr, types.voidptr, types.voidptr, types.voidptr,
    types.int32))


@intrinsic
def _data(typingctx, arr):
    """The address of a contiguous array's first element, as a C pointer."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(context.make_array(arr)(context, builder, args[0]).data, cgutils.voidptr_t)
    return types.voidptr(arr), codegen


@_jit
def barrier_qps(u_nom, A, b, sol, status):
    """quadprog's exact barrier QP (docs/design.md section 2) for a batch of teams: per team t,
    min ||u - u_nom[t]||^2 s.t. A[t] u <= b[t] (u flattened robot-major) into ``sol`` [team,
    2N], quadprog's return code into ``status`` [team] (0: solved, 1: infeasible).

    What ``quadprog.solve_qp(I, u_nom, -A.T, -b, 0, True)`` does, without its Python wrapper:
    the same routine of the same library on the same inputs (G = I passed as its own inverse
    Cholesky factor, its copies of a and of the constraints negated, zeroed outputs and work
    space), so the same bits (tested against ``solve_qp``)."""
    T, m, n = A.shape[0], A.shape[1], A.shape[2]
    r = min(n, m)
    G, av, xv, C, bv = np.empty((n, n)), np.empty(n), np.empty(n), np.empty((m, n)), np.empty(m)
    lagr, obj, work = np.empty(m), np.empty(1), np.empty(2 * n + 2 * m + r * (r + 5) // 2)
    iact, nact, iters = np.empty(m, np.int32), np.empty(1, np.int32), np.empty(2, np.int32)
    for t in range(T):  # plain loops (array-slice assignments compile several times slower)
        for i in range(n):
            for q in range(n):
                G[i, q] = 1.0 if i == q else 0.0
            av[i], xv[i] = u_nom[t, i // 2, i % 2], 0.0
        for q in range(m):
            bv[q], lagr[q], iact[q] = -b[t, q], 0.0, 0
            for i in range(n):
                C[q, i] = -A[t, q, i]  # column q of the (n, m) Fortran-order constraint matrix
        for i in range(work.shape[0]):
            work[i] = 0.0
        obj[0], nact[0], iters[0], iters[1] = 0.0, 0, 0, 0
        status[t] = _qpgen2(_data(G), _data(av), n, _data(xv), _data(lagr), _data(obj), _data(C), _data(bv), m, 0,
                            _data(iact), _data(nact), _data(iters), _data(work), 1)
        for i in range(n):
            sol[t, i] = xv[i]


# ------------------------------------------------------------------------------ the expert
@_jit
def expert_codes(p, e, consts, table, out):
    """F's choice (:func:`lfo.world.expert.expert_policy`, docs/design.md section 4) for a
    batch of states ``p`` [state, robot, 2], ``e`` [state, intruder, 2] into ``out`` [state]:
    its counts of the intruders within r_r and in (r_r, r_R], its gathered test (every
    squared norm x*x + y*y, as numpy's ``(p ** 2).sum(-1)``) and its lookup ``table``;
    ``consts`` = (r_r^2, r_R^2, r_gather^2)."""
    r_r2, r_R2, r_gather2 = consts[0], consts[1], consts[2]
    for b in range(p.shape[0]):
        inner = band = 0
        for q in range(e.shape[1]):
            d2 = e[b, q, 0] * e[b, q, 0] + e[b, q, 1] * e[b, q, 1]
            if d2 <= r_r2:
                inner += 1
            elif d2 <= r_R2:
                band += 1
        together = 1
        for i in range(p.shape[1]):
            if not p[b, i, 0] * p[b, i, 0] + p[b, i, 1] * p[b, i, 1] <= r_gather2:
                together = 0
                break
        out[b] = table[6 * min(inner, 2) + 2 * min(band, 2) + together]


@_jit
def barrier_check(u, pose, consts, ii, jj, limits, U, safe, unsafe, A, h, gaps):
    """:func:`projected_nominal` (the wheel projection into ``U``, the row check into ``safe``),
    then :func:`barrier_rows` of the teams that fail it, compacted: their indices into
    ``unsafe``, their rows into ``A``, ``h`` (less R^2: the argument of the pair rows'
    class-K function) and ``gaps`` (max(gap, 0): the wall rows') [0:count] (the headings'
    cosines and sines by ``math.cos``/``math.sin``, the C library's, as numpy's are: tested).
    Returns count.  ``consts``: :func:`projected_nominal`'s scalars in its order (k, cap,
    kk, wg, x1, x0, y1, y0, d, r2, g, kr)."""
    k, d = consts[0], consts[8]
    projected_nominal(u, pose, k, consts[1], consts[2], consts[3], consts[4], consts[5], consts[6], consts[7], d,
                      consts[9], consts[10], consts[11], U, safe)
    count = 0
    for b in range(pose.shape[0]):
        if not safe[b]:
            unsafe[count] = b
            count += 1
    if count:
        n = pose.shape[1]
        sub, c, s = np.empty((count, n, 3)), np.empty((count, n)), np.empty((count, n))
        for t in range(count):
            for i in range(n):
                sub[t, i, 0], sub[t, i, 1], sub[t, i, 2] = pose[unsafe[t], i, 0], pose[unsafe[t], i, 1], pose[unsafe[t], i, 2]
                c[t, i], s[t, i] = math.cos(sub[t, i, 2]), math.sin(sub[t, i, 2])
        barrier_rows(sub, c, s, d, k, ii, jj, limits, A[:count], h[:count], gaps[:count])
        r2 = consts[9]
        for t in range(count):  # numpy's h - R^2 and np.maximum(gaps, 0.0) (a NaN kept, -0.0 -> +0.0)
            for q in range(h.shape[1]):
                h[t, q] = h[t, q] - r2
            for q in range(gaps.shape[1]):
                g = gaps[t, q]
                gaps[t, q] = g if (g > 0.0 or g != g) else 0.0
    return count


@_jit
def barrier_solve(u_nom, unsafe, A, h, cube_h, cube_gap, consts, b, sol, status):
    """The QPs of the ``unsafe`` teams (:func:`barrier_check`'s order and rows, ``h`` and its
    ``cube_h`` = numpy's ``h ** 3``, ``cube_gap`` numpy's ``max(gap, 0) ** 3``): their bounds
    ``b`` as :func:`lfo.world.robot.pair_alpha` and :func:`lfo.world.robot.barrier_constraints`
    make them (gamma h^3 for h >= 0, recovery_rate h below; wall_gamma max(gap, 0)^3; the
    wheels' r w_max), then :func:`barrier_qps` on ``u_nom[unsafe]``.  ``consts`` = (gamma,
    recovery_rate, wall_gamma, r w_max)."""
    T, n_pair, n_gap = A.shape[0], h.shape[1], cube_gap.shape[1]
    g, kr, wg, wheel = consts[0], consts[1], consts[2], consts[3]
    sub = np.empty((T, u_nom.shape[1], 2))
    for t in range(T):
        for q in range(n_pair):
            b[t, q] = g * cube_h[t, q] if h[t, q] >= 0.0 else kr * h[t, q]
        for q in range(n_gap):
            b[t, n_pair + q] = wg * cube_gap[t, q]
        for q in range(n_pair + n_gap, b.shape[1]):
            b[t, q] = wheel
        for i in range(u_nom.shape[1]):
            sub[t, i, 0], sub[t, i, 1] = u_nom[unsafe[t], i, 0], u_nom[unsafe[t], i, 1]
    barrier_qps(sub, A, b, sol, status)


@_jit
def barrier_certify(lhs, b, sol, status, unsafe, tol, u, infeasible):
    """:func:`lfo.world.robot._certified` on numpy's ``lhs`` = A sol: team t's solution is
    kept (into ``u[unsafe[t]]``) if its QP was solved and every row has lhs - b <= tol (1 + |b|),
    else the safe stop (zeros) and ``infeasible[unsafe[t]]``."""
    for t in range(lhs.shape[0]):
        ok = status[t] == 0
        for q in range(lhs.shape[1]):
            if not lhs[t, q] - b[t, q] <= tol * (1.0 + abs(b[t, q])):
                ok = False
        for i in range(u.shape[1]):
            u[unsafe[t], i, 0] = sol[t, 2 * i] if ok else 0.0
            u[unsafe[t], i, 1] = sol[t, 2 * i + 1] if ok else 0.0
        infeasible[unsafe[t]] = not ok


# ---------------------------------------------------------------------------- the observation
@_jit
def observe(pose, pos, noise_e, noise_imitator, noise_z, rows, consts, p, e_act, e_hat, z):
    """One step's views for a batch (docs/design.md section 5): the SI points ``p`` of
    ``pose`` [row, robot, 3] (:func:`lfo.world.robot.projected_points`: centre + d (cos, sin)),
    ``e_act`` = the intruders ``pos`` + their noise, ``e_hat`` the same with the imitator's
    own draw (when ``own_view``), ``z`` = p + its noise; the noise blocks hold every mission
    of the batch, ``rows`` the slots of these; ``consts`` = (d, own_view as 1.0 or 0.0)."""
    d, own_view = consts[0], consts[1] != 0.0
    for b in range(pose.shape[0]):
        r = rows[b]
        for i in range(pose.shape[1]):
            px, py = pose[b, i, 0] + d * math.cos(pose[b, i, 2]), pose[b, i, 1] + d * math.sin(pose[b, i, 2])
            p[b, i, 0], p[b, i, 1] = px, py
            z[b, i, 0], z[b, i, 1] = px + noise_z[r, i, 0], py + noise_z[r, i, 1]
        for q in range(pos.shape[1]):
            for a in range(2):
                e_act[b, q, a] = pos[b, q, a] + noise_e[r, q, a]
                if own_view:
                    e_hat[b, q, a] = pos[b, q, a] + noise_imitator[r, q, a]
