"""The IMM step fused into compiled kernels (numba), beside the plain numpy path of
:mod:`lfo.inference.imm` and :mod:`lfo.inference.safety`, which stays the reference and
the fallback (docs/inference.md, "The fused IMM step").

The same algebra, written per episode and mode as loops over the 10 states instead of
batched numpy calls (a step of 25 episodes x 5 modes costs numpy several hundred calls
of a few microseconds each, on arrays of 10 x 10):

* :func:`mix`: the log-domain mixing and the mixture moments (IMM step 1);
* :func:`update`: per mode, the safety filter (the pair rows' QP, solved by the same
  dual active-set method with the same pivot rules and tolerances as
  :func:`lfo.inference.safety.project`, and its Jacobian on the final active set), the
  EKF prediction, the update (Cholesky; the covariance as P^- - V^T V, V = L^-1 P^-,
  which the numpy path's Joseph form equals for the optimal gain) and the
  log-likelihood; then the mode probabilities and the combined estimate (steps 2-4);
* :func:`builtin_bank`: sat(f_j) and its Jacobian for the built-in controllers (their
  fields compiled from their parameters); a library with any other controller (a
  user's module, a subclass that overrides a field) keeps the numpy ``Library.bank``
  and the compiled filter algebra around it (:func:`compiled_bank_spec` decides).

The results equal the numpy path's to rounding (sums in another order; tested to
1e-12 on real missions and against filterpy), not byte for byte.  The kernels are
deterministic (no threads, no fast-math) and compiled once per machine into numba's
cache (``__pycache__`` beside this file, or numba's user-wide cache where that is not
writable; ``NUMBA_CACHE_DIR`` moves it): the cache holds machine code only, never
results.

Which path runs: ``kernel`` arguments of :func:`lfo.inference.imm.imm_filter` and
:func:`lfo.inference.imm.label_sequence` ("fused" or "numpy"), default from
``$LFO_IMM_KERNEL`` (same values), else "fused" when numba is importable.
"""
from __future__ import annotations

import math
import os
import weakref
from typing import NamedTuple

import numpy as np

try:  # numba is a dependency, but the numpy path must work without it
    import numba
except ImportError:  # pragma: no cover - exercised by LFO_IMM_KERNEL=numpy in the tests
    numba = None

#: environment variable choosing the IMM's kernels: "fused" or "numpy"
KERNEL_ENV = "LFO_IMM_KERNEL"
KERNELS = ("fused", "numpy")

LOG_2PI = float(np.log(2.0 * np.pi))
SOLVED, INFEASIBLE, NOT_CONVERGED = 0, 1, 2
FILTER_UNTOUCHED = -1


def available() -> bool:
    return numba is not None


def resolve_kernel(kernel: str | None) -> str:
    """The kernel to run: the argument, else ``$LFO_IMM_KERNEL``, else fused if numba is
    importable.  Asking for "fused" without numba is an error, not a silent fallback."""
    k = kernel if kernel is not None else (os.environ.get(KERNEL_ENV, "").strip() or None)
    if k is None:
        return "fused" if available() else "numpy"
    if k not in KERNELS:
        raise ValueError(f"IMM kernel must be one of {KERNELS}, got {k!r} (argument or ${KERNEL_ENV})")
    if k == "fused" and not available():
        raise ValueError(f"the fused IMM kernel needs numba (pip install numba), or set {KERNEL_ENV}=numpy")
    return k


def _jit(fn=None, *, inline: bool = False):
    """numba.njit with the on-disk cache where there is somewhere to write it; in a read-only
    install with no writable cache (numba: "no locator available") it compiles in memory.
    ``inline``: inlined into its callers by numba (no library of its own, which each
    caller's compilation would link in and optimise again: compile time)."""
    if fn is None:
        return lambda f: _jit(f, inline=inline)
    if numba is None:
        return fn
    opts = dict(nogil=True, error_model="numpy", inline="always" if inline else "never")
    try:
        return numba.njit(cache=True, **opts)(fn)
    except RuntimeError:
        return numba.njit(cache=False, **opts)(fn)


# ------------------------------------------------------------------ row operations
def _row_op(subtract: bool):
    """``op(dims, y, x, f)``: y[:n] = y[:n] + f * x[:n] (``subtract``: y[:n] - f * x[:n]),
    n = len(dims), on 1-d contiguous float64 arrays (a row of a C array: ``T[a]``) of at
    least n elements: one multiply and one add (subtract) per element, each rounded, as
    ``y[c] += f * x[c]`` in a loop computes them (no fused multiply-add: the same bits),
    but as one n-wide vector operation.  numba cannot vectorise those loops itself: with n
    a compile-time constant it unrolls them, and it cannot prove that y and x do not
    overlap, so every element is loaded, computed and stored in turn (scalar code)."""
    if numba is None:
        def op(dims, y, x, f):  # pragma: no cover - the kernels run only with numba
            n = len(dims)
            y[:n] = y[:n] - f * x[:n] if subtract else y[:n] + f * x[:n]
        return op
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic

    @intrinsic
    def op(typingctx, dims, y, x, f):
        vec = types.Array(types.float64, 1, "C")
        if not (isinstance(dims, types.UniTuple) and y == vec and x in (vec, vec.copy(readonly=True))
                and isinstance(f, types.Float)):
            return None
        n = dims.count

        def codegen(context, builder, sig, args):
            ya = context.make_array(sig.args[1])(context, builder, args[1])
            xa = context.make_array(sig.args[2])(context, builder, args[2])
            vt = ir.VectorType(ir.DoubleType(), n)
            yp, xp = builder.bitcast(ya.data, vt.as_pointer()), builder.bitcast(xa.data, vt.as_pointer())
            fv = context.cast(builder, args[3], sig.args[3], types.float64)
            splat = builder.insert_element(ir.Constant(vt, ir.Undefined), fv, ir.Constant(ir.IntType(32), 0))
            splat = builder.shuffle_vector(splat, ir.Constant(vt, ir.Undefined),
                                           ir.Constant(ir.VectorType(ir.IntType(32), n), [0] * n))
            prod = builder.fmul(splat, builder.load(xp, align=8))
            yv = builder.load(yp, align=8)
            builder.store(builder.fsub(yv, prod) if subtract else builder.fadd(yv, prod), yp, align=8)
            return context.get_dummy_value()
        return types.void(dims, y, x, f), codegen
    return op


