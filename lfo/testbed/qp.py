"""lfo's barrier QP solved by cvxopt, for the Robotarium (which has no quadprog).

:func:`barrier_filter_cvxopt` is :func:`lfo.world.robot.barrier_filter` with the solver
swapped: the same fast path (the wheel-projected nominal command, returned as it is
when it satisfies the pair and wall rows: then it is the QP's solution), the same
rows (:func:`lfo.world.robot.barrier_constraints`), the same check of the solution
against every row and the same safe stop on failure.  cvxopt's interior-point QP runs
at tolerances 1e-10 (the Robotarium's own barrier uses 1e-2): measured against
quadprog on the 340 QP solves of demonstration mission 0 (3 episodes), the solutions
agree to 2.0e-6 m/s, same statuses, 2.7 ms a solve (tests/test_testbed.py requires
1e-5 on another mission's states).

``lfo robotarium export`` copies this function's source into the exported
``lfo_runtime/world/robot.py`` as its ``barrier_filter``; it uses only names of that
module, numpy and cvxopt.
"""
from __future__ import annotations

import numpy as np

from ..world.robot import QP_INFEASIBLE, QP_OK, BarrierResult, _projected_nominal, barrier_constraints


def barrier_filter_cvxopt(u_nom: np.ndarray, pose: np.ndarray, barrier, arena, robot,
                          tol: float = 1e-7) -> BarrierResult:
    """:func:`lfo.world.robot.barrier_filter`, the QP solved by cvxopt (tolerances 1e-10):
    min ||u - u_nom||^2 s.t. A u <= b; a solution violating a row beyond ``tol`` (or no
    solution) yields the safe stop with status QP_INFEASIBLE.  Inputs are not modified."""
    n = pose.shape[0]
    projected, safe = _projected_nominal(u_nom, pose, barrier, arena, robot)
    if safe:  # then it is the QP's solution
        return BarrierResult(np.array(projected), QP_OK, False)
    from cvxopt import matrix, solvers
    qp = barrier_constraints(pose, barrier, arena, robot)
    q = -np.ascontiguousarray(u_nom, dtype=float).reshape(-1)
    options = {"show_progress": False, "abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10, "maxiters": 200}
    try:
        sol = solvers.qp(matrix(np.eye(2 * n)), matrix(q), matrix(qp.A), matrix(qp.b), options=options)
    except (ValueError, ArithmeticError):  # cvxopt: rank or singular KKT system
        return BarrierResult(np.zeros((n, 2)), QP_INFEASIBLE, True)
    if sol["x"] is None or sol["status"] not in ("optimal", "unknown"):
        return BarrierResult(np.zeros((n, 2)), QP_INFEASIBLE, True)
    u = np.array(sol["x"]).reshape(-1)
    scale = 1.0 + np.abs(qp.b)
    if not np.all(qp.A @ u - qp.b <= tol * scale):  # "unknown" (iteration cap) passes only if it is feasible
        return BarrierResult(np.zeros((n, 2)), QP_INFEASIBLE, True)
    return BarrierResult(u.reshape(n, 2), QP_OK, True)
