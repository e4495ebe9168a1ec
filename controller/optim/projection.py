# The affine set W c = -f_ext, its projectors Q-bar (14, 17) and Q (13), literal and reduced.
"""Projections onto the feasible affine set.

The constraints (4) on vec(P) are the structure of (3) plus the wrench
balance (1). In force coordinates the structure is built in, and the affine
set is ``{c : W c = -f_ext}`` of dimension ``3N - rank W`` (3N - 6 for a
force-closure grasp). Two forms of each projector:

* reduced (:class:`AffineSet`): 3N x 3N, in force coordinates, using the
  block structure; what the controller runs.
* literal (:func:`literal_constraints`, :func:`literal_euclidean_projector`,
  :func:`literal_riemannian_projector`): ``A`` (m, n^2) and projectors
  (n^2, n^2) on vec(P) exactly as the paper writes them, n = 3N,
  m = 9N^2 - 3N + rank W.

The wrench rows use an orthonormal basis of W's row space, so ``A`` has full
row rank even for grasps with rank W < 6 (two fingers).
"""

from __future__ import annotations

import functools

import numpy as np

from . import cone
from .errors import InfeasibleGraspError
from .grasp import GraspProblem

#: Relative singular value below which W is taken to lose rank.
RANK_TOLERANCE = 1e-10
#: Largest wrench component outside the range of W accepted, relative to |f_ext|.
WRENCH_RANGE_TOLERANCE = 1e-9


class AffineSet:
    """``{c : W c = -f_ext}`` and the reduced projectors in force coordinates.

    constraint: (r, 3N) orthonormal rows spanning W's row space, r = rank W.
    target: (r,) right-hand side, so ``constraint @ c = target`` is (1).
    euclidean_projector: (3N, 3N) Q-bar in force coordinates: maps a force
    gradient b to the force coordinates of ``Q-bar vec(B^-T b)``.
    null_basis: (3N, 3N - r) orthonormal basis Z of the directions with
    W d = 0; a direction ``Z y`` keeps the balance (1) to rounding.
    """

    def __init__(self, problem: GraspProblem):
        grasp, wrench = problem.grasp_matrix, problem.external_wrench
        left, singular, right = np.linalg.svd(grasp, full_matrices=False)
        rank = int(np.sum(singular > RANK_TOLERANCE * singular[0]))
        self.rank = rank
        self.mu = problem.mu
        self.constraint = right[:rank]
        self._range = left[:, :rank]
        self._singular = singular[:rank]
        self.target = self.target_for(wrench)
        self.metric = cone.frobenius_metric(problem.mu)
        # C-contiguous, as the compiled kernels hold it: for k = 1 numpy's matmul with Z is a gemv, and
        # OpenBLAS rounds a strided x (increment 3N) differently from a contiguous one
        self.null_basis = np.ascontiguousarray(np.linalg.qr(self.constraint.T, mode="complete")[0][:, rank:])

    @functools.cached_property
    def euclidean_projector(self) -> np.ndarray:
        """Q-bar (3N, 3N), built on first use: (17) and the flows need it, Dikin and Newton do not."""
        return _metric_projector(self.constraint, 1.0 / self.metric)

    def target_for(self, wrench: np.ndarray) -> np.ndarray:
        """The right-hand side (r,) of ``constraint @ c = target`` for another
        external wrench (6,); raises InfeasibleGraspError if W cannot make it."""
        outside = wrench - self._range @ (self._range.T @ wrench)
        if np.linalg.norm(outside) > WRENCH_RANGE_TOLERANCE * max(1.0, np.linalg.norm(wrench)):
            raise InfeasibleGraspError(
                f"external_wrench: component {np.linalg.norm(outside):.3g} lies outside the "
                f"range of the grasp matrix (rank {self.rank}); no contact forces balance it")
        return -(self._range.T @ wrench) / self._singular

    def shift(self, old_wrench: np.ndarray, new_wrench: np.ndarray) -> np.ndarray:
        """The least change of forces (N, 3), in N, that moves a balance of
        ``old_wrench`` to one of ``new_wrench``."""
        return (self.shift_matrix() @ (np.asarray(new_wrench, float) - old_wrench)).reshape(-1, 3)

    def shift_matrix(self) -> np.ndarray:
        """(3N, 6) S with ``shift(old, new) = S (new - old)``: the least force
        change per unit of wrench change."""
        return -self.constraint.T @ (self._range / self._singular).T

    @property
    def dimension(self) -> int:
        """Dimension of the affine set, 3N - rank W."""
        return self.constraint.shape[1] - self.rank

    def project(self, forces: np.ndarray) -> np.ndarray:
        """Closest point (N, 3) of the affine set to forces (N, 3), in N."""
        flat = forces.ravel()
        return (flat - self.constraint.T @ (self.constraint @ flat - self.target)).reshape(-1, 3)

    def euclidean_direction(self, force_gradient: np.ndarray) -> np.ndarray:
        """Steepest descent in the Frobenius metric of vec(P), projected by
        Q-bar, in force coordinates (N, 3): the direction of (14) and (17)."""
        return -(self.euclidean_projector @ force_gradient.ravel()).reshape(-1, 3)

    def riemannian_direction(self, whitened_basis: np.ndarray,
                             whitened_gradient: np.ndarray) -> tuple[np.ndarray, float]:
        """The constrained Riemannian gradient ``V = Q vec(P grad P)`` of (13)
        in force coordinates (N, 3), and its norm ``|V|_P`` in the metric (8).

        whitened_basis: (N, 3, 3, 3) :func:`cone.whitened_basis`, F;
        whitened_gradient: (N, 3, 3) ``P^1/2 grad P^1/2``, w.
        Q is the projection onto the affine set orthogonal in the metric, so
        ``V = Z y`` with y the least-squares solution of ``F Z y = w``: QR of
        the whitened F Z (the Cholesky factor of ``Z' M Z`` without forming
        it, so the condition number is not squared), SVD least squares when
        R is singular to working precision. V lies in the null space of W by
        construction, and ``|V|_P = |F Z y|`` is a norm, never the root of a
        rounded negative number.
        """
        n = whitened_basis.shape[0]
        columns = whitened_basis.reshape(n, 3, 9).transpose(0, 2, 1)  # (N, 9, 3): F per contact
        matrix = (columns @ self.null_basis.reshape(n, 3, -1)).reshape(9 * n, -1)
        coefficients = _least_squares(matrix, whitened_gradient.reshape(-1))
        return (self.null_basis @ coefficients).reshape(n, 3), float(np.linalg.norm(matrix @ coefficients))


