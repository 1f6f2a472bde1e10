"""The safety filter inside the IMM's motion models (docs/inference.md, "Safety-filtered
motion models"): the barrier QP's pair rows on the SI points, solved exactly and batched,
and the Jacobian of its solution.

The team never runs ``sat(f_j)``: each step its command passes the barrier QP of
:func:`lfo.world.robot.barrier_constraints`.  The IMM's safety-filtered mode j predicts

    x(k+1) = x(k) + dt * u*(x(k)),   u*(x) = argmin_u ||u - sat(f_j(x))||^2  s.t.  A(x) u <= b(x)

with the pair rows only (they need the SI points alone, which the filter estimates; the
wall and wheel rows need the headings, which nobody observes):

    -2 (p_i - p_j).(u_i - u_j) <= alpha(h_ij),  h_ij = ||p_i - p_j||^2 - R^2,
    alpha(h) = gamma h^3 (h >= 0), recovery_rate h (h < 0)   (:func:`lfo.world.robot.pair_alpha`)

Solver: Goldfarb and Idnani's dual active-set method (the algorithm quadprog implements)
written over a batch of problems K at once, masks in place of each problem's own active
set.  With the identity Hessian the step for an added constraint p and active set W is

    r = (A_W A_W^T)^-1 A_W a_p,   z = a_p - A_W^T r   (a_p projected off the active rows)

a full step ``t1 = (a_p.u - b_p) / z.a_p`` if z != 0, a partial step ``t2 = min lambda_i / r_i``
over r_i > 0 that drops that row; exact in finitely many steps.  Problems whose nominal
command already satisfies every row are not touched (their solution is the nominal).
Infeasible pair rows need coincident points (for distinct points, u_i = c p_i with c large
enough satisfies every row); every result is verified against every row.
Tested against quadprog on the same problems (tests/test_safety.py).

Jacobian on the solver's final active set W (implicit function theorem on the KKT
system ``u - u0 + A_W^T lambda = 0``, ``A_W u = b_W``), with N = A_W A_W^T:

    du*/dx = (J0 - D1) - A_W^T N^-1 (A_W (J0 - D1) + D2)

where J0 = d sat(f_j)/dx, D1 = d(A^T lambda)/dx at fixed lambda = -2 (L_lambda (x) I_2)
(L_lambda the Laplacian of the pair multipliers) and D2 = d(A_W u - b_W)/dx at fixed u
(row ij: -2 (u_i - u_j) - 2 alpha'(h_ij) (p_i - p_j) on robot i, its negative on robot j).
It is the exact derivative wherever the active set does not change (strict
complementarity); tested against central finite differences.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config import Barrier
from ..world.robot import pair_alpha, pair_alpha_slope, pair_indices

#: status of one problem
SOLVED, INFEASIBLE, NOT_CONVERGED = 0, 1, 2


class PairRows(NamedTuple):
    """The pair rows at SI points p [..., robot, 2] (pairs i < j in triu order)."""

    A: np.ndarray  # [..., pair, 2N] robot-major
    b: np.ndarray  # [..., pair]
    diff: np.ndarray  # [..., pair, 2] p_i - p_j
    slope: np.ndarray  # [..., pair] alpha'(h_ij)


class Projection(NamedTuple):
    """Solutions of K problems  min ||u - u0||^2  s.t.  A u <= b."""

    u: np.ndarray  # [K, n]
    lam: np.ndarray  # [K, m] multipliers (0 off the active set)
    active: np.ndarray  # [K, m] bool, the final active set
    status: np.ndarray  # [K] int8: SOLVED, INFEASIBLE or NOT_CONVERGED
    iterations: int  # solver steps of the slowest problem


class Filtered(NamedTuple):
    """The safety filter applied to a batch of nominal commands."""

    u: np.ndarray  # [..., robot, 2] u*
    J: np.ndarray  # [..., robot, 2, robot, 2] du*/dp
    intervened: np.ndarray  # [...] bool: a pair row changed the nominal command
    status: np.ndarray  # [...] int8 (SOLVED for the untouched ones)


def pair_rows(p: np.ndarray, barrier: Barrier) -> PairRows:
    """The barrier QP's pair rows (:func:`lfo.world.robot.barrier_constraints`'s first
    rows) for every leading index of ``p``."""
    n = p.shape[-2]
    ii, jj = pair_indices(n)
    diff = p[..., ii, :] - p[..., jj, :]
    h = (diff * diff).sum(-1) - barrier.safety_radius ** 2
    b, slope = pair_alpha(h, barrier), pair_alpha_slope(h, barrier)
    P = len(ii)
    A = np.zeros(p.shape[:-2] + (P, n, 2))
    rows = np.arange(P)
    A[..., rows, ii, :] = -2.0 * diff
    A[..., rows, jj, :] = 2.0 * diff
    return PairRows(A.reshape(p.shape[:-2] + (P, 2 * n)), b, diff, slope)


def _violation(A: np.ndarray, u: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A u - b) / (1 + |b|): each row's violation, scaled."""
    return (np.einsum("kmn,kn->km", A, u) - b) / (1.0 + np.abs(b))


