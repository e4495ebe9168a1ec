# Exact line search along a structured direction, in closed form per contact.
"""Cost along a line ``P + alpha D`` in closed form.

Each block of (3) is ``a I + S(x, y)`` with ``v = (a, x, y) = (mu c1, c2, c3)``,
and so is each block of a direction, with ``dv``. Its determinant is
``a (a^2 - x^2 - y^2)``, so along the line

    det(P_i + alpha D_i) = a(alpha) q(alpha),
    a(alpha) = a + alpha da,  q(alpha) = v'Jv + 2 alpha v'J dv + alpha^2 dv'J dv,

J = diag(1, -1, -1): a linear and a quadratic factor. This is the one small
eigen-decomposition per contact: the generalized eigenvalues of
``(D_i, P_i)`` are ``da / a`` and the two roots of ``q(alpha) / q(0)``, and the
largest step that keeps P > 0 is ``min(-1 / lambda)`` over negative lambda.

* Psi: ``-log det(P + alpha D) = -log det P - sum_j log(1 + alpha lambda_j)``.
* Phi: ``Tr(Wi_i (P_i + alpha D_i)^-1) = n(alpha) / (a(alpha) q(alpha))`` with
  the quadratic ``n(alpha) = (v + alpha dv)' K_i (v + alpha dv)`` from the
  adjugate of the block, K_i built from Wi_i.

The weight term ``Tr(Wp (P + alpha D))`` is linear. The barrier sends the
cost to +inf at the boundary, so the minimiser is strictly inside the cones.
"""

from __future__ import annotations

import math

import numpy as np

#: Newton stops when its step is this small relative to alpha: the minimiser
#: to machine precision (it converges quadratically, in a few steps).
STEP_TOLERANCE = 4 * np.finfo(float).eps
#: Most safeguarded Newton steps in one line search.
MAX_LINE_ITERATIONS = 60

_J = np.array([1.0, -1.0, -1.0])


def quadratic_forms(wi: np.ndarray | None, n_contacts: int) -> np.ndarray:
    """The forms (N, k, 3, 3) in v = (mu c1, c2, c3) that the line needs:
    J (``q = v'Jv``, the radial factor of the determinant), and for Phi also
    K_i with ``Tr(Wi_i adj(P_i)) = v' K_i v`` (wi given; None for Psi)."""
    radial = np.tile(np.diag(_J), (n_contacts, 1, 1))
    if wi is None:
        return radial[:, None]
    adjugate = np.empty_like(wi)
    adjugate[:, 0, 0] = wi[:, 0, 0] + wi[:, 1, 1] + wi[:, 2, 2]
    adjugate[:, 1, 1] = -wi[:, 1, 1]
    adjugate[:, 2, 2] = -wi[:, 0, 0]
    adjugate[:, 0, 1] = adjugate[:, 1, 0] = -wi[:, 0, 2]
    adjugate[:, 0, 2] = adjugate[:, 2, 0] = -wi[:, 1, 2]
    adjugate[:, 1, 2] = adjugate[:, 2, 1] = wi[:, 0, 1]
    return np.stack([radial, adjugate], axis=1)


def _bilinear(pair: np.ndarray, forms: np.ndarray) -> np.ndarray:
    """``pair' F pair`` (N, k, 2, 2) for pair (N, 3, 2) and forms F (N, k, 3, 3),
    summed in a fixed order (elementwise operations, so that the compiled
    kernel reproduces it bit for bit): ``sum_c (sum_r pair_r F_rc) pair_c``."""
    rows = sum(pair[:, None, r, :, None] * forms[:, :, r, None, :] for r in range(3))  # (N, k, 2, 3)
    return sum(rows[..., c, None] * pair[:, None, None, c, :] for c in range(3))


