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

import math
import os

import numba
import numpy as np

#: environment variable: "numpy" runs the engine without these kernels
KERNEL_ENV = "LFO_ENGINE_KERNEL"


def enabled() -> bool:
    """Whether the engine uses the compiled kernels (``$LFO_ENGINE_KERNEL`` not "numpy")."""
    value = os.environ.get(KERNEL_ENV, "").strip()
    if value not in ("", "numba", "numpy"):
        raise ValueError(f"${KERNEL_ENV} must be 'numba' or 'numpy', got {value!r}")
    return value != "numpy"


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
def drive(pose, u, r, kw, step, turn, lim, out):
    """:func:`lfo.world.robot.drive` into ``out`` [team, robot, 3] (its one-team float path)."""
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