def project(u0: np.ndarray, A: np.ndarray, b: np.ndarray, tol: float = 1e-12,
            max_iterations: int | None = None, verify_tol: float = 1e-9) -> Projection:
    """Exact solution of ``min ||u - u0||^2 s.t. A u <= b`` for K problems at once
    (u0 [K, n], A [K, m, n], b [K, m]), by the dual active-set method of the module doc.

    A row counts as violated when ``(a.u - b) / (1 + |b|) > tol``; the most violated one
    (in that scale) is added next, so the result is a function of the problem alone,
    whatever else is in the batch.  An infeasible problem (a violated row dependent on
    active rows none of which can be dropped) gets status INFEASIBLE and u = 0; one
    that has not finished after ``max_iterations`` (default 4 m + 8), or whose result
    breaks a row by more than ``verify_tol`` (scaled as above), NOT_CONVERGED.
    The unfinished problems are kept compacted, so a step costs what they need."""
    K, m, n = A.shape
    max_iterations = 4 * m + 8 if max_iterations is None else max_iterations
    out_u, out_lam = np.array(u0, dtype=float, copy=True), np.zeros((K, m))
    out_active, status = np.zeros((K, m), bool), np.full(K, SOLVED, np.int8)
    # the unfinished problems, compacted: index, rows, iterate, multipliers, active set, row being added
    idx, Al, bl = np.arange(K), A, b
    u, lam, W, pending = out_u.copy(), out_lam.copy(), out_active.copy(), np.full(K, -1)
    eye = np.eye(m, dtype=bool)
    it = 0

    def settle(finished, code=SOLVED):
        nonlocal idx, Al, bl, u, lam, W, pending
        k = idx[finished]
        out_u[k], out_lam[k], out_active[k], status[k] = (0.0 if code == INFEASIBLE else u[finished]), \
            lam[finished], W[finished], code
        keep = ~finished
        idx, Al, bl, u, lam, W, pending = (a[keep] for a in (idx, Al, bl, u, lam, W, pending))

    def select():
        """Rows being added for the problems with none; the ones with no violated row are solved."""
        nonlocal pending
        fresh = pending < 0
        if fresh.any():
            s = np.where(W, -np.inf, _violation(Al, u, bl))
            worst = s.argmax(-1)
            over = np.take_along_axis(s, worst[:, None], -1)[:, 0] > tol
            pending = np.where(fresh & over, worst, pending)
            if (fresh & ~over).any():
                settle(fresh & ~over)

    for it in range(1, max_iterations + 1):
        select()
        L = len(idx)
        if L == 0:
            break
        rng = np.arange(L)
        ap = Al[rng, pending]  # [L, n]
        Am = Al * W[..., None]
        AmT = np.swapaxes(Am, -1, -2)
        r = np.linalg.solve(Am @ AmT + (eye & ~W[:, :, None]), Am @ ap[..., None])[..., 0]  # 0 off W
        z = ap - (AmT @ r[..., None])[..., 0]
        zz = (z * ap).sum(-1)
        sp = (ap * u).sum(-1) - bl[rng, pending]
        full = zz > 1e-12 * (ap * ap).sum(-1)
        t1 = np.where(full, sp / np.where(full, zz, 1.0), np.inf)
        pos = W & (r > 1e-14)
        ratio = np.where(pos, lam / np.where(pos, r, 1.0), np.inf)
        drop = ratio.argmin(-1)
        t2 = ratio[rng, drop]
        t = np.minimum(t1, t2)
        bad = ~np.isfinite(t)
        t = np.where(bad, 0.0, t)
        u -= t[:, None] * z
        lam -= t[:, None] * r
        lam[rng, pending] += t
        added, dropped = (t1 <= t2) & ~bad, (t1 > t2) & ~bad
        W[rng[added], pending[added]] = True
        W[rng[dropped], drop[dropped]] = False
        lam[rng[dropped], drop[dropped]] = 0.0
        pending = np.where(added, -1, pending)
        if bad.any():
            settle(bad, INFEASIBLE)
    else:
        select()  # a problem finished by the last allowed step is solved, not unconverged
        settle(np.ones(len(idx), bool), NOT_CONVERGED)
    # every solution checked against every row (the active ones too): a result that breaks
    # one beyond verify_tol (scaled), e.g. for points all but coincident, is not SOLVED
    solved = np.flatnonzero(status == SOLVED)
    if solved.size:
        worst = _violation(A[solved], out_u[solved], b[solved]).max(-1)
        status[solved[worst > verify_tol]] = NOT_CONVERGED
    out_lam = np.where(out_active, np.maximum(out_lam, 0.0), 0.0)
    return Projection(out_u, out_lam, out_active, status, it)


