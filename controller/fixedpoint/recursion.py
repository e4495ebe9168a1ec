# Recursion (17) with the precomputed projector in integer arithmetic: gradient, projection, line search.
"""One step of (17) on Phi in Q-format words, no float anywhere:

* per contact, with a = mu c1 rounded down (so the integer cone test never
  accepts a point outside the real cone), x = c2, y = c3:
  s = a^2 - x^2 - y^2, the adjugate of P (3), and P^-1 = (adj(P) / s) / a
  (quotients of order one keep the word's relative precision, which a
  reciprocal 1/s of a large s would not, and a^3 never has to fit a word);
* the gradient ``Wp - P^-1 Wi P^-1`` (3x3 products, one rounding per
  entry) and its adjoint to force coordinates;
* the direction ``d = -Q-bar r`` with the precomputed (3N, 3N) projector,
  applied not to g but to ``r = g - C' (L g)``: C (rank W, 3N) spans the
  constraint rows and ``L = (C M^-1 C')^-1 C M^-1`` gives the multiplier
  estimate, so in exact arithmetic ``Q-bar r = Q-bar g``. Near the optimum
  g is dominated by its multiplier part (tens of N), and the projector's
  rounding would leak it into d at 1e-5 of |g|; r is the size of d, so the
  leak shrinks with it;
* the line search on the closed form of :mod:`controller.optim.line_search`:
  along the line each block has ``a(alpha)`` (linear), ``q(alpha)`` and
  ``n(alpha) = Tr(Wi adj P(alpha))`` (quadratics), which give Phi's second
  derivative along the line, and its first away from 0, in 19
  multiplies and 2 divides per contact and probe (counted in
  tests/controller/test_bench.py). The first step is Newton's from
  alpha = 0 with the model slope ``-d' M d`` (below; a 64-bit dot product: near the
  optimum the closed-form slope is a difference of nearly equal words,
  while ``g . d`` is not); if that overshoots the minimiser (the slope there
  is positive by more than twice the closed form's error at 0, where the
  exact slope is known) up to NEWTON_STEPS Newton steps bring it back, and
  a point where ``a`` or ``q`` is not positive halves alpha. The new point must pass
  the exact cone test, else alpha halves. The direction carries a block
  exponent: it is shifted by k bits until its largest entry is in [1/2, 1),
  so that its squares in q and n neither underflow near the optimum nor
  overflow far from it; every product with alpha is shifted back by k, and
  the slope and curvature are kept scaled by 2**k and 2**2k;
* the cone test: ``a > margin`` and ``(a - margin)^2 > x^2 + y^2``, exact in
  64 bits;
* the balance: rounding leaves ``W c + f_ext`` a few words off after each
  step, so the step ends with ``c += S (f_ext + W c)`` (S the least-change
  map of :meth:`AffineSet.shift_matrix`), which keeps the residual at
  rounding level instead of letting it drift.

The iterate carries CARRY_BITS more fraction bits in a second word: on a
flat (ill-conditioned) cost, steepest descent's steps shrink below one word
long before the optimum, and without the carry they would round away.

The slope along d is taken as ``-d' M d`` (M the metric of the projector,
diag(3 mu^2, 2, 2) per contact), which the exact slope equals in exact
arithmetic and which, unlike a rounded ``g . d``, keeps its sign at the
noise floor. The step stops ("converged") when d is zero or no alpha > 0
keeps the point inside the cones. A step during which the ALU saturated is refused
("overflow"): the iterate stays where it was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..optim import GraspProblem
from ..optim.cone import force_gradient, frobenius_metric
from ..optim.line_search import quadratic_forms
from ..optim.projection import AffineSet
from .alu import FixedALU, constant_words
from .qformat import QFormat

NEWTON_STEPS = 4
MAX_HALVINGS = 8
#: Fraction bits the iterate carries beyond its word (a second word), so that
#: steps smaller than one word accumulate instead of rounding away.
CARRY_BITS = 16


@dataclass(frozen=True)
class FixedStep:
    """forces: (N, 3) raw words after the step; status: "step", "converged"
    or "overflow"; carry: (N, 3) the iterate's CARRY_BITS further fraction
    bits (0 <= carry < 2**CARRY_BITS)."""

    forces: np.ndarray
    status: str
    carry: np.ndarray


def _scaled_quotient(numerator: int, bits: int, denominator: int) -> int:
    """``floor(numerator * 2**bits / denominator)`` of Python ints, exactly,
    for either sign of ``bits`` (a block exponent below -fraction bits makes it negative)."""
    return (numerator << bits) // denominator if bits >= 0 else numerator // (denominator << -bits)


class FixedPointRecursion:
    """The fixed-point tick recursion for one grasp.

    Set-up (once per grasp, float allowed): mu rounded down, the weight
    blocks, the line-search forms, W, the least-change map S and the
    projector rounded to the format. Everything after takes and returns raw
    words (int64 arrays); the wrench comes in raw words too
    (:meth:`set_wrench`).
    """

    def __init__(self, problem: GraspProblem, projector: np.ndarray, q: QFormat, alu: FixedALU | None = None):
        self.q = q
        self.alu = alu or FixedALU(q)
        self.mu = np.floor(np.asarray(problem.mu, float) * q.one).astype(np.int64)
        self.wp = q.from_float(problem.wp)
        self.wi = q.from_float(problem.wi)
        self.adjugate_forms = q.from_float(quadratic_forms(problem.wi, problem.n_contacts)[:, 1])
        self.weight_gradient = q.from_float(force_gradient(problem.wp, problem.mu))
        affine = AffineSet(problem)
        metric = frobenius_metric(problem.mu)
        scaled = affine.constraint / metric
        self.metric = q.from_float(metric).reshape(-1, 3)
        # the grasp's constant matrices, each in its own finer Q format
        self.projector = constant_words(projector)
        self.multiplier_map = constant_words(np.linalg.solve(scaled @ affine.constraint.T, scaled))
        self.constraint_t = constant_words(affine.constraint.T)
        self.grasp_matrix = constant_words(problem.grasp_matrix)
        self.shift = constant_words(affine.shift_matrix())
        self.wrench = q.from_float(problem.external_wrench)
        # a probe's a and q above this have reciprocals that fit a word
        self.floor = 1 << max(0, q.fraction_bits - (q.integer_bits - 2))
        # the largest move of one step (N): its square still fits a word
        self.max_move = q.one << max(0, (q.integer_bits - 1) // 2 - 1)

    def set_wrench(self, wrench: np.ndarray) -> None:
        """The external wrench (6,) in raw words (N, N m), saturated to the word (counted)."""
        self.wrench = self.alu.saturate(np.asarray(wrench, np.int64))

    def _coordinates(self, forces: np.ndarray) -> np.ndarray:
        """v = (a, x, y) per contact (N, 3), a = mu c1 rounded down."""
        v = forces.copy()
        v[:, 0] = self.alu.mul_floor(self.mu, forces[:, 0])
        return v

    def gradient(self, forces: np.ndarray) -> np.ndarray:
        """The force gradient (N, 3) of Phi at strictly feasible forces (N, 3)."""
        alu = self.alu
        v = self._coordinates(forces)
        a, x, y = v[:, 0], v[:, 1], v[:, 2]
        a2, x2, y2 = alu.mul(a, a), alu.mul(x, x), alu.mul(y, y)
        xy, ax, ay = alu.mul(x, y), alu.mul(a, x), alu.mul(a, y)
        adjugate = np.empty((forces.shape[0], 3, 3), np.int64)
        adjugate[:, 0, 0] = alu.sub(a2, y2)
        adjugate[:, 1, 1] = alu.sub(a2, x2)
        adjugate[:, 2, 2] = a2
        adjugate[:, 0, 1] = adjugate[:, 1, 0] = xy
        adjugate[:, 0, 2] = adjugate[:, 2, 0] = -ax
        adjugate[:, 1, 2] = adjugate[:, 2, 1] = -ay
        s = alu.sub(adjugate[:, 0, 0], x2)
        # adj / s / a: quotients of order one keep the word's relative precision (a reciprocal 1/s of a
        # large s would not), and a^3 never has to fit a word
        inverse = alu.div(alu.div(adjugate, s[:, None, None]), a[:, None, None])
        blocks = alu.sub(self.wp, alu.matmul(alu.matmul(inverse, self.wi), inverse))
        gradient = np.empty_like(forces)
        gradient[:, 0] = alu.mul(self.mu, alu.add(alu.add(blocks[:, 0, 0], blocks[:, 1, 1]), blocks[:, 2, 2]))
        gradient[:, 1] = alu.add(blocks[:, 0, 2], blocks[:, 2, 0])
        gradient[:, 2] = alu.add(blocks[:, 1, 2], blocks[:, 2, 1])
        return gradient

    def direction(self, gradient: np.ndarray) -> np.ndarray:
        """``-Q-bar (g - C' L g)`` (N, 3): -Q-bar g with the multiplier part taken out first."""
        alu = self.alu
        flat = gradient.ravel()
        reduced = alu.sub(flat, self._times(self.constraint_t, self._times(self.multiplier_map, flat)))
        return -self._times(self.projector, reduced).reshape(-1, 3)

    def _times(self, constant: tuple[np.ndarray, int], vector: np.ndarray) -> np.ndarray:
        """A constant matrix (words, fraction bits) times a vector of words."""
        matrix, bits = constant
        return self.alu.matmul(matrix, vector, bits - self.q.fraction_bits)

    def inside(self, forces: np.ndarray, margin: int = 0) -> bool:
        """Every contact strictly inside its cone by more than ``margin`` (raw
        word, N): exact, and conservative against the real mu."""
        v = self._coordinates(forces)
        reduced = v[:, 0] - margin
        self.alu.flags.adds += int(reduced.size)
        if np.any(reduced <= 0):
            return False
        # (a - m)^2 - x^2 - y^2 > 0 exactly: each square is below 2**62, the sum of two below 2**63
        self.alu.flags.multiplies += 3 * int(reduced.size)
        self.alu.flags.adds += 2 * int(reduced.size)
        return bool(np.all(reduced * reduced - (v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2]) > 0))

    def residual(self, forces: np.ndarray) -> np.ndarray:
        """``W c + f_ext`` (6,) in raw words."""
        return self.alu.add(self._times(self.grasp_matrix, forces.ravel()), self.wrench)

    def rebalance(self, forces: np.ndarray) -> np.ndarray:
        """``c - S (W c + f_ext)``: the least change that restores the balance."""
        change = self._times(self.shift, self.residual(forces)).reshape(-1, 3)
        return self.alu.add(forces, change)

    def scaled_direction(self, direction: np.ndarray) -> tuple[np.ndarray, int]:
        """``(direction * 2**k, k)`` with the largest |entry| in [1/2, 1): a left
        shift (exact) for a small direction, a rounded right shift for a large one."""
        largest = int(np.max(np.abs(direction), initial=0))
        if largest == 0:
            return direction, 0
        exponent = self.q.fraction_bits - largest.bit_length()
        if exponent >= 0:
            return direction << exponent, exponent
        magnitude = (np.abs(direction) + (1 << (-exponent - 1))) >> -exponent
        return np.where(direction < 0, -magnitude, magnitude), exponent

    def _line(self, forces: np.ndarray, direction: np.ndarray, exponent: int) -> dict:
        """Per-contact coefficients of a, q and n along the line, and Tr(Wp D),
        for the scaled direction (its true value times 2**exponent)."""
        alu = self.alu
        v, dv = self._coordinates(forces), direction.copy()
        dv[:, 0] = alu.mul(self.mu, direction[:, 0])
        signs = np.array([1, -1, -1], np.int64)

        def form(left, right, matrix=None):
            """left' F right per contact: F = J = diag(1, -1, -1) by default."""
            product = right * signs if matrix is None else alu.matmul(matrix, right[:, :, None])[:, :, 0]
            return alu.mul(left, product).sum(axis=1)  # three products, two adds

        alu.flags.adds += 2 * 6 * v.shape[0]
        return {"k": exponent, "a0": v[:, 0], "da": dv[:, 0],
                "q0": form(v, v), "q1": 2 * form(v, dv), "q2": form(dv, dv),
                "n0": form(v, v, self.adjugate_forms), "n1": 2 * form(v, dv, self.adjugate_forms),
                "n2": form(dv, dv, self.adjugate_forms),
                "slope": self.alu.wide_dot(self.weight_gradient, direction) >> self.q.fraction_bits}

    def _derivatives(self, line: dict, alpha: int) -> tuple[int, int] | None:
        """Phi's slope and curvature along the line at alpha, scaled by 2**k
        and 2**2k (raw words); None where some a or q is at most ``floor``
        (their reciprocals would not fit) or the probe saturated."""
        alu, k = self.alu, line["k"]
        before = alu.flags.overflows
        a = alu.add(line["a0"], alu.mul(alpha, line["da"], k))
        q = alu.add(line["q0"], alu.mul(alpha, alu.add(line["q1"], alu.mul(alpha, line["q2"], k)), k))
        if alu.probe_failed(before) or np.any(a <= self.floor) or np.any(q <= self.floor):
            return None
        one = np.full_like(a, self.q.one)
        inverse = alu.mul(alu.div(one, a), alu.div(one, q))  # 1 / det along the line
        n = alu.add(line["n0"], alu.mul(alpha, alu.add(line["n1"], alu.mul(alpha, line["n2"], k)), k))
        dn = alu.add(line["n1"], alu.mul(2 * alpha, line["n2"], k))
        dq = alu.add(line["q1"], alu.mul(2 * alpha, line["q2"], k))
        t = alu.mul(n, inverse)
        d_det = alu.add(alu.mul(line["da"], q), alu.mul(a, dq))
        half_dd_det = alu.add(alu.mul(line["da"], dq), alu.mul(a, line["q2"]))
        first = alu.mul(alu.sub(dn, alu.mul(t, d_det)), inverse)
        half_second = alu.sub(alu.mul(alu.sub(line["n2"], alu.mul(t, half_dd_det)), inverse),
                              alu.mul(alu.mul(d_det, inverse), first))
        second = alu.add(half_second, half_second)
        alu.flags.adds += 2 * int(first.size)
        if alu.probe_failed(before):
            return None
        return line["slope"] + int(first.sum()), int(second.sum())

    def step(self, forces: np.ndarray, carry: np.ndarray | None = None) -> FixedStep:
        """One step of (17) from strictly feasible, balanced forces (N, 3) raw
        words and their carry (default zero)."""
        carry = np.zeros_like(forces) if carry is None else carry
        overflows = self.alu.flags.overflows
        direction = self.direction(self.gradient(forces))
        if self.alu.flags.overflows != overflows:
            return FixedStep(forces, "overflow", carry)
        if not np.any(direction):
            return FixedStep(forces, "converged", carry)
        scaled, exponent = self.scaled_direction(direction)
        line = self._line(forces, scaled, exponent)
        at_zero = self._derivatives(line, 0)
        if self.alu.flags.overflows != overflows:
            return FixedStep(forces, "overflow", carry)
        if at_zero is None or at_zero[1] <= 0:
            return FixedStep(forces, "converged", carry)
        # the slope -d' M d, scaled by 2**k: -(d_s' M d_s) / 2**k in words
        norm = self.alu.wide_dot(scaled, self.alu.mul(self.metric, scaled))
        shift = self.q.fraction_bits + exponent
        slope = -(norm >> shift if shift >= 0 else norm << -shift)
        largest = int(np.max(np.abs(scaled)))
        cap = _scaled_quotient(self.max_move, shift, largest)  # alpha |d| <= max_move
        low = min(cap, _scaled_quotient(-slope, shift, at_zero[1]))  # Newton from 0
        # the closed-form slope's rounding, seen where the exact one is known
        noise = 2 * abs(at_zero[0] - slope)
        for _ in range(NEWTON_STEPS + MAX_HALVINGS):
            if low <= 0:
                break
            there = self._derivatives(line, low)
            if there is None:
                low >>= 1
                continue
            if there[0] <= noise or there[1] <= 0:  # not clearly past the minimiser
                break
            low = max(low >> 2, low - _scaled_quotient(there[0], shift, there[1]))
        accepted = None
        for _ in range(MAX_HALVINGS):
            if low == 0:
                break
            whole, kept = self._advance(low, scaled, exponent, carry)
            if not np.any(whole) and np.array_equal(kept, carry):
                break  # the step vanishes even below the word
            moved = self.rebalance(self.alu.add(forces, whole))
            if self.inside(moved):
                accepted = FixedStep(moved, "step", kept)
                break
            low >>= 1
        if self.alu.flags.overflows != overflows:
            return FixedStep(forces, "overflow", carry)
        return accepted or FixedStep(forces, "converged", carry)

    def _advance(self, alpha: int, scaled: np.ndarray, exponent: int, carry: np.ndarray):
        """``alpha d`` added to the carry at CARRY_BITS below the word: the
        whole words to add to the iterate and the new carry."""
        exact = np.int64(alpha) * scaled  # below 2**47
        shift = self.q.fraction_bits + exponent - CARRY_BITS
        fine = self.alu._round_shift(exact, shift) if shift > 0 else exact << -shift
        self.alu.flags.multiplies += int(exact.size)
        self.alu.flags.adds += int(exact.size)
        total = carry + fine
        return total >> CARRY_BITS, total & ((1 << CARRY_BITS) - 1)
