# Projected Newton recursion for Phi (6) and Psi (7) in the reduced force coordinates of W c = -f_ext.
"""Newton's method on the affine set, with the exact Hessian (beyond the paper).

On the affine set ``c = c0 + Z y`` (Z: the orthonormal null basis (3N, k) of
:class:`projection.AffineSet`, k = 3N - rank W) the cost has gradient
``Z' g`` and Hessian ``Z' H Z`` in y, with g (3N,) and H (3N, 3N) its
gradient and Hessian in the forces. One step solves the reduced KKT system
of ``min f(c) s.t. W c = -f_ext``,

    (Z' H Z) dy = -Z' g,      d = Z dy,                               # Newton

and moves to ``c + alpha d`` with alpha the exact minimiser of the cost on
the line (:mod:`line_search`, closed form per contact): every iterate
strictly inside the cones, the cost never increasing. The line search runs
on [0, inf) when the full step lies in the unit Dikin ellipsoid of the
cones' barrier (``|d|_P <= 1`` in the metric (8)), else on [0, 1 / |d|_P]:
far from the optimum the step stays in that ellipsoid, as Dikin's does
(an unbounded search there jumps next to a cone's edge, where the steps
shrink: on ill-conditioned weights Psi then ran 500 steps 12 % above its
optimum). Near the optimum alpha -> 1 and the convergence is quadratic.

The Hessian in the forces. ``P_i = sum_j c_ij E_j`` is linear in c_i
(:mod:`cone`), so H is block diagonal, 3 x 3 per contact,
``H_i[j, k] = D^2 f(P_i)[E_j, E_k]`` with ``A_k = P^-1 E_k``:

* Psi (7), ``-log det P``: ``Tr(P^-1 E_j P^-1 E_k) = Tr(A_j A_k)``;
* Phi (6), ``Tr(Wi P^-1)``: ``Tr(E_j (P^-1 E_k M + M E_k P^-1))
  = T[j, k] + T[k, j]``, ``T[j, k] = Tr(A_k B_j)``, ``B_j = M E_j``,
  ``M = P^-1 Wi P^-1`` (the Hessian-vector product of :mod:`costs`);
* ``Tr(Wp P)`` is linear: no Hessian.

Units: H_i in cost units per N^2 (the solve runs in normalised units,
:mod:`scaling`); d in N; alpha dimensionless (1 is the full Newton step).

For Psi the Hessian is the metric (8), so Newton's direction is ``-V`` of
(13) and Dikin (26) is this method with its step normalised to the Dikin
ellipsoid; for Phi, (25) follows the metric gradient and converges
linearly, Newton quadratically.

Fallback: when Cholesky meets a pivot that is not positive (``Z' H Z``
not positive definite to working precision; both Hessians are positive
definite inside the cones when ``Wi > 0``), the step is the projected
gradient ``dy = -Z' g`` with the same exact line search: still a descent
step, so the guarantees hold.

Every sum here runs in a fixed order (elementwise operations, Python's
``sum`` from the first term), so that the compiled kernels
(:func:`kernels.newton_step`) reproduce the iterates to rounding.
"""

from __future__ import annotations

import numpy as np

from . import cone
from .costs import Cost
from .line_search import minimize_on_line
from .projection import AffineSet