def _least_squares(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x minimising ``|matrix x - rhs|`` (matrix (m, k), m >= k): Householder
    QR, or SVD least squares (small singular values cut) when R is singular
    to working precision."""
    orthogonal, triangular = np.linalg.qr(matrix)
    diagonal = np.abs(np.diag(triangular))
    if diagonal.size and np.min(diagonal) > np.finfo(float).eps * matrix.shape[0] * np.max(diagonal):
        return np.linalg.solve(triangular, orthogonal.T @ rhs)
    return np.linalg.lstsq(matrix, rhs, rcond=None)[0]


def _metric_projector(constraint: np.ndarray, metric_inverse: np.ndarray) -> np.ndarray:
    """``M^-1 - M^-1 C' (C M^-1 C')^-1 C M^-1``: maps a gradient to the
    M-orthogonal projection of the M-gradient onto ``null(C)``.

    metric_inverse: (k,) diagonal or (k, k) matrix M^-1.
    """
    if metric_inverse.ndim == 1:
        metric_inverse = np.diag(metric_inverse)
    scaled = constraint @ metric_inverse
    return metric_inverse - scaled.T @ np.linalg.solve(scaled @ constraint.T, scaled)


def literal_constraints(affine: AffineSet) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (m, n^2) and ``q`` (m,) of (4) on vec(P), column-major vec.

    Rows: every entry outside the diagonal blocks is zero; in each block the
    (1, 2) and (2, 1) entries are zero, the diagonal is constant and the
    block is symmetric; then the wrench balance (1) on (P11 / mu, P13, P23).
    """
    mu = affine.mu
    n = 3 * mu.shape[0]
    rows: list[np.ndarray] = []

    def entry(row: int, column: int) -> int:
        return row + n * column

    def add(terms: dict[int, float]) -> None:
        row = np.zeros(n * n)
        for index, value in terms.items():
            row[index] += value
        rows.append(row)

    for row in range(n):
        for column in range(n):
            if row // 3 != column // 3:
                add({entry(row, column): 1.0})
    for block in range(mu.shape[0]):
        o = 3 * block
        add({entry(o, o + 1): 1.0})
        add({entry(o + 1, o): 1.0})
        add({entry(o, o): 1.0, entry(o + 1, o + 1): -1.0})
        add({entry(o, o): 1.0, entry(o + 2, o + 2): -1.0})
        add({entry(o, o + 2): 1.0, entry(o + 2, o): -1.0})
        add({entry(o + 1, o + 2): 1.0, entry(o + 2, o + 1): -1.0})
    structure_rows = len(rows)
    for coefficients in affine.constraint:
        terms: dict[int, float] = {}
        for block in range(mu.shape[0]):
            o = 3 * block
            terms[entry(o, o)] = coefficients[o] / mu[block]
            terms[entry(o, o + 2)] = coefficients[o + 1]
            terms[entry(o + 1, o + 2)] = coefficients[o + 2]
        add(terms)
    target = np.concatenate([np.zeros(structure_rows), affine.target])
    return np.array(rows), target


def literal_euclidean_projector(constraints: np.ndarray) -> np.ndarray:
    """Q-bar = I - A'(A A')^-1 A (l, l), l = n^2, of Theorem 1 and (17)."""
    return np.eye(constraints.shape[1]) - constraints.T @ np.linalg.solve(
        constraints @ constraints.T, constraints)


def literal_riemannian_projector(constraints: np.ndarray, blocks_full: np.ndarray) -> np.ndarray:
    """Q = I - (P (x) P) A' [A (P (x) P) A']^-1 A (13), for the full P (n, n)."""
    kron = np.kron(blocks_full, blocks_full)
    scaled = kron @ constraints.T
    return np.eye(constraints.shape[1]) - scaled @ np.linalg.solve(constraints @ scaled, constraints)


def block_diagonal(blocks: np.ndarray) -> np.ndarray:
    """The full (3N, 3N) matrix of blocks (N, 3, 3)."""
    n = blocks.shape[0]
    full = np.zeros((3 * n, 3 * n))
    for index in range(n):
        full[3 * index:3 * index + 3, 3 * index:3 * index + 3] = blocks[index]
    return full


def blocks_of(full: np.ndarray) -> np.ndarray:
    """The diagonal blocks (N, 3, 3) of a (3N, 3N) matrix."""
    n = full.shape[0] // 3
    return np.stack([full[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(n)])