#: y[:n] += f * x[:n] and y[:n] -= f * x[:n], one vector operation each (:func:`_row_op`)
_axpy, _axmy = _row_op(False), _row_op(True)
#: the dims of a one-column right-hand side (:func:`_solve_rows` in the projection's solve)
_ONE_COLUMN = (0,)


# ------------------------------------------------------------------- small algebra
@_jit
def _solve_rows(dims, G, R, k):
    """Solve G[:k, :k] X = R[:k, :n], n = len(dims), by Gaussian elimination with partial
    pivoting (G and R overwritten, X left in R), each row update as one vector operation
    (:func:`_axmy`: the same roundings as element by element)."""
    n = len(dims)
    for c in range(k):
        piv, best = c, abs(G[c, c])
        for r in range(c + 1, k):
            if abs(G[r, c]) > best:
                piv, best = r, abs(G[r, c])
        if piv != c:
            for q in range(k):
                G[c, q], G[piv, q] = G[piv, q], G[c, q]
            for q in range(n):
                R[c, q], R[piv, q] = R[piv, q], R[c, q]
        d = G[c, c]
        for r in range(c + 1, k):
            f = G[r, c] / d
            if f != 0.0:
                for q in range(c + 1, k):
                    G[r, q] -= f * G[c, q]
                _axmy(dims, R[r], R[c], f)
    for c in range(k - 1, -1, -1):
        d = G[c, c]
        Rc = R[c]
        for r in range(c + 1, k):
            _axmy(dims, Rc, R[r], G[c, r])
        for q in range(n):
            Rc[q] = Rc[q] / d


@_jit
def _violations(dims, A, b, u, out):
    m, n = A.shape[0], len(dims)
    for p in range(m):
        s = 0.0
        for q in range(n):
            s += A[p, q] * u[q]
        out[p] = (s - b[p]) / (1.0 + abs(b[p]))


# ------------------------------------------------------------------ safety filter
@_jit
def _pair_rows(x, ii, jj, gamma, recovery, r2, A, b, diff, slope):
    """The pair rows at the stacked SI points x [2N] (lfo.inference.safety.pair_rows)."""
    m = ii.shape[0]
    for i0 in range(A.shape[0]):
        for i1 in range(A.shape[1]):
            A[i0, i1] = 0.0
    for p in range(m):
        i, j = ii[p], jj[p]
        dx, dy = x[2 * i] - x[2 * j], x[2 * i + 1] - x[2 * j + 1]
        diff[p, 0], diff[p, 1] = dx, dy
        h = (dx * dx + dy * dy) - r2
        if h >= 0.0:
            b[p] = gamma * h ** 3.0
            slope[p] = 3.0 * gamma * h * h
        else:
            b[p] = recovery * h
            slope[p] = recovery
        A[p, 2 * i], A[p, 2 * i + 1] = -2.0 * dx, -2.0 * dy
        A[p, 2 * j], A[p, 2 * j + 1] = 2.0 * dx, 2.0 * dy


@_jit
def _select(dims, A, b, u, W, s):
    """The most violated inactive row (scaled), or -1 if none breaks by more than 1e-12."""
    _violations(dims, A, b, u, s)
    best, worst = -np.inf, -1
    for p in range(A.shape[0]):
        if not W[p] and s[p] > best:
            best, worst = s[p], p
    return worst if best > 1e-12 else -1


@_jit
def _active_gram(dims, A, W, act, G):
    """The active rows ``act[:k]`` (those of ``W``, in order) and their Gram matrix
    ``G[:k, :k] = A_act A_act^T``; returns k."""
    k = 0
    for p in range(A.shape[0]):
        if W[p]:
            act[k] = p
            k += 1
    for c in range(k):
        pc = act[c]
        for d in range(k):
            pd, acc = act[d], 0.0
            for q in range(len(dims)):
                acc += A[pc, q] * A[pd, q]
            G[c, d] = acc
    return k


@_jit
def _project(dims, u0, A, b, u, lam, W, work, act, G, R):
    """min ||u - u0||^2 s.t. A u <= b for one problem: lfo.inference.safety.project's
    method, pivot rules and tolerances (u, lam, W written; returns the status).
    work [3, max(m, n)], act [m], G [m, m], R [m, 1]: scratch."""
    m, n = A.shape[0], len(dims)
    s, r, z = work[0], work[1], work[2]
    for q in range(n):
        u[q] = u0[q]
    for i0 in range(lam.shape[0]):
        lam[i0] = 0.0
    for i0 in range(W.shape[0]):
        W[i0] = False
    pending, status = -1, -1
    for _ in range(4 * m + 8):
        if pending < 0:
            pending = _select(dims, A, b, u, W, s)
            if pending < 0:
                status = SOLVED
                break
        # r = (A_W A_W^T)^-1 A_W a_p on the active rows, 0 elsewhere; z = a_p - A_W^T r
        for p in range(m):
            r[p] = 0.0
        k = _active_gram(dims, A, W, act, G)
        for c in range(k):
            pc, acc = act[c], 0.0
            for q in range(n):
                acc += A[pc, q] * A[pending, q]
            R[c, 0] = acc
        if k:
            _solve_rows(_ONE_COLUMN, G, R, k)
        for c in range(k):
            r[act[c]] = R[c, 0]
        zz, aa, sp = 0.0, 0.0, 0.0
        for q in range(n):
            acc = A[pending, q]
            for c in range(k):
                acc -= A[act[c], q] * r[act[c]]
            z[q] = acc
            zz += acc * A[pending, q]
            aa += A[pending, q] * A[pending, q]
            sp += A[pending, q] * u[q]
        sp -= b[pending]
        t1 = sp / zz if zz > 1e-12 * aa else np.inf
        t2, drop = np.inf, 0
        for p in range(m):
            if W[p] and r[p] > 1e-14:
                ratio = lam[p] / r[p]
                if ratio < t2:
                    t2, drop = ratio, p
        t = min(t1, t2)
        bad = not np.isfinite(t)
        if bad:
            t = 0.0
        for q in range(n):
            u[q] -= t * z[q]
        for p in range(m):
            lam[p] -= t * r[p]
        lam[pending] += t
        if bad:
            status = INFEASIBLE
            for i0 in range(u.shape[0]):
                u[i0] = 0.0
            break
        if t1 <= t2:
            W[pending] = True
            pending = -1
        else:
            W[drop] = False
            lam[drop] = 0.0
    if status < 0:  # out of steps: solved if nothing is left violated, else not converged
        status = SOLVED if pending < 0 and _select(dims, A, b, u, W, s) < 0 else NOT_CONVERGED
    if status == SOLVED:
        _violations(dims, A, b, u, s)
        worst = -np.inf
        for p in range(m):
            worst = max(worst, s[p])
        if worst > 1e-9:
            status = NOT_CONVERGED
    for p in range(m):
        lam[p] = max(lam[p], 0.0) if W[p] else 0.0
    return status