def _times_embedding(blocks: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """``X E_k`` for blocks X (N, 3, 3) and k = 1, 2, 3 (axis 1): (N, 3, 3, 3).
    E_1 = mu I scales X; E_2 = e1 e3' + e3 e1' and E_3 = e2 e3' + e3 e2'
    move columns of X (exact, no rounding)."""
    out = np.zeros((blocks.shape[0], 3, 3, 3))
    out[:, 0] = mu[:, None, None] * blocks
    out[:, 1, :, 0], out[:, 1, :, 2] = blocks[:, :, 2], blocks[:, :, 0]
    out[:, 2, :, 1], out[:, 2, :, 2] = blocks[:, :, 2], blocks[:, :, 1]
    return out


def _trace_products(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``T[j, k] = Tr(left_k right_j)`` (N, 3, 3) for left, right (N, 3, 3, 3),
    summed over ``(r, c)`` in row-major order: ``sum left_k[r, c] right_j[c, r]``."""
    return sum(left[:, None, :, r, c] * right[:, :, None, c, r] for r in range(3) for c in range(3))


def cost_hessian(cost: Cost, forces: np.ndarray) -> np.ndarray:
    """The exact Hessian blocks ``H_i`` (N, 3, 3) of the cost in the forces
    (N, 3), N, strictly inside the cones; cost units per N^2."""
    p_inverse = cone.inverse(forces, cost.mu)
    left = _times_embedding(p_inverse, cost.mu)  # A_k = P^-1 E_k
    if not cost.inverse_barrier:
        return _trace_products(left, left)  # Tr(A_k A_j)
    inner = cone.block_product(cone.block_product(p_inverse, cost.wi), p_inverse)  # M = P^-1 Wi P^-1
    products = _trace_products(left, _times_embedding(inner, cost.mu))  # Tr(A_k B_j)
    return products + products.transpose(0, 2, 1)


def metric_norm(forces: np.ndarray, direction: np.ndarray, mu: np.ndarray) -> float:
    """``|d|_P`` (8) of a direction (N, 3) N at forces (N, 3): the root of
    ``sum_i d_i' H_i d_i`` with H_i the blocks of log det's Hessian, summed
    contact by contact in the order (j, k), as the kernel does."""
    left = _times_embedding(cone.inverse(forces, mu), mu)
    hessian = _trace_products(left, left)
    total = 0.0
    for i in range(forces.shape[0]):
        for j in range(3):
            for k in range(3):
                total += direction[i, j] * hessian[i, j, k] * direction[i, k]
    return float(np.sqrt(total))


def step_bound(norm: float) -> float:
    """The line search's upper end for a Newton step of metric norm ``norm``:
    none inside the unit Dikin ellipsoid, else its boundary."""
    return 1.0 / norm if norm > 1.0 else np.inf


def block_times_basis(hessian: np.ndarray, null_basis: np.ndarray) -> np.ndarray:
    """``blockdiag(H_i) Z`` (3N, k) for blocks (N, 3, 3) and Z (3N, k)."""
    n = hessian.shape[0]
    rows = null_basis.reshape(n, 3, -1)
    return sum(hessian[:, :, j, None] * rows[:, None, j, :] for j in range(3)).reshape(3 * n, -1)


def transposed_product(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``left' right`` for left (m, k) and right (m, l), summed over the m
    rows in order (the kernel's loop)."""
    total = np.zeros((left.shape[1], right.shape[1]))
    for row in range(left.shape[0]):
        total = total + left[row, :, None] * right[row, None, :]
    return total


def cholesky_solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """x with ``matrix x = rhs`` for a symmetric positive definite (k, k)
    matrix (its lower triangle is read), by Cholesky ``L L'``; None when a
    pivot is not positive (not positive definite to working precision).
    Outer-product Cholesky, then forward and back substitution by columns:
    each entry accumulates its terms in increasing index (back substitution:
    decreasing), as the kernel's loops do."""
    k = matrix.shape[0]
    remainder = matrix.copy()
    factor = np.zeros_like(matrix)
    for j in range(k):
        pivot = remainder[j, j]
        if not (pivot > 0 and np.isfinite(pivot)):
            return None
        factor[j, j] = np.sqrt(pivot)
        factor[j + 1:, j] = remainder[j + 1:, j] / factor[j, j]
        remainder[j + 1:, j + 1:] = remainder[j + 1:, j + 1:] - factor[j + 1:, j, None] * factor[None, j + 1:, j]
    solution = rhs.copy()
    for j in range(k):  # L z = rhs
        solution[j] = solution[j] / factor[j, j]
        solution[j + 1:] = solution[j + 1:] - factor[j + 1:, j] * solution[j]
    for j in range(k - 1, -1, -1):  # L' x = z
        solution[j] = solution[j] / factor[j, j]
        solution[:j] = solution[:j] - factor[j, :j] * solution[j]
    return solution


class NewtonRecursion:
    """The projected Newton step map for one grasp and cost (Phi or Psi).

    form: "reduced" only (Newton works in the null-space coordinates y).
    """

    def __init__(self, cost: Cost, affine: AffineSet, form: str = "reduced"):
        if form != "reduced":
            raise ValueError(f"form: Newton runs the reduced form only, got {form!r}")
        self.cost = cost
        self.affine = affine
        self.form = form
        self.null_basis = affine.null_basis

    def direction(self, forces: np.ndarray, force_gradient: np.ndarray) -> tuple[np.ndarray, bool]:
        """Newton's direction ``d = Z dy`` (N, 3) in N at forces (N, 3), given
        the force gradient g (N, 3), and whether it is Newton's (False: the
        projected gradient of the fallback)."""
        basis = self.null_basis
        if basis.shape[1] == 0:  # one contact: the affine set is a point
            return np.zeros_like(forces), True
        reduced_gradient = transposed_product(basis, force_gradient.reshape(-1, 1))[:, 0]  # Z' g
        reduced_hessian = transposed_product(basis, block_times_basis(cost_hessian(self.cost, forces), basis))
        step = cholesky_solve(reduced_hessian, -reduced_gradient)
        newton = step is not None
        if not newton:
            step = -reduced_gradient
        direction = sum(basis[:, a] * step[a] for a in range(basis.shape[1]))  # Z dy
        return direction.reshape(-1, 3), newton

    def step(self, forces: np.ndarray, gradient: np.ndarray,
             force_gradient: np.ndarray) -> tuple[np.ndarray, float, float]:
        """One Newton step from forces (N, 3) with the exact line search;
        returns (new forces, alpha, cost change)."""
        direction, _ = self.direction(forces, force_gradient)
        line = self.cost.line(forces, direction)
        alpha = minimize_on_line(line, step_bound(metric_norm(forces, direction, self.cost.mu)))
        return forces + alpha * direction, alpha, line.change(alpha)
