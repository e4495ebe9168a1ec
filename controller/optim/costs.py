# The costs Phi (6) and Psi (7), their gradients (9), (10) and Hessian-vector products.
"""Grasp costs on the positive definite blocks of (3).

Both costs are block-separable, with weight blocks ``Wp_i``, ``Wi_i`` per
contact (N, 3, 3). All functions take forces (N, 3) in N and return blocks
(N, 3, 3) in the P coordinates, or (N, 3) in force coordinates.

    Phi(P) = Tr(Wp P + Wi P^-1)                 # (6)
    Psi(P) = Tr(Wp P) - log det P               # (7)
"""

from __future__ import annotations

import numpy as np

from . import cone
from .errors import MethodError
from .line_search import LineFunction, quadratic_forms


class Cost:
    """A barrier cost on the blocks of (3); subclasses fix the barrier."""

    name = ""
    #: True for Phi's Tr(Wi P^-1), False for Psi's -log det P.
    inverse_barrier = False

    def __init__(self, mu: np.ndarray, wp: np.ndarray, wi: np.ndarray):
        self.mu = mu
        self.wp = wp
        self.wi = wi
        self.scale = np.column_stack([mu, np.ones_like(mu), np.ones_like(mu)])
        self.linear_gradient = cone.force_gradient(wp, mu).ravel()
        self.forms = quadratic_forms(wi if self.inverse_barrier else None, mu.shape[0])

    def value(self, forces: np.ndarray) -> float:
        """Cost at forces (N, 3); +inf outside the open cones."""
        raise NotImplementedError

    def euclidean_gradient(self, forces: np.ndarray) -> np.ndarray:
        """Euclidean gradient blocks (N, 3, 3) with respect to P."""
        raise NotImplementedError

    def hessian_vector_product(self, forces: np.ndarray, step_blocks: np.ndarray) -> np.ndarray:
        """Euclidean Hessian applied to symmetric blocks D (N, 3, 3)."""
        raise NotImplementedError

    def whitened_terms(self, root: np.ndarray, inverse_root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Euclidean gradient in whitened coordinates, ``P^1/2 grad P^1/2
        = linear - barrier``, as its two terms (N, 3, 3) each: ``P^1/2 Wp P^1/2``
        and the barrier's, given ``root`` = P^1/2 and ``inverse_root`` = P^-1/2."""
        return cone.block_product(cone.block_product(root, self.wp), root), self._whitened_barrier(inverse_root)

    def _whitened_barrier(self, inverse_root: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def line(self, forces: np.ndarray, direction: np.ndarray) -> LineFunction:
        """The cost along ``forces + alpha direction``, direction (N, 3)."""
        return LineFunction(forces, direction, self.scale, self.linear_gradient, self.forms)

    def riemannian_gradient(self, forces: np.ndarray) -> np.ndarray:
        """Gradient in the metric (8): ``P grad P`` per block, (9) and (10)."""
        blocks = cone.embed(forces, self.mu)
        return blocks @ self.euclidean_gradient(forces) @ blocks

    def force_gradient(self, forces: np.ndarray) -> np.ndarray:
        """Gradient with respect to the forces (N, 3), cost units per N."""
        return cone.force_gradient(self.euclidean_gradient(forces), self.mu)

    def _weight_term(self, forces: np.ndarray) -> float:
        return float(forces.ravel() @ self.linear_gradient)


class InverseBarrierCost(Cost):
    """Phi (6): ``Tr(Wp P + Wi P^-1)``."""

    name = "phi"
    inverse_barrier = True

    def value(self, forces: np.ndarray) -> float:
        if not cone.is_strictly_feasible(forces, self.mu):
            return np.inf
        barrier = np.einsum("nij,nji->", self.wi, cone.inverse(forces, self.mu))
        return self._weight_term(forces) + float(barrier)

    def euclidean_gradient(self, forces: np.ndarray) -> np.ndarray:
        p_inverse = cone.inverse(forces, self.mu)
        return self.wp - cone.block_product(cone.block_product(p_inverse, self.wi), p_inverse)

    def hessian_vector_product(self, forces: np.ndarray, step_blocks: np.ndarray) -> np.ndarray:
        p_inverse = cone.inverse(forces, self.mu)
        inner = p_inverse @ self.wi @ p_inverse
        return p_inverse @ step_blocks @ inner + inner @ step_blocks @ p_inverse

    def _whitened_barrier(self, inverse_root: np.ndarray) -> np.ndarray:
        # P^1/2 (P^-1 Wi P^-1) P^1/2
        return cone.block_product(cone.block_product(inverse_root, self.wi), inverse_root)


class LogDetBarrierCost(Cost):
    """Psi (7): ``Tr(Wp P) - log det P`` (self-concordant)."""

    name = "psi"

    def value(self, forces: np.ndarray) -> float:
        log_det = cone.log_det(forces, self.mu)
        return self._weight_term(forces) - log_det if np.isfinite(log_det) else np.inf

    def euclidean_gradient(self, forces: np.ndarray) -> np.ndarray:
        return self.wp - cone.inverse(forces, self.mu)

    def hessian_vector_product(self, forces: np.ndarray, step_blocks: np.ndarray) -> np.ndarray:
        p_inverse = cone.inverse(forces, self.mu)
        return p_inverse @ step_blocks @ p_inverse

    def _whitened_barrier(self, inverse_root: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.eye(3), inverse_root.shape)  # P^1/2 P^-1 P^1/2


COSTS = {cost.name: cost for cost in (InverseBarrierCost, LogDetBarrierCost)}


def make_cost(name: str, problem) -> Cost:
    """The cost ``"phi"`` or ``"psi"`` with the weights of a GraspProblem."""
    if name not in COSTS:
        raise MethodError(f"cost: must be one of {sorted(COSTS)}, got {name!r}")
    return COSTS[name](problem.mu, problem.wp, problem.wi)