class LineFunction:
    """``phi(alpha) - phi(0)`` along ``forces + alpha direction``.

    forces, direction: (N, 3) in N.
    scale: (N, 3) columns (mu, 1, 1), so ``forces * scale`` is v = (a, x, y).
    linear_gradient: (3N,) gradient in forces of the weight term Tr(Wp P).
    forms: :func:`quadratic_forms` of the cost (one form for Psi, two for Phi).
    The per-contact coefficients come from one batched product; the scalar
    functions are evaluated in plain Python, which for a hand's few contacts
    is several times faster than numpy calls on arrays of a few elements.
    """

    def __init__(self, forces: np.ndarray, direction: np.ndarray, scale: np.ndarray,
                 linear_gradient: np.ndarray, forms: np.ndarray):
        self.slope = float(direction.ravel() @ linear_gradient)
        pair = np.array([forces * scale, direction * scale]).transpose(1, 2, 0)
        # per contact and form F: [[v'Fv, v'F dv], [dv'F v, dv'F dv]]
        products = _bilinear(pair, forms).tolist()
        self.is_log_det = forms.shape[1] == 1
        eigenvalues = []
        terms = []
        for (a0, da), ((q0, q1), (_, q2)), *adjugate in zip(pair[:, 0].tolist(), *zip(*products)):
            # roots of 1 + 2 h alpha + p alpha^2 = (1 + l1 alpha)(1 + l2 alpha): the larger
            # from the formula, the smaller from l1 l2 = p (no cancellation)
            half, product = q1 / q0, q2 / q0
            larger = half + math.copysign(math.sqrt(max(half * half - product, 0.0)), half)
            eigenvalues += [da / a0, larger, product / larger if larger else 0.0]
            if adjugate:
                (n0, n1), (_, n2) = adjugate[0]
                terms.append((n0, 2 * n1, n2, a0, da, q0, 2 * q1, q2))
        negative = [-1.0 / value for value in eigenvalues if value < 0]
        self.max_step = min(negative) if negative else math.inf
        self._terms = eigenvalues if self.is_log_det else terms

    def change(self, alpha: float) -> float:
        """Cost change phi(alpha) - phi(0); +inf at or beyond the boundary."""
        if not 0 <= alpha < self.max_step:
            return np.inf
        if self.is_log_det:
            return self.slope * alpha - sum(math.log1p(alpha * value) for value in self._terms)
        total = 0.0
        for n0, n1, n2, a0, da, q0, q1, q2 in self._terms:
            # n(alpha) / d(alpha) - n0 / d0 with d = a q, as one fraction whose numerator is
            # expanded in alpha: the barrier's value cancels exactly instead of in rounding
            d0 = a0 * q0
            numerator = alpha * ((n1 * d0 - n0 * (da * q0 + a0 * q1))
                                 + alpha * ((n2 * d0 - n0 * (da * q1 + a0 * q2)) - alpha * n0 * da * q2))
            total += numerator / ((a0 + alpha * da) * (q0 + alpha * (q1 + alpha * q2)) * d0)
        return self.slope * alpha + total

    def derivatives(self, alpha: float) -> tuple[float, float]:
        """First and second derivative of phi at alpha (inside the cones)."""
        first = self.slope
        second = 0.0
        if self.is_log_det:
            for value in self._terms:
                ratio = value / (1.0 + alpha * value)
                first -= ratio
                second += ratio * ratio
            return first, second
        for n0, n1, n2, a0, da, q0, q1, q2 in self._terms:
            a = a0 + alpha * da
            q = q0 + alpha * (q1 + alpha * q2)
            dq = q1 + 2 * alpha * q2
            d = a * q
            dd = da * q + a * dq
            ddd = 2 * da * dq + 2 * a * q2
            n = n0 + alpha * (n1 + alpha * n2)
            dn = n1 + 2 * alpha * n2
            term = (dn * d - n * dd) / (d * d)
            first += term
            second += (2 * n2 * d - n * ddd) / (d * d) - 2 * dd * term / d
        return first, second


def minimize_on_line(line: LineFunction, upper: float = np.inf) -> float:
    """The alpha in [0, upper] minimising the (convex) cost along the line.

    The direction must be a descent direction. The result is strictly below
    the boundary step, so the new point is strictly feasible.
    """
    boundary = line.max_step
    high = min(upper, boundary)
    if high < boundary and line.derivatives(high)[0] <= 0:
        return high
    if not np.isfinite(high):
        high = 1.0
        for _ in range(MAX_LINE_ITERATIONS):
            if not line.derivatives(high)[0] < 0:
                break
            high *= 2.0
    low, alpha = 0.0, 0.0
    for _ in range(MAX_LINE_ITERATIONS):
        derivative, curvature = line.derivatives(alpha)
        if derivative == 0:
            break
        if derivative < 0:
            low = alpha
        else:
            high = alpha
        candidate = alpha - derivative / curvature if curvature > 0 else -1.0
        if abs(candidate - alpha) <= STEP_TOLERANCE * alpha:
            break  # Newton's step is below alpha's resolution (it may round onto the bracket's end)
        if not low < candidate < high:
            candidate = 0.5 * (low + high)
        converged = abs(candidate - alpha) <= STEP_TOLERANCE * candidate
        alpha = candidate
        if converged or high - low <= STEP_TOLERANCE * high:
            break
    return alpha
