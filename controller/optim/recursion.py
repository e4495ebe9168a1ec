# The standard recursion (17): projected Euclidean gradient steps with Q-bar precomputed.
"""Recursion (17) for constant W.

    vec(P_{k+1}) = vec(P_k) - alpha_k Q-bar vec(grad(P_k))          # (17)

with grad = Wp - P^-1 Wi P^-1 for Phi (the paper's form) or Wp - P^-1 for
Psi (the same projected Euclidean step on Psi). Q-bar depends only on the
grasp, so it is built once; alpha_k is the exact minimiser along the line
(:mod:`line_search`), which keeps P > 0.

Two forms give the same iterates: ``literal`` multiplies vec(P) of length
n^2 by the (n^2, n^2) Q-bar of the paper; ``reduced`` uses the (3N, 3N)
projector in force coordinates.

Its rounding floor (:meth:`ProjectedGradientRecursion.at_rounding_floor`):
the line search sees descent through the slope ``b' d`` of the force
gradient b along the computed direction ``d = -Q-bar b``, exactly
``-|Q b|^2``. The computed d leaves the null space of W by up to
``e |b|`` (e: :attr:`~ProjectedGradientRecursion.projection_error`), and
that part of d meets the large part of b outside the null space: the slope
is known only to ``e |b| (|b_p| + |b_i|)``, b_p and b_i the force gradients
of the weight and barrier terms. Below that no step can be shown to lower
the cost: the relative stationarity of (17) has a floor of about
``sqrt(e)``, not e.
"""

from __future__ import annotations

import numpy as np

from . import cone
from .costs import Cost
from .line_search import minimize_on_line
from .projection import (AffineSet, block_diagonal, blocks_of, literal_constraints,
                         literal_euclidean_projector)

FORMS = ("reduced", "literal")


def check_form(form: str) -> None:
    """Refuse a projector form other than "reduced" or "literal"."""
    if form not in FORMS:
        raise ValueError(f"form: must be one of {FORMS}, got {form!r}")


class ProjectedGradientRecursion:
    """The step map of (17) for one grasp and cost; Q-bar precomputed.

    form: "reduced" (3N x 3N projector) or "literal" (n^2 x n^2 Q-bar).
    """

    def __init__(self, cost: Cost, affine: AffineSet, form: str = "reduced"):
        check_form(form)
        self.cost = cost
        self.affine = affine
        self.form = form
        self.projector = (affine.euclidean_projector if form == "reduced"
                          else literal_euclidean_projector(literal_constraints(affine)[0]))
        self.projection_error = projection_error(affine, self.projector.shape[1])

    def direction(self, gradient: np.ndarray, force_gradient: np.ndarray) -> np.ndarray:
        """``-Q-bar vec(grad)`` in force coordinates (N, 3)."""
        if self.form == "reduced":
            return -(self.projector @ force_gradient.ravel()).reshape(-1, 3)
        full = -block_diagonal(gradient)
        projected = (self.projector @ full.ravel(order="F")).reshape(full.shape, order="F")
        return cone.forces_of(blocks_of(projected), self.cost.mu)

    def at_rounding_floor(self, forces: np.ndarray) -> bool:
        """Whether (17)'s descent at forces (N, 3) is within the rounding of
        its slope: ``|d|^2 <= e |b| (|b_p| + |b_i|)`` with d
        the computed direction (``|d|^2`` is the exact descent rate ``|Q b|^2``
        to rounding), b the force gradient, b_p, b_i its weight and barrier
        terms and e :attr:`projection_error`. Called once, when a step fails
        to lower the cost; the compiled and numpy steps reach the same
        iterate, and this test is the same numpy code for both."""
        gradient = self.cost.euclidean_gradient(forces)
        force_gradient = cone.force_gradient(gradient, self.cost.mu)
        direction = self.direction(gradient, force_gradient)
        weight_term = self.cost.linear_gradient
        terms = np.linalg.norm(weight_term) + np.linalg.norm(weight_term - force_gradient.ravel())
        slope_rounding = self.projection_error * np.linalg.norm(force_gradient) * terms
        return float(np.sum(direction * direction)) <= slope_rounding

    def step(self, forces: np.ndarray, gradient: np.ndarray,
             force_gradient: np.ndarray) -> tuple[np.ndarray, float, float]:
        """One step of (17) from forces (N, 3); returns (new forces, alpha, cost change)."""
        direction = self.direction(gradient, force_gradient)
        line = self.cost.line(forces, direction)
        alpha = minimize_on_line(line)
        return forces + alpha * direction, alpha, line.change(alpha)


def projection_error(affine: AffineSet, length: int) -> float:
    """How far a computed ``Q-bar b`` can leave the null space of W,
    relative to |b|: the projector's own leak ``|C Q-bar|_2`` (C: the
    orthonormal rows of W's row space, so this is the norm of the part of
    Q-bar's columns outside the null space) plus the rounding of the
    product, ``length eps | |Q-bar| |_2`` (the standard bound of a
    matrix-vector product of that length), with the reduced Q-bar; length:
    the product's (3N reduced, (3N)^2 literal)."""
    projector = affine.euclidean_projector
    leak = np.linalg.norm(affine.constraint @ projector, 2)
    return float(leak + length * np.finfo(float).eps * np.linalg.norm(np.abs(projector), 2))