@_jit
def _solution_jacobian(dims, A, J0, u, lam, W, diff, slope, ii, jj, Jout, Lap, act, G, Y, tmp):
    """du*/dx on the final active set (lfo.inference.safety._solution_jacobian);
    Lap [N, N], act [m], G [m, m], Y [m, n], tmp [n]: scratch."""
    m, n = A.shape[0], len(dims)
    N = n // 2
    for i0 in range(Lap.shape[0]):
        for i1 in range(Lap.shape[1]):
            Lap[i0, i1] = 0.0
    for p in range(m):
        Lap[ii[p], jj[p]] = -lam[p]
        Lap[jj[p], ii[p]] = -lam[p]
    for i in range(N):
        acc = 0.0
        for k in range(N):
            acc -= Lap[i, k]
        Lap[i, i] = acc
    # JmD = J0 - D1, D1 = -2 (L (x) I2)
    for a in range(n):
        for c in range(n):
            Jout[a, c] = J0[a, c] + (2.0 * Lap[a // 2, c // 2] if a % 2 == c % 2 else 0.0)
    k = _active_gram(dims, A, W, act, G)
    if k == 0:
        return
    for c in range(k):  # Y = A_act Jout, a row at a time (the sums over t in order)
        pc = act[c]
        Yc = Y[c]
        for q in range(n):
            Yc[q] = 0.0
        for t in range(n):
            _axpy(dims, Yc, Jout[t], A[pc, t])
        i, j = ii[pc], jj[pc]
        for a in range(2):
            w = -2.0 * (u[2 * i + a] - u[2 * j + a]) - 2.0 * slope[pc] * diff[pc, a]
            Y[c, 2 * i + a] += w
            Y[c, 2 * j + a] -= w
    _solve_rows(dims, G, Y, k)
    for t in range(n):  # Jout -= A_act^T Y: each row's sum over c formed, then subtracted
        for q in range(n):
            tmp[q] = 0.0
        for c in range(k):
            _axpy(dims, tmp, Y[c], A[act[c], t])
        _axmy(dims, Jout[t], tmp, 1.0)


@_jit
def _qp_scratch(n, m):
    """The work arrays of :func:`_safety_filter` for n states and m pair rows."""
    return (np.empty((m, n)), np.empty(m), np.empty((m, 2)), np.empty(m), np.empty(m), np.empty(m, np.bool_),
            np.empty((3, max(m, n))), np.empty(m, np.int64), np.empty((m, m)), np.empty((m, 1)),
            np.empty((n // 2, n // 2)), np.empty((m, n)))


@_jit
def _clearly_safe(u0, x, ii, jj, gamma, recovery, r2):
    """Whether every pair row is satisfied by the nominal command u0 with a wide margin:
    its scaled violation (:func:`_violations`) below 0.5e-12 however the row's terms are
    rounded.  Formed from the row's four nonzero terms and ``h * h * h`` for ``h ** 3``
    (both within a few ulps of what :func:`_pair_rows` and :func:`_violations` compute;
    the margin, 1e-14 of the terms' magnitudes, is a hundred times that), so True implies
    the exact test (violations > 1e-12) finds no row: the safety filter leaves u0
    untouched.  False (a row near or past its bound, or anything not finite) decides
    nothing: the exact test runs.  This skips ``pow`` (the rows' ``h ** 3``) and the dense
    rows for the ~60% of predictions that are safe."""
    for p in range(ii.shape[0]):
        i, j = ii[p], jj[p]
        dx, dy = x[2 * i] - x[2 * j], x[2 * i + 1] - x[2 * j + 1]
        h = (dx * dx + dy * dy) - r2
        b = gamma * (h * h * h) if h >= 0.0 else recovery * h
        t1, t2 = -2.0 * dx * u0[2 * i], -2.0 * dy * u0[2 * i + 1]
        t3, t4 = 2.0 * dx * u0[2 * j], 2.0 * dy * u0[2 * j + 1]
        mag = abs(t1) + abs(t2) + abs(t3) + abs(t4) + abs(b)
        if not ((t1 + t2 + t3 + t4) - b < 0.5e-12 * (1.0 + abs(b)) - 1e-14 * mag):
            return False
    return True


@_jit
def _safety_filter(dims, u0, J0, x, ii, jj, gamma, recovery, r2, u, J, qp):
    """u*, du*/dx of one mode's prediction; returns FILTER_UNTOUCHED (u, J not written:
    the nominal u0, J0 stand) or the QP's status.  qp: :func:`_qp_scratch`'s arrays."""
    A, b, diff, slope, lam, W, work, act, G, R, Lap, Y = qp
    if _clearly_safe(u0, x, ii, jj, gamma, recovery, r2):
        return FILTER_UNTOUCHED
    _pair_rows(x, ii, jj, gamma, recovery, r2, A, b, diff, slope)
    s = work[0]
    _violations(dims, A, b, u0, s)
    unsafe = False
    for p in range(A.shape[0]):
        if s[p] > 1e-12:
            unsafe = True
    if not unsafe:
        return FILTER_UNTOUCHED
    status = _project(dims, u0, A, b, u, lam, W, work, act, G, R)
    _solution_jacobian(dims, A, J0, u, lam, W, diff, slope, ii, jj, J, Lap, act, G, Y, work[1])
    return status


# ------------------------------------------------------------------------ the IMM
@_jit
def _moments(dims, w, x, P, mean, cov, o, c, S):
    """Mixture moments of lfo.inference.imm._moments for weights w [J, M] (cov skipped if
    it has no rows): about the components' mean o, no cancellation.  ``dims``: the
    state-size witness (:func:`state_dims`); o [n], c [M, n], S [M, n, n]: scratch
    (S_i = P_i + c_i c_i^T, formed once for every j).  The sums over the components in
    their order, a row at a time (:func:`_axpy`)."""
    M, n = x.shape[0], len(dims)
    for q in range(n):
        acc = 0.0
        for i in range(M):
            acc += x[i, q]
        o[q] = acc / M
    for i in range(M):
        for q in range(n):
            c[i, q] = x[i, q] - o[q]
    if cov.shape[0] > 0:
        for i in range(M):
            for q in range(n):
                Sq = S[i, q]
                for t in range(n):
                    Sq[t] = P[i, q, t]
                _axpy(dims, Sq, c[i], c[i, q])
    dm = c[0]  # scratch from here: mean_j - o
    for j in range(w.shape[0]):
        mj = mean[j]
        for q in range(n):
            mj[q] = 0.0
        for i in range(M):
            _axpy(dims, mj, x[i], w[j, i])
        if cov.shape[0] == 0:
            continue
        for q in range(n):
            for i0 in range(n):
                cov[j, q, i0] = 0.0
        for i in range(M):
            f = w[j, i]
            for q in range(n):
                _axpy(dims, cov[j, q], S[i, q], f)
        for t in range(n):
            dm[t] = mj[t] - o[t]
        for q in range(n):
            _axmy(dims, cov[j, q], dm, dm[q])


@_jit(inline=True)
def _mix_one(dims, log_pi, log_mu, x, P, log_cbar, x0, P0, a, om, o, c, S):
    """IMM step 1 for one episode: log cbar [M], mixed x0 [M, n], P0 [M, n, n] from
    log mu [M], x [M, n], P [M, n, n] (a, om: scratch [M, M]; o, c, S: _moments')."""
    M = x.shape[0]
    for j in range(M):
        mx = -np.inf
        for i in range(M):
            a[i, j] = log_pi[i, j] + log_mu[i]
            mx = max(mx, a[i, j])
        if not np.isfinite(mx):
            mx = 0.0
        acc = 0.0
        for i in range(M):
            acc += math.exp(a[i, j] - mx)
        lc = math.log(acc) + mx if acc > 0.0 else -np.inf
        log_cbar[j] = lc
        for i in range(M):
            om[j, i] = math.exp(a[i, j] - lc)  # omega transposed: [j, i]
    _moments(dims, om, x, P, x0, P0, o, c, S)


@_jit
def mix(dims, log_pi, log_mu, x, P, log_cbar, x0, P0):
    """IMM step 1 for every episode: log cbar [B, M], mixed x0 [B, M, n], P0 [B, M, n, n]."""
    B, M, n = x.shape
    a, om = np.empty((M, M)), np.empty((M, M))
    o, c, S = np.empty(n), np.empty((M, n)), np.empty((M, n, n))
    for e in range(B):
        _mix_one(dims, log_pi, log_mu[e], x[e], P[e], log_cbar[e], x0[e], P0[e], a, om, o, c, S)


@_jit
def _ekf(dims, x0, P0, u, J, z, dt, q, r, xo, Po, F, T, L, Li, V, K):
    """EKF prediction x0 + dt u, F = I + dt J, P^- = F P0 F^T + diag(q), and (if z is
    observed: no NaN) the update with z and R = diag(r): the numpy path's Cholesky, L^-1 by forward
    substitution, then x = x^- + V^T L^-1 y and P = P^- - V^T V with V = L^-1 P^- (the
    numpy path's Joseph form, to rounding: with the optimal gain K = V^T L^-1 both are
    (I - K) P^-; a third of the flops), symmetric results formed from their lower triangle.
    Each sum runs in the order of its index; the products with full rows (F P0, T F^T, V,
    x) as row operations over the independent outputs (:func:`_axpy`: one vector
    operation a row, the same roundings; ``dims``, the state-size witness, makes n a
    compile-time constant; P^- is formed whole and its lower triangle kept).
    Returns the log-likelihood (0 unseen), or nan if S is not positive definite.
    F, T, L, Li, V, K: scratch [n, n]."""
    n = len(dims)
    seen = True
    for a in range(n):
        if np.isnan(z[a]):
            seen = False
    for a in range(n):  # F^T, kept in K
        for c in range(n):
            K[c, a] = (1.0 if a == c else 0.0) + dt * J[a, c]
    for a in range(n):  # T = F P0 (F[a, t] = K[t, a]), a row at a time
        Ta = T[a]
        for i0 in range(n):
            Ta[i0] = 0.0
        for t in range(n):
            _axpy(dims, Ta, P0[t], K[t, a])
    for a in range(n):  # P^- = T F^T + Q: whole rows, then the lower triangle mirrored
        xo[a] = x0[a] + dt * u[a]
        Pa = Po[a]
        for i0 in range(n):
            Pa[i0] = 0.0
        for t in range(n):
            _axpy(dims, Pa, K[t], T[a, t])
        Pa[a] += q[a]
    for a in range(n):
        for c in range(a):
            Po[c, a] = Po[a, c]
    if not seen:
        return 0.0
    # S = P^- + R = L L^T
    for a in range(n):
        for c in range(a + 1):
            acc = Po[a, c] + (r[a] if a == c else 0.0)
            for t in range(c):
                acc -= L[a, t] * L[c, t]
            if a == c:
                if not acc > 0.0:
                    return np.nan
                L[a, a] = math.sqrt(acc)
            else:
                L[a, c] = acc / L[c, c]
    # L^-1, row by row: X[i, :] = (e_i - L[i, :i] X[:i, :]) / L[i, i] (lower triangle only)
    for a in range(n):
        for i0 in range(n):
            Li[a, i0] = 0.0
        for t in range(a):
            f = L[a, t]
            for c in range(t + 1):
                Li[a, c] -= f * Li[t, c]
        Li[a, a] += 1.0
        d = L[a, a]
        for c in range(a + 1):
            Li[a, c] /= d
    chi2, logdet = 0.0, 0.0
    for a in range(n):  # y = z - x^-, kept in F's first row
        F[0, a] = z[a] - xo[a]
    for a in range(n):  # w = L^-1 y, kept in F's second row
        acc = 0.0
        for t in range(a + 1):
            acc += Li[a, t] * F[0, t]
        F[1, a] = acc
        chi2 += acc * acc
        logdet += math.log(L[a, a])
    ll = -0.5 * (chi2 + 2.0 * logdet + n * LOG_2PI)
    for a in range(n):  # V = L^-1 P^-
        Va = V[a]
        for i0 in range(n):
            Va[i0] = 0.0
        for t in range(a + 1):
            _axpy(dims, Va, Po[t], Li[a, t])
    # the gain K = P^- S^-1 = V^T L^-1: x = x^- + K y = x^- + V^T w, and
    # P = (I - K) P^- = P^- - V^T V (equal to the Joseph form for this optimal gain)
    for t in range(n):
        _axpy(dims, xo, V[t], F[1, t])
    for a in range(n):  # lower triangle, mirrored
        for c in range(a + 1):
            L[a, c] = Po[a, c]
    for t in range(n):
        for a in range(n):
            f = V[t, a]
            for c in range(a + 1):
                L[a, c] -= f * V[t, c]
    for a in range(n):
        for c in range(a + 1):
            Po[a, c] = L[a, c]
            Po[c, a] = L[a, c]
    return ll


@_jit
def _scratch(n, m, M):
    """The work arrays of :func:`_update_one` (one set, reused for every episode and step)."""
    return (np.empty(n), np.empty((n, n)), _qp_scratch(n, m), np.empty((n, n)), np.empty((n, n)),
            np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty(M), np.empty((1, M)),
            np.empty(n), np.empty((M, n)), np.empty((M, n, n)))


@_jit(inline=True)
def _update_one(dims, x0, P0, u, J, z, dt, q_diag, r_diag, filtered, ii, jj, gamma, recovery, r2,
                x_new, P_new, log_mu, log_cbar, log_lik, x_hat, P_hat, status, scratch):
    """IMM steps 2-4 for one episode (x0 [M, n], P0 [M, n, n], u [M, n], J [M, n, n],
    z [n]; outputs x_new, P_new, log_mu [M], log_lik [M], status [M], the combined
    x_hat [1, n] and P_hat [1, n, n] (P_hat with no rows: skipped)).  Returns False if
    some innovation covariance was not positive definite."""
    us, Js, qp, F, T, L, Li, V, K, post, mu, o, c, S = scratch
    M = x0.shape[0]
    ok = True
    for j in range(M):
        status[j] = FILTER_UNTOUCHED
        if filtered:
            status[j] = _safety_filter(dims, u[j], J[j], x0[j], ii, jj, gamma, recovery, r2, us, Js, qp)
        if status[j] == FILTER_UNTOUCHED:
            uj, Jj = u[j], J[j]
        else:
            uj, Jj = us, Js
        ll = _ekf(dims, x0[j], P0[j], uj, Jj, z, dt, q_diag, r_diag, x_new[j], P_new[j],
                  F, T, L, Li, V, K)
        if np.isnan(ll):
            ok = False
        log_lik[j] = ll
    for j in range(M):
        post[j] = log_lik[j] + log_cbar[j]
    lse = _lse(post, M)
    for j in range(M):
        log_mu[j] = post[j] - lse
        mu[0, j] = math.exp(log_mu[j])
    _moments(dims, mu, x_new, P_new, x_hat, P_hat, o, c, S)
    return ok


@_jit
def update(dims, x0, P0, u, J, z, dt, q_diag, r_diag, filtered, ii, jj, gamma, recovery, r2, combined,
           x_new, P_new, log_mu, log_cbar, log_lik, x_hat, P_hat, status):
    """IMM steps 2-4 for every episode: per mode the safety filter (if ``filtered``), the
    EKF prediction and update; the mode probabilities and the combined estimate.
    u [B, M, n], J [B, M, n, n] are the modes' sat(f_j) and Jacobians at x0; q_diag, r_diag
    the diagonals of Q and R (the kernel's models have diagonal ones).  Returns
    False if some innovation covariance was not positive definite."""
    B, M, n = x0.shape
    scratch = _scratch(n, ii.shape[0], M)
    xh, Ph = np.empty((1, n)), np.empty((1 if combined else 0, n, n))
    ok = True
    for e in range(B):
        if not _update_one(dims, x0[e], P0[e], u[e], J[e], z[e], dt, q_diag, r_diag, filtered, ii, jj, gamma,
                           recovery, r2, x_new[e], P_new[e], log_mu[e], log_cbar[e], log_lik[e], xh, Ph,
                           status[e], scratch):
            ok = False
        x_hat[e] = xh[0]
        if combined:
            P_hat[e] = Ph[0]
    return ok


# ------------------------------------------------------------------------ the bank
#: goal rules of the built-in formations, as the compiled bank knows them
GOAL_NEAREST, GOAL_CENTROID, GOAL_STAR, GOAL_WEDGE = 0, 1, 2, 3
KIND_CYCLIC_PURSUIT, KIND_FORMATION = 0, 1


class BankSpec(NamedTuple):
    """The built-in controllers' fields as the compiled bank evaluates them."""

    kind: np.ndarray  # [M] KIND_*
    goal: np.ndarray  # [M] GOAL_* (formations)
    adjacency: np.ndarray  # [M, N, N]
    delta: np.ndarray  # [M, N, N]
    gains: np.ndarray  # [M, 2] formation_gain, goal_gain
    blocking: np.ndarray  # [3] r_r, r_R, r_block (star, wedge)
    pursuit: np.ndarray  # [4] r_cp, pursuit_gain, radius_gain, centre_gain
    leader: int
    si_speed_max: float


_SPECS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def compiled_bank_spec(lib) -> BankSpec | None:
    """The compiled bank's description of ``lib``, or None when some controller is not
    exactly a built-in one (a user's module, a subclass): then the numpy bank runs."""
    from ..world.controllers import Library, circle
    if not isinstance(lib, Library):  # a stand-in with a bank() of its own
        return None
    if lib in _SPECS:
        return _SPECS[lib]
    from ..world.controllers import cyclic_pursuit, leader_follower, star, wedge
    goals = {leader_follower.LeaderFollower: GOAL_NEAREST, circle.Circle: GOAL_CENTROID, star.Star: GOAL_STAR,
             wedge.Wedge: GOAL_WEDGE}
    M, N = len(lib), lib.n
    kind, goal = np.zeros(M, np.int64), np.zeros(M, np.int64)
    adjacency, delta, gains = np.zeros((M, N, N)), np.zeros((M, N, N)), np.zeros((M, 2))
    blocking, pursuit, spec = np.zeros(3), np.zeros(4), None
    ok = True
    for j, c in enumerate(lib.controllers):
        if type(c) is cyclic_pursuit.CyclicPursuit:
            kind[j] = KIND_CYCLIC_PURSUIT
            pursuit[:] = c.r_cp, c.pursuit_gain, c.radius_gain, c.centre_gain
        elif type(c) in goals:
            kind[j], goal[j] = KIND_FORMATION, goals[type(c)]
            adjacency[j], delta[j], gains[j] = c.adjacency, c.delta, (c.formation_gain, c.goal_gain)
            if goal[j] in (GOAL_STAR, GOAL_WEDGE):
                blocking[:] = c.r_r, c.r_R, c.r_block
        else:
            ok = False
    blocks = {(c.r_r, c.r_R, c.r_block) for c in lib.controllers if type(c) in (star.Star, wedge.Wedge)}
    if ok and len(blocks) <= 1 and sum(type(c) is cyclic_pursuit.CyclicPursuit for c in lib.controllers) <= 1:
        spec = BankSpec(kind, goal, adjacency, delta, gains, blocking, pursuit, int(lib.leader),
                        float(lib.si_speed_max))
    _SPECS[lib] = spec
    return spec


def bank(lib, x0: np.ndarray, e_hat: np.ndarray, compiled: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Every mode's sat(f_j) [B, M, n] and Jacobian [B, M, n, n] at the mixed means x0
    [B, M, n], contiguous: compiled for a library of built-in controllers
    (``compiled``), else the library's numpy ``bank``."""
    B, M, n = x0.shape
    spec = compiled_bank_spec(lib) if compiled else None
    if spec is None:
        u, J = lib.bank(x0.reshape(B, M, n // 2, 2), e_hat)
        return np.ascontiguousarray(u.reshape(B, M, n)), np.ascontiguousarray(J.reshape(B, M, n, n))
    u, J = np.empty((B, M, n)), np.empty((B, M, n, n))
    _builtin_bank(state_dims(n), np.ascontiguousarray(x0), np.ascontiguousarray(e_hat, dtype=float), spec.kind, spec.goal,
                  spec.adjacency, spec.delta, spec.gains, spec.blocking, spec.pursuit, spec.leader,
                  spec.si_speed_max, u, J)
    return u, J


@_jit
def _clip(vx, vy, limit):
    s = min(1.0, limit / max(math.hypot(vx, vy), 1e-300))
    return vx * s, vy * s


@_jit
def _goal(rule, x, e, leader, blocking):
    """The leader's goal of a built-in formation (the controllers' goal methods)."""
    N, I = x.shape[0] // 2, e.shape[0]
    if rule == GOAL_CENTROID:
        sx, sy = 0.0, 0.0
        for i in range(N):
            sx += x[2 * i]
            sy += x[2 * i + 1]
        return x[2 * leader] - sx / N, x[2 * leader + 1] - sy / N
    if I == 0:
        return 0.0, 0.0
    if rule == GOAL_NEAREST:
        best, k = np.inf, 0
        for m in range(I):
            d2 = e[m, 0] ** 2 + e[m, 1] ** 2
            if d2 < best:
                best, k = d2, m
        return e[k, 0], e[k, 1]
    r_r2, r_R2, r_block = blocking[0] ** 2, blocking[1] ** 2, blocking[2]
    anyfar = False
    for m in range(I):
        if e[m, 0] ** 2 + e[m, 1] ** 2 > r_r2:
            anyfar = True
    best, k, n_in, sx, sy = np.inf, 0, 0, 0.0, 0.0
    for m in range(I):
        d2 = e[m, 0] ** 2 + e[m, 1] ** 2
        if d2 > r_r2 or not anyfar:  # seen
            if d2 < best:
                best, k = d2, m
            if d2 <= r_R2:
                n_in += 1
                sx += e[m, 0]
                sy += e[m, 1]
    if rule == GOAL_WEDGE and n_in > 0:
        return _clip(sx / n_in, sy / n_in, r_block)
    return _clip(e[k, 0], e[k, 1], r_block)


@_jit
def _bank_tables(N):
    """What :func:`_bank_one` needs of the team size: R(2 pi i / N) [N, 2, 2], the roots
    of unity [N], and scratch (complex [N], [N, 2, 2])."""
    ph = np.empty((N, 2, 2))  # R(2 pi i / N)
    omega = np.empty(N, np.complex128)
    for i in range(N):
        omega[i] = np.exp(2j * np.pi * i / N)
        a = 2 * np.pi * i / N
        ph[i, 0, 0], ph[i, 0, 1], ph[i, 1, 0], ph[i, 1, 1] = math.cos(a), -math.sin(a), math.sin(a), math.cos(a)
    return ph, omega, np.empty(N, np.complex128), np.empty((N, 2, 2))


@_jit
def _builtin_bank(dims, x0, e, kind, goal, adjacency, delta, gains, blocking, pursuit, leader, smax, u_out, J_out):
    """sat(f_j) and its Jacobian at x0 [B, M, n] for every episode (:func:`_bank_one`)."""
    tables = _bank_tables(x0.shape[2] // 2)
    for b in range(x0.shape[0]):
        _bank_one(dims, x0[b], e[b], kind, goal, adjacency, delta, gains, blocking, pursuit, leader, smax, u_out[b],
                  J_out[b], tables)


@_jit
def _bank_one(dims, x0, e, kind, goal, adjacency, delta, gains, blocking, pursuit, leader, smax, u_out, J_out,
              tables):
    """One episode's modes: x0 [M, n], e [n_intruders, 2] -> u_out [M, n], J_out [M, n, n]
    (the state size stays a runtime value here: constant, its unrolled loops cost more
    compile time than they save)."""
    M, n = x0.shape
    N = n // 2
    ph, omega, q, left = tables
    r_cp, k_p, k_r, k_c = pursuit[0], pursuit[1], pursuit[2], pursuit[3]
    rot = k_p * np.exp(-1j * np.pi / N)
    cr, ci = math.cos(-np.pi / N), math.sin(-np.pi / N)
    for j in range(M):
        x, u, J = x0[j], u_out[j], J_out[j]
        for i0 in range(J.shape[0]):
            for i1 in range(J.shape[1]):
                J[i0, i1] = 0.0
        if kind[j] == KIND_CYCLIC_PURSUIT:
            mq, c1 = 0.0 + 0.0j, 0.0 + 0.0j
            for i in range(N):
                q[i] = x[2 * i] + 1j * x[2 * i + 1]
                mq += q[i]
                c1 += q[i] * np.conj(omega[i])
            mq, c1 = mq / N, c1 / N
            amp = k_r * (r_cp ** 2 - (c1.real ** 2 + c1.imag ** 2))
            for i in range(N):
                w = rot * (q[(i + 1) % N] - q[i]) - k_c * mq + amp * c1 * omega[i]
                u[2 * i], u[2 * i + 1] = w.real, w.imag
            # Jacobian: linear part, then R(2 pi i/N) g'(c1) R(-2 pi m/N) / N
            c1x, c1y = 0.0, 0.0
            for i in range(N):
                c1x += ph[i, 0, 0] * x[2 * i] + ph[i, 1, 0] * x[2 * i + 1]
                c1y += ph[i, 0, 1] * x[2 * i] + ph[i, 1, 1] * x[2 * i + 1]
            c1x, c1y = c1x / N, c1y / N
            r2 = c1x ** 2 + c1y ** 2
            g00 = k_r * ((r_cp ** 2 - r2) - 2.0 * c1x * c1x)
            g01 = k_r * (-2.0 * c1x * c1y)
            g11 = k_r * ((r_cp ** 2 - r2) - 2.0 * c1y * c1y)
            for i in range(N):
                for a in range(2):
                    left[i, a, 0] = (ph[i, a, 0] * g00 + ph[i, a, 1] * g01) / N
                    left[i, a, 1] = (ph[i, a, 0] * g01 + ph[i, a, 1] * g11) / N
            for i in range(N):
                s = (i + 1) % N
                for a in range(2):
                    for d in range(2):
                        rad = k_p * (cr if a == d else (-ci if a == 0 else ci))
                        J[2 * i + a, 2 * s + d] += rad
                        J[2 * i + a, 2 * i + d] -= rad
                        for m in range(N):
                            J[2 * i + a, 2 * m + d] -= (k_c / N) * (1.0 if a == d else 0.0)
            for i in range(N):
                for a in range(2):
                    for m in range(N):
                        for d in range(2):
                            J[2 * i + a, 2 * m + d] += left[i, a, 0] * ph[m, d, 0] + left[i, a, 1] * ph[m, d, 1]
        else:
            kf, kg = gains[j, 0], gains[j, 1]
            A, D = adjacency[j], delta[j]
            for i in range(N):
                ux, uy = 0.0, 0.0
                bxx, bxy, byy = 0.0, 0.0, 0.0
                for k in range(N):
                    dx, dy = x[2 * k] - x[2 * i], x[2 * k + 1] - x[2 * i + 1]
                    W = A[i, k] * (dx * dx + dy * dy - D[i, k] ** 2)
                    ux += W * dx
                    uy += W * dy
                    sk = (dx * dx + dy * dy) - D[i, k] ** 2
                    c = kf * A[i, k]
                    pxx, pxy, pyy = c * (sk + 2.0 * dx * dx), c * (2.0 * dx * dy), c * (sk + 2.0 * dy * dy)
                    if k != i:
                        J[2 * i, 2 * k], J[2 * i, 2 * k + 1] = pxx, pxy
                        J[2 * i + 1, 2 * k], J[2 * i + 1, 2 * k + 1] = pxy, pyy
                    bxx += pxx
                    bxy += pxy
                    byy += pyy
                J[2 * i, 2 * i], J[2 * i, 2 * i + 1] = -bxx, -bxy
                J[2 * i + 1, 2 * i], J[2 * i + 1, 2 * i + 1] = -bxy, -byy
                u[2 * i], u[2 * i + 1] = kf * ux, kf * uy
            gx, gy = _goal(goal[j], x, e, leader, blocking)
            u[2 * leader] += kg * (gx - x[2 * leader])
            u[2 * leader + 1] += kg * (gy - x[2 * leader + 1])
            J[2 * leader, 2 * leader] -= kg
            J[2 * leader + 1, 2 * leader + 1] -= kg
            if goal[j] == GOAL_CENTROID:
                J[2 * leader, 2 * leader] += kg
                J[2 * leader + 1, 2 * leader + 1] += kg
                for m in range(N):
                    J[2 * leader, 2 * m] -= kg / N
                    J[2 * leader + 1, 2 * m + 1] -= kg / N
        # sat(): each robot's velocity clipped to smax, and its Jacobian rows
        for i in range(N):
            vx, vy = u[2 * i], u[2 * i + 1]
            norm = math.sqrt(vx * vx + vy * vy)
            if norm > smax:
                inv = 1.0 / max(norm, 1e-300)
                hx, hy, sc = vx * inv, vy * inv, smax * inv
                s00, s01, s11 = sc * (1.0 - hx * hx), sc * (-hx * hy), sc * (1.0 - hy * hy)
                for c in range(n):
                    r0, r1 = J[2 * i, c], J[2 * i + 1, c]
                    J[2 * i, c], J[2 * i + 1, c] = s00 * r0 + s01 * r1, s01 * r0 + s11 * r1
                u[2 * i], u[2 * i + 1] = vx * sc, vy * sc


# -------------------------------------------------------------- whole sequences
def state_dims(n: int) -> tuple:
    """The state-size witness the kernels take: a tuple of ``n`` zeros, whose length
    numba knows at compile time, so the loops over the n states have constant trip
    counts (LLVM unrolls and vectorises them; measured about 2.3x on the EKF algebra,
    docs/inference.md, "The fused IMM step").  One specialisation per team size."""
    return (0,) * n


@_jit
def run(dims, log_pi, log_mu0, R, z, e_hat, lengths, dt, q_diag, r_diag, filtered, ii, jj, gamma, recovery, r2,
        kind, goal, adjacency, delta, gains, blocking, pursuit, leader, smax,
        log_mu, log_lik, log_cbar, x_hat, P_hat, counts):
    """The whole IMM over sequences with the compiled bank, episode by episode (each
    episode's steps depend on its own data only): the same steps as :func:`mix`,
    :func:`_builtin_bank` and :func:`update`, in the same order.

    z [B, T, n], e_hat [B, T, n_intruders, 2]; episode b is filtered from its first
    frame to step ``lengths[b] - 1``.  Writes the steps 1 .. lengths[b] - 1 of log_mu,
    log_lik, log_cbar, x_hat [B, T, n], P_hat [B, T, n, n] (or no steps: not kept) and
    counts [B, T, 3] (QP solved / infeasible / not converged); row 0 and the steps
    after lengths[b] are the caller's.  Returns False if some innovation covariance
    was not positive definite."""
    B, T, n = z.shape
    M = log_pi.shape[0]
    keep = P_hat.shape[1] > 0
    x, P, lmu = np.empty((M, n)), np.empty((M, n, n)), np.empty(M)
    x0, P0, lcb = np.empty((M, n)), np.empty((M, n, n)), np.empty(M)
    u, J = np.empty((M, n)), np.empty((M, n, n))
    xn, Pn, ll, status = np.empty((M, n)), np.empty((M, n, n)), np.empty(M), np.empty(M, np.int8)
    a, om, o, c, S = np.empty((M, M)), np.empty((M, M)), np.empty(n), np.empty((M, n)), np.empty((M, n, n))
    xh, Ph = np.empty((1, n)), np.empty((1 if keep else 0, n, n))
    scratch = _scratch(n, ii.shape[0], M)
    tables = _bank_tables(n // 2)
    ok = True
    for e in range(B):
        for j in range(M):  # initial_state: x = z0, P = R, log mu0
            for a_ in range(n):
                x[j, a_] = z[e, 0, a_]
                for c_ in range(n):
                    P[j, a_, c_] = R[a_, c_]
            lmu[j] = log_mu0[j]
        for k in range(1, lengths[e]):
            _mix_one(dims, log_pi, lmu, x, P, lcb, x0, P0, a, om, o, c, S)
            _bank_one(dims, x0, e_hat[e, k - 1], kind, goal, adjacency, delta, gains, blocking, pursuit, leader, smax,
                      u, J, tables)
            if not _update_one(dims, x0, P0, u, J, z[e, k], dt, q_diag, r_diag, filtered, ii, jj, gamma, recovery,
                               r2, xn, Pn, lmu, lcb, ll, xh, Ph, status, scratch):
                ok = False
            for j in range(M):  # the new state (copied: cheaper to compile than swapping the arrays)
                for a_ in range(n):
                    x[j, a_] = xn[j, a_]
                    for c_ in range(n):
                        P[j, a_, c_] = Pn[j, a_, c_]
            for j in range(M):
                log_mu[e, k, j] = lmu[j]
                log_lik[e, k, j] = ll[j]
                log_cbar[e, k, j] = lcb[j]
                for s in range(3):
                    if status[j] == s:
                        counts[e, k, s] += 1
            for a_ in range(n):
                x_hat[e, k, a_] = xh[0, a_]
                if keep:
                    for c_ in range(n):
                        P_hat[e, k, a_, c_] = Ph[0, a_, c_]
    return ok


# ------------------------------------------------------- smoothing and decoding
@_jit
def _lse(v, m):
    """logsumexp of v[:m] as lfo.inference.imm.logsumexp forms it (max shifted out;
    an all -inf vector gives -inf)."""
    mx = -np.inf
    for i in range(m):
        mx = max(mx, v[i])
    if not np.isfinite(mx):
        mx = 0.0
    acc = 0.0
    for i in range(m):
        acc += math.exp(v[i] - mx)
    return math.log(acc) + mx if acc > 0.0 else -np.inf


@_jit
def passes(log_lik, log_pi, log_prior, log_alpha, log_beta, log_ev):
    """lfo.inference.imm._passes compiled: normalised forward and backward messages
    (log) and the log evidence, for log_lik [B, T, M] and log_prior [B, M]."""
    B, T, M = log_lik.shape
    prev, a, v = np.empty(M), np.empty(M), np.empty(M)
    for e in range(B):
        for i in range(M):
            prev[i] = log_prior[e, i]
        ev = 0.0
        for k in range(T):
            for j in range(M):
                for i in range(M):
                    v[i] = prev[i] + log_pi[i, j]
                a[j] = _lse(v, M) + log_lik[e, k, j]
            cn = _lse(a, M)
            for j in range(M):
                prev[j] = a[j] - cn
                log_alpha[e, k, j] = prev[j]
            ev += cn
        log_ev[e] = ev
        for j in range(M):
            log_beta[e, T - 1, j] = 0.0
        for k in range(T - 2, -1, -1):
            for i in range(M):
                for j in range(M):
                    v[j] = log_pi[i, j] + (log_lik[e, k + 1, j] + log_beta[e, k + 1, j])
                a[i] = _lse(v, M)
            cn = _lse(a, M)
            for i in range(M):
                log_beta[e, k, i] = a[i] - cn


@_jit
def smoothed(log_alpha, log_beta, out):
    """log of the forward-backward marginals: alpha + beta, normalised over the modes."""
    B, T, M = log_alpha.shape
    g = np.empty(M)
    for e in range(B):
        for k in range(T):
            for j in range(M):
                g[j] = log_alpha[e, k, j] + log_beta[e, k, j]
            cn = _lse(g, M)
            for j in range(M):
                out[e, k, j] = g[j] - cn


@_jit
def viterbi(log_lik, log_pi, log_prior, path):
    """lfo.inference.imm.viterbi compiled (ties: the first index, as numpy's argmax)."""
    B, T, M = log_lik.shape
    delta, nxt, v = np.empty(M), np.empty(M), np.empty(M)
    back = np.empty((T, M), np.int64)
    for e in range(B):
        for j in range(M):
            for i in range(M):
                v[i] = log_prior[e, i] + log_pi[i, j]
            delta[j] = _lse(v, M) + log_lik[e, 0, j]
        for k in range(1, T):
            for j in range(M):
                best, arg = delta[0] + log_pi[0, j], 0
                for i in range(1, M):
                    cand = delta[i] + log_pi[i, j]
                    if cand > best:
                        best, arg = cand, i
                back[k, j] = arg
                nxt[j] = best + log_lik[e, k, j]
            for j in range(M):
                delta[j] = nxt[j]
        best, arg = delta[0], 0
        for j in range(1, M):
            if delta[j] > best:
                best, arg = delta[j], j
        path[e, T - 1] = arg
        for k in range(T - 1, 0, -1):
            path[e, k - 1] = back[k, path[e, k]]
