# The independent reference: the same SDP written in cvxpy and solved by Clarabel (test and bench only).
"""cvxpy + Clarabel solution of the grasp problem, with no code shared with
the optimizer: the blocks P_i are symmetric cvxpy variables constrained to
the pattern of (3), the wrench balance (1) is written on their entries, and
the costs use cvxpy's ``tr_inv`` and ``log_det`` atoms. For Psi there is
also the strongest peer, the same problem on second-order and exponential
cones (:func:`reference_solve_cones`)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

CLARABEL_SETTINGS = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10,
                     "tol_ktratio": 1e-9, "max_iter": 400}


@dataclass(frozen=True)
class ReferenceSolution:
    """forces: (3N,) in N; total_s: cvxpy build and solve, s; solver_s: Clarabel alone, s."""

    forces: np.ndarray
    cost: float
    total_s: float
    solver_s: float


def reference_solve(problem, cost: str) -> ReferenceSolution:
    """Minimise Phi ("phi") or Psi ("psi") for a GraspProblem with Clarabel."""
    import cvxpy as cp

    n = problem.n_contacts
    blocks = [cp.Variable((3, 3), symmetric=True) for _ in range(n)]
    constraints = []
    for block in blocks:
        constraints += [block[0, 1] == 0, block[0, 0] == block[1, 1], block[0, 0] == block[2, 2]]
    forces = cp.hstack([entry for i, block in enumerate(blocks)
                        for entry in (block[0, 0] / problem.mu[i], block[0, 2], block[1, 2])])
    constraints.append(problem.grasp_matrix @ forces == -problem.external_wrench)
    objective = sum(cp.trace(problem.wp[i] @ blocks[i]) for i in range(n))
    if cost == "phi":
        for i, block in enumerate(blocks):
            inverse_root = np.linalg.inv(np.linalg.cholesky(problem.wi[i]))
            objective += cp.tr_inv(inverse_root @ block @ inverse_root.T)
    else:
        objective -= sum(cp.log_det(block) for block in blocks)
    return _solved(cp.Problem(cp.Minimize(objective), constraints), forces, "Clarabel")


def reference_solve_cones(problem) -> ReferenceSolution:
    """Minimise Psi for a GraspProblem with Clarabel on second-order and
    exponential cones instead of the SDP form.

    Block i of (3) is ``a I + S(t)`` with ``a = mu_i c_i1`` and ``t = (c_i2,
    c_i3)``; its determinant is ``a (a^2 - |t|^2)``. With ``s^2 <= a^2 - |t|^2``
    (the cone ``|(t, s)| <= a``), ``-log det P_i = -log a - 2 log s`` at the
    optimum, and ``Tr(Wp_i P_i)`` is linear in (a, t)."""
    import cvxpy as cp

    n = problem.n_contacts
    forces = cp.Variable(3 * n)
    slack = cp.Variable(n)
    constraints = [problem.grasp_matrix @ forces == -problem.external_wrench]
    objective = 0
    for i in range(n):
        a, x, y = problem.mu[i] * forces[3 * i], forces[3 * i + 1], forces[3 * i + 2]
        weight = problem.wp[i]
        objective += (a * np.trace(weight) + 2 * weight[0, 2] * x + 2 * weight[1, 2] * y
                      - cp.log(a) - 2 * cp.log(slack[i]))
        constraints.append(cp.SOC(a, cp.hstack([x, y, slack[i]])))
    return _solved(cp.Problem(cp.Minimize(objective), constraints), forces, "Clarabel (cones)")


def _solved(program, forces, name: str) -> ReferenceSolution:
    """Solve a cvxpy ``program`` with Clarabel, timed; ``forces`` its (3N,)
    force variable; raises RuntimeError (naming ``name``) unless optimal."""
    import cvxpy as cp

    start = time.perf_counter()
    program.solve(solver=cp.CLARABEL, **CLARABEL_SETTINGS)
    total = time.perf_counter() - start
    if program.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"{name}: status {program.status}")
    return ReferenceSolution(np.asarray(forces.value, float), float(program.value), total,
                             float(program.solver_stats.solve_time))
