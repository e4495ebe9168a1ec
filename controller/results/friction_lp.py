# The classic linearized-friction LP (least total normal force in inscribed friction pyramids), solved by HiGHS.
"""Linearized friction: the baseline the paper argues against.

Each friction cone ``|c_t| <= mu c_n`` is replaced by the inscribed pyramid
with ``sides`` faces: its edges lie on the cone at the angles
``2 pi j / sides`` in the tangent plane, and face j is
``cos(phi_j) c_t1 + sin(phi_j) c_t2 <= mu cos(pi / sides) c_n`` with
``phi_j = (2 j + 1) pi / sides``. The LP minimises the total normal force
``sum_i c_i1`` subject to the wrench balance ``W c = -f_ext``, with
scipy's HiGHS. Its optimum is a vertex of the feasible polytope, so it sits
on the pyramid (and where an edge is active, on the cone itself), and it can
jump from vertex to vertex as the wrench moves.
"""

from __future__ import annotations

import numpy as np

from ..optim import GraspProblem
from ..optim.errors import InfeasibleGraspError


def pyramid_rows(mu: float, sides: int) -> np.ndarray:
    """The (sides, 3) rows ``a`` of the faces ``a . (c_n, c_t1, c_t2) <= 0``."""
    if sides < 3:
        raise ValueError(f"sides: a pyramid needs at least 3 faces, got {sides}")
    angles = (2 * np.arange(sides) + 1) * np.pi / sides
    return np.column_stack([np.full(sides, -mu * np.cos(np.pi / sides)), np.cos(angles), np.sin(angles)])


def solve_friction_lp(problem: GraspProblem, sides: int, wrench: np.ndarray | None = None) -> np.ndarray:
    """Least-total-normal-force contact forces (N, 3) in N with ``sides``-sided
    pyramids, for ``wrench`` (6,) (default the problem's external wrench).

    Raises InfeasibleGraspError when no force balances the wrench inside the
    pyramids.
    """
    from scipy.optimize import linprog

    n = problem.n_contacts
    external = problem.external_wrench if wrench is None else np.asarray(wrench, float)
    objective = np.zeros(3 * n)
    objective[0::3] = 1.0
    faces = np.zeros((n * sides, 3 * n))
    for index in range(n):
        faces[index * sides:(index + 1) * sides, 3 * index:3 * index + 3] = pyramid_rows(problem.mu[index], sides)
    bounds = [(0.0, None) if column % 3 == 0 else (None, None) for column in range(3 * n)]
    result = linprog(objective, A_ub=faces, b_ub=np.zeros(n * sides), A_eq=problem.grasp_matrix,
                     b_eq=-external, bounds=bounds, method="highs")
    if result.status != 0:
        raise InfeasibleGraspError(f"friction LP with {sides}-sided pyramids: {result.message}")
    return result.x.reshape(n, 3)