def filter_with_jacobian(u0: np.ndarray, J0: np.ndarray, p: np.ndarray, barrier: Barrier) -> Filtered:
    """The safety filter applied to nominal commands ``u0 = sat(f_j(p))`` [..., robot, 2]
    with their Jacobians J0 [..., robot, 2, robot, 2], at SI points p [..., robot, 2]:
    u* and du*/dp (module doc).  Only the problems whose nominal command violates a pair
    row are solved; the others keep (u0, J0)."""
    lead, N = u0.shape[:-2], u0.shape[-2]
    n = 2 * N
    K = int(np.prod(lead, dtype=np.int64))
    rows = pair_rows(p.reshape(K, N, 2), barrier)
    uf, Jf = u0.reshape(K, n), J0.reshape(K, n, n)
    unsafe = (_violation(rows.A, uf, rows.b) > 1e-12).any(-1)
    u_out, J_out = uf.copy(), Jf.copy()
    status = np.full(K, SOLVED, np.int8)
    idx = np.flatnonzero(unsafe)
    if idx.size:
        A, b = rows.A[idx], rows.b[idx]
        sol = project(uf[idx], A, b)
        status[idx] = sol.status
        u_out[idx] = sol.u
        J_out[idx] = _solution_jacobian(sol, A, Jf[idx], rows.diff[idx], rows.slope[idx], N)
    return Filtered(u_out.reshape(u0.shape), J_out.reshape(J0.shape), unsafe.reshape(lead),
                    status.reshape(lead))


def _solution_jacobian(sol: Projection, A: np.ndarray, J0: np.ndarray, diff: np.ndarray,
                       slope: np.ndarray, N: int) -> np.ndarray:
    """du*/dx on the final active set (module doc); J0 [K, n, n]."""
    K, m, n = A.shape
    ii, jj = pair_indices(N)
    W = sol.active
    # D1 = -2 (L_lambda (x) I2)
    Lam = np.zeros((K, N, N))
    Lam[:, ii, jj] = sol.lam
    Lam[:, jj, ii] = sol.lam
    L = -Lam
    L[:, np.arange(N), np.arange(N)] += Lam.sum(-1)
    D1 = (-2.0 * L[:, :, None, :, None] * np.eye(2)[None, None, :, None, :]).reshape(K, n, n)
    # D2: row ij = w on robot i, -w on robot j, w = -2 (u_i - u_j) - 2 alpha' (p_i - p_j)
    u = sol.u.reshape(K, N, 2)
    w = -2.0 * (u[:, ii] - u[:, jj]) - 2.0 * slope[..., None] * diff
    D2 = np.zeros((K, m, N, 2))
    rows = np.arange(m)
    D2[:, rows, ii] = w
    D2[:, rows, jj] = -w
    D2 = D2.reshape(K, m, n) * W[..., None]
    Am = A * W[..., None]
    G = Am @ np.swapaxes(Am, -1, -2) + (np.eye(m, dtype=bool) & ~W[:, :, None])
    JmD = J0 - D1
    Y = np.linalg.solve(G, Am @ JmD + D2)
    return JmD - np.swapaxes(Am, -1, -2) @ Y
