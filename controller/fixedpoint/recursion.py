# Recursion (17) with the precomputed projector in 32-bit integer words: gradient, projection, line search.
"""One step of (17) on Phi in 32-bit words, no float anywhere, designed for
the 68040's MULS.L (32x32 -> 64) and DIVS.L (64/32): every product is exact
in 64 bits, a sum of products is exact in 64 bits (the constants carry guard
bits for it) and is rounded once, and a result that leaves its word is an
overflow (saturated, counted, and the step refused). docs/fixed_point.md
gives the formats; in short:

* forces, gradient: the grasp's Q format (Q16.16 by default); the
  direction d: a block-floating word (its largest entry in [2**29, 2**30))
  with the step's exponent;
* per contact, v = (a, x, y), a = mu c1 rounded down (so the integer cone
  test never accepts a point outside the real cone), is normalised by the
  power of two sigma = 2**(L - F) (L the bit length of a's word), exactly:
  v^ = v / sigma in Q4.28, a^ in [1/2, 1);
* the gradient of Tr(Wi P^-1) = n / (a q) (n = v' K v, K the adjugate
  form of Wi, q = a^2 - x^2 - y^2) in closed form: with D = a^ q^,
  ``grad = (2 D K v^ - n^ (q^ e_a + 2 a^ J v^)) / (D^2 sigma^2)``, its
  numerator in K's format and the reciprocal of D as a 30-bit mantissa w and
  an exponent (one division per contact), the numerator times w^2 rounded once;
* the direction ``d = -Q-bar g`` with the symmetric projector: each pair
  i < j takes one product ``Q_ij (g_i + g_j)`` for both rows, the diagonal
  ``Q_ii - sum_(j != i) Q_ij`` one more (exact: the rows' sums of products
  are Q-bar g's);
* the line: ``a(beta)``, ``q(beta)``, ``n(beta)`` per contact (linear,
  quadratic, quadratic in the normalised step beta, Q4.28, beta < 1.5), and
  Phi's slope and curvature along it in closed form, ``T' = A / D^2`` and
  ``T'' = B / D^3`` with A, B polynomials of the coefficients (no cancelling
  quotient), one division per contact and probe, summed in 64 bits in a
  common format set by the exact slope at 0, ``g . d`` (a 64-bit dot
  product: near the optimum the closed-form slope is a difference of
  nearly equal terms, while ``g . d`` is not; the closed form is used for
  the change of the slope from 0). Newton from 0, then one probe of the
  slope there: short of the minimum (slope <= 0, so Phi fell) beta stays;
  past it the probe's curvature too and one Newton step back (to at least
  beta / 4); a probe outside the cones or one that saturates (counted as
  probe overflows) halves beta;
* the new point must pass the exact cone test, else beta halves; a new
  point that leaves the format (saturates, counted as a probe overflow)
  halves beta too.

The iterate carries CARRY_BITS more fraction bits in a second word: on a
flat (ill-conditioned) cost, steepest descent's steps shrink below one word
long before the optimum, and without the carry they would round away. The
direction's block exponent keeps it balanced (W d = 0) to 2**-29 of itself,
so the iterate's residual ``W c + f_ext`` stays at the rounding of the
carry: the step needs no rebalance (:meth:`rebalance` is for a new wrench).

The step stops ("converged") when d or the slope vanish, when the terms at
0 leave the line's common format (a curvature 2**26 times the slope at 0:
Newton's beta below its last bits; counted as probe overflows), or when no
beta > 0 moves the point, even below the word, inside the cones. A step during which
the ALU saturated is refused ("overflow"): the iterate stays where it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..optim import GraspProblem
from ..optim.cone import force_gradient, frobenius_metric
from ..optim.line_search import quadratic_forms
from ..optim.projection import AffineSet
from .alu import FixedALU, bit_length, constant_words
from .qformat import QFormat

#: Fraction bits of the per-contact normalised quantities and of beta (Q4.28).
LINE_BITS = 28
#: The largest normalised step (1.5 in Q4.28): a^, q^ and D stay below 8 along it.
BETA_CAP = 3 << (LINE_BITS - 2)
#: Line-search probes, counting the one at 0.
MAX_HALVINGS = 8
#: Fraction bits the iterate carries beyond its word (a second word), so that
#: steps smaller than one word accumulate instead of rounding away.
CARRY_BITS = 16
#: The adjugate forms' words: 27 bits and sign, so that n^ = v^' K v^ (|v^|^2 < 2) fits a word.
ADJUGATE_WORD_BITS = 28
#: Per contact, besides a and K v^: the products and adds of the gradient, the line's set-up and a probe.
GRADIENT_MULTIPLIES, GRADIENT_ADDS = 20, 8
LINE_MULTIPLIES, LINE_ADDS = 13, 8
TERMS_MULTIPLIES, TERMS_ADDS = 15, 7
#: Of those, the slope's alone (a probe at beta > 0 takes no curvature).
SLOPE_TERMS_MULTIPLIES, SLOPE_TERMS_ADDS = 6, 3


@dataclass(frozen=True)
class FixedStep:
    """forces: (N, 3) raw words after the step; status: "step", "converged"
    or "overflow"; carry: (N, 3) the iterate's CARRY_BITS further fraction
    bits (0 <= carry < 2**CARRY_BITS)."""

    forces: np.ndarray
    status: str
    carry: np.ndarray


def guarded_words(matrix, terms: int) -> tuple[np.ndarray, int]:
    """Set-up only: a constant matrix as words (and their fraction bits)
    short enough that ``terms`` products with 32-bit values sum in 64 bits."""
    return constant_words(matrix, 32 - (terms + 1).bit_length())


def floor_words(values, word_bits: int = 32) -> tuple[np.ndarray, int]:
    """Set-up only: nonnegative constants rounded down to words of their own format."""
    array = np.asarray(values, float)
    bits = word_bits - 1 - max(1, math.frexp(float(np.max(array, initial=0.0)))[1])
    return np.floor(array * (1 << bits)).astype(np.int64), bits


def packed_projector(projector: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Set-up only: the symmetric projector's words above the diagonal (row by
    row), ``Q_ii - sum_(j != i) Q_ij`` per row, and their fraction bits."""
    size = projector.shape[0]
    symmetric = (projector + projector.T) / 2
    words, bits = guarded_words(symmetric, 2 * size)
    upper = words[np.triu_indices(size, 1)]
    off_diagonal = words - np.diag(np.diag(words))
    return upper, np.diag(words) - off_diagonal.sum(axis=1), bits


class FixedPointRecursion:
    """The fixed-point tick recursion for one grasp.

    Set-up (once per grasp, float allowed): mu rounded down, the weight
    gradient, the adjugate forms, W, the least-change map S and the
    projector as words of their own formats. Everything after takes and
    returns raw words (int64 arrays); the wrench comes in raw words too
    (:meth:`set_wrench`).
    """

    def __init__(self, problem: GraspProblem, projector: np.ndarray, q: QFormat, alu: FixedALU | None = None):
        self.q = q
        self.alu = alu or FixedALU(q)
        n = problem.n_contacts
        self.mu, self.mu_bits = floor_words(problem.mu)
        self.weight_gradient = q.from_float(force_gradient(problem.wp, problem.mu)).reshape(-1, 3)
        self.adjugate_forms, self.adjugate_bits = constant_words(
            quadratic_forms(problem.wi, n)[:, 1], ADJUGATE_WORD_BITS)
        self.projector_upper, self.projector_diagonal, self.projector_bits = packed_projector(projector)
        affine = AffineSet(problem)
        self.grasp_matrix = guarded_words(problem.grasp_matrix, 3 * n)
        self.shift = guarded_words(affine.shift_matrix(), 6)
        self.metric = guarded_words(frobenius_metric(problem.mu), 3 * n)
        self.wrench = q.from_float(problem.external_wrench)
        #: The margin (raw word, N) by which a step's new point must be inside every cone: 0, or the
        #: setpoints' margin (FixedIterate sets it), so that the iterate never nears an edge the
        #: setpoint check would refuse.
        self.step_margin = 0

    def set_wrench(self, wrench: np.ndarray) -> None:
        """The external wrench (6,) in raw words (N, N m), saturated to the word (counted)."""
        self.wrench = self.alu.saturate(np.asarray(wrench, np.int64))

    def _a(self, forces: np.ndarray, mu: np.ndarray | None = None) -> np.ndarray:
        """a = mu c1 rounded down (N,), raw words of the format (``mu``: the contacts' words, default all)."""
        mu = self.mu if mu is None else mu
        self.alu.flags.multiplies += forces.shape[0]
        return self.alu._clip((mu * forces[:, 0]) >> self.mu_bits, self.q.min_raw, self.q.max_raw)

    def _passing(self, forces: np.ndarray, margin: int, mu: np.ndarray | None = None) -> np.ndarray:
        """Per contact (N,) bool: strictly inside its cone by more than ``margin``."""
        reduced = self._a(forces, mu) - margin
        self.alu.flags.multiplies += 3 * forces.shape[0]
        self.alu.flags.adds += 3 * forces.shape[0]
        radial = forces[:, 1] * forces[:, 1] + forces[:, 2] * forces[:, 2]
        return (reduced > 0) & (reduced * reduced > radial)

    def inside(self, forces: np.ndarray, margin: int = 0) -> bool:
        """Every contact strictly inside its cone by more than ``margin`` (raw
        word, N, >= 0): ``a - margin > 0`` and ``(a - margin)^2 > x^2 + y^2``,
        exact in 64 bits, and conservative against the real mu."""
        return bool(np.all(self._passing(forces, margin)))

    def contact_inside(self, force: np.ndarray, contact: int, margin: int = 0) -> bool:
        """:meth:`inside` of one contact: ``force`` (3,) raw words of contact ``contact``."""
        return bool(self._passing(force.reshape(1, 3), margin, self.mu[contact:contact + 1])[0])

    def residual(self, forces: np.ndarray) -> np.ndarray:
        """``W c + f_ext`` (6,) in raw words."""
        alu, (matrix, bits) = self.alu, self.grasp_matrix
        alu.flags.multiplies += matrix.size
        alu.flags.adds += matrix.size
        exact = alu.extract(matrix @ forces.ravel(), bits, self.q.min_raw, self.q.max_raw)
        return alu.add_words(exact, self.wrench, self.q.min_raw, self.q.max_raw)

    def rebalance(self, forces: np.ndarray) -> np.ndarray:
        """``c + S (W c + f_ext)``: the least change that restores the balance."""
        alu, (matrix, bits), low, high = self.alu, self.shift, self.q.min_raw, self.q.max_raw
        residual = self.residual(forces)
        alu.flags.multiplies += matrix.size
        alu.flags.adds += matrix.size - forces.size
        change = alu.extract(matrix @ residual, bits, low, high).reshape(-1, 3)
        return alu.add_words(forces, change, low, high)

    def _normalised(self, forces: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """v^ = v / sigma (N, 3) in Q4.28 and L (N,): sigma = 2**(L - F)."""
        length = bit_length(a)
        v = forces.copy()
        v[:, 0] = a
        return self.alu.extract(v, (length - LINE_BITS)[:, None]), length

    def _times_forms(self, vectors: np.ndarray) -> np.ndarray:
        """K_i v_i (N, 3) in K's format for Q4.28 vectors v (N, 3)."""
        self.alu.flags.multiplies += 9 * vectors.shape[0]
        self.alu.flags.adds += 6 * vectors.shape[0]
        return self.alu.extract(np.einsum("nrc,nc->nr", self.adjugate_forms, vectors), LINE_BITS)

    def gradient(self, forces: np.ndarray) -> dict | None:
        """Phi's force gradient (N, 3) at strictly feasible forces (N, 3) and
        the per-contact quantities the line reuses; None when some a <= 0."""
        alu, f, lb = self.alu, self.q.fraction_bits, LINE_BITS
        a = self._a(forces)
        if np.any(a <= 0):
            alu.flags.zero_divides += 1
            alu.flags.overflows += 1
            return None
        vh, length = self._normalised(forces, a)
        a_, x_, y_ = vh[:, 0], vh[:, 1], vh[:, 2]
        square = a_ * a_
        aa, ax, ay = alu.extract(square, lb), alu.extract(a_ * x_, lb), alu.extract(a_ * y_, lb)
        q0 = alu.extract(square - x_ * x_ - y_ * y_, lb)
        d0 = alu.extract(a_ * q0, lb)
        kv = self._times_forms(vh)
        n0 = alu.extract(np.sum(vh * kv, axis=1), lb)
        weight, exponent = alu.reciprocal(d0)
        numerator = np.empty_like(vh)
        numerator[:, 0] = alu.extract(2 * d0 * kv[:, 0] - n0 * (q0 + 2 * aa), lb)
        numerator[:, 1] = alu.extract(d0 * kv[:, 1] + n0 * ax, lb - 1)
        numerator[:, 2] = alu.extract(d0 * kv[:, 2] + n0 * ay, lb - 1)
        numerator[:, 0] = alu.extract(numerator[:, 0] * self.mu, self.mu_bits)
        # 1/D^2 = w^2 2**(2e + 56) (w^2 rounded to 2**30 of its value), 1/sigma^2 = 2**(2F - 2L): one rounding
        shift = self.adjugate_bits - 2 * exponent - 3 * f + 2 * length - 86
        weight_square = alu.extract(weight * weight, 30)
        barrier = alu.extract(numerator * weight_square[:, None], shift[:, None], self.q.min_raw, self.q.max_raw)
        alu.flags.multiplies += GRADIENT_MULTIPLIES * vh.shape[0]
        alu.flags.adds += GRADIENT_ADDS * vh.shape[0]
        gradient = alu.add_words(self.weight_gradient, barrier, self.q.min_raw, self.q.max_raw)
        return {"gradient": gradient, "vh": vh, "length": length, "q0": q0, "d0": d0, "kv": kv, "n0": n0,
                "weight": weight, "exponent": exponent}

    def direction(self, gradient: np.ndarray) -> tuple[np.ndarray, int] | None:
        """``-Q-bar g`` (N, 3) as block-floating words, the largest in
        [2**29, 2**30], and their exponent: d = words * 2**exponent (N);
        None when it is zero."""
        alu, flat = self.alu, gradient.ravel()
        rows, columns = np.triu_indices(flat.size, 1)
        products = self.projector_upper * alu.add_words(flat[rows], flat[columns])
        exact = self.projector_diagonal * flat
        np.add.at(exact, rows, products)
        np.add.at(exact, columns, products)
        alu.flags.multiplies += flat.size + rows.size
        alu.flags.adds += 2 * rows.size
        largest = int(np.max(np.abs(exact)))
        if largest == 0:
            return None
        drop = largest.bit_length() - 30
        return alu.extract(-exact, drop).reshape(-1, 3), drop - self.projector_bits - self.q.fraction_bits

    def _slope(self, direction: np.ndarray, exponent: int) -> tuple[int, int]:
        """The slope along d, ``-d' M d`` (M the projector's metric, under
        which it equals ``g . d`` in exact arithmetic, and keeps its sign at
        the noise floor where a rounded ``g . d`` would not), exact in 64 bits
        over the squares rounded to words, and its exponent (value * 2**exponent)."""
        (metric, bits), flat = self.metric, direction.ravel()
        squares = self.alu.extract(flat * flat, 30)
        self.alu.flags.multiplies += 2 * flat.size
        self.alu.flags.adds += flat.size
        return -int(np.sum(metric * squares)), 30 - bits + 2 * exponent

    def _line(self, point: dict, direction: np.ndarray, exponent: int, slope: tuple[int, int]) -> dict:
        """The per-contact coefficients along ``v^ + beta D^`` (D^ the
        normalised direction, its largest entry in [1/4, 1/2)), the exponent
        E of the step (alpha = beta 2**(-1 - E) in the direction's words) and
        the common format of the slope and curvature sums (the slope at 0 a
        31-bit value)."""
        alu, lb, f = self.alu, LINE_BITS, self.q.fraction_bits
        dv = direction.copy()
        dv[:, 0] = alu.extract(self.mu * direction[:, 0], self.mu_bits)
        largest = np.max(np.abs(dv), axis=1)
        moving = largest > 0
        step_exponent = int(np.max((bit_length(largest) - point["length"])[moving]))
        dh = alu.extract(dv, (point["length"] + step_exponent - 27)[:, None])
        vh, kv = point["vh"], point["kv"]
        line = {"a0": vh[:, 0], "da": dh[:, 0], "q0": point["q0"], "n0": point["n0"],
                "exponent": step_exponent}
        line["q1"] = alu.extract(np.sum(vh * dh * [1, -1, -1], axis=1), lb - 1)
        line["q2"] = alu.extract(np.sum(dh * dh * [1, -1, -1], axis=1), lb)
        line["n1"] = alu.extract(np.sum(dh * kv, axis=1), lb - 1)
        line["n2"] = alu.extract(np.sum(dh * self._times_forms(dh), axis=1), lb)
        alu.flags.multiplies += LINE_MULTIPLIES * dh.shape[0]
        alu.flags.adds += LINE_ADDS * dh.shape[0]
        # the slope along beta: (slope) 2**(slope exponent) times alpha / beta = 2**(-1 - E - exponent - F)
        common = 31 - abs(slope[0]).bit_length()
        line["slope"] = int(alu.extract_wide(slope[0], -common))
        fmt = common - slope[1] + 1 + step_exponent + exponent + f  # the common format's fraction bits
        line["term_shift"] = self.adjugate_bits - f + point["length"] - fmt
        return line

    def _terms(self, line: dict, a, q, dq, n, dn, d, weight, exponent) -> tuple[int, int]:
        """Sum over contacts of ``T' / sigma`` and ``T'' / sigma`` (T = n / D
        along the line) in the common format, from the values at one beta."""
        slope, parts = self._slope_terms(line, a, q, dq, n, dn, d, weight, exponent)
        return slope, self._curvature_terms(line, *parts)

    def _slope_terms(self, line: dict, a, q, dq, n, dn, d, weight, exponent) -> tuple[int, tuple]:
        """The slope sum of :meth:`_terms` and what its curvature sum takes further."""
        alu, lb = self.alu, LINE_BITS
        d1 = alu.extract(line["da"] * q + a * dq, lb)
        first = alu.extract(dn * d - n * d1, lb)
        slope = alu.extract_wide(alu.extract(first * weight, 30) * weight, line["term_shift"] - 86 - 2 * exponent)
        alu.flags.multiplies += SLOPE_TERMS_MULTIPLIES * a.size
        alu.flags.adds += SLOPE_TERMS_ADDS * a.size
        return int(np.sum(slope)), (a, dq, n, d, weight, exponent, d1, first)

    def _curvature_terms(self, line: dict, a, dq, n, d, weight, exponent, d1, first) -> int:
        """The curvature sum of :meth:`_terms`, after :meth:`_slope_terms` at the same beta."""
        alu, lb, da, q2, n2 = self.alu, LINE_BITS, line["da"], line["q2"], line["n2"]
        d2 = alu.extract(da * dq + a * q2, lb - 1)
        inner = alu.extract(2 * n2 * d - n * d2, lb)
        second = alu.extract(inner * d - 2 * d1 * first, lb)
        curvature = alu.extract(alu.extract(second * weight, 30) * weight, 30)
        curvature = alu.extract_wide(curvature * weight, line["term_shift"] - 144 - 3 * exponent)
        alu.flags.multiplies += (TERMS_MULTIPLIES - SLOPE_TERMS_MULTIPLIES) * a.size
        alu.flags.adds += (TERMS_ADDS - SLOPE_TERMS_ADDS) * a.size
        return int(np.sum(curvature))

    def _probe(self, line: dict, beta: int) -> tuple[int, tuple] | None:
        """:meth:`_slope_terms` at beta > 0 (Q4.28); None outside the cones."""
        alu, lb = self.alu, LINE_BITS
        a = alu.extract((line["a0"] << lb) + beta * line["da"], lb)
        curve = beta * line["q2"]
        partial = alu.extract((line["q1"] << lb) + curve, lb)
        dq = alu.extract((line["q1"] << lb) + 2 * curve, lb)
        q = alu.extract((line["q0"] << lb) + beta * partial, lb)
        curve = beta * line["n2"]
        partial = alu.extract((line["n1"] << lb) + curve, lb)
        dn = alu.extract((line["n1"] << lb) + 2 * curve, lb)
        n = alu.extract((line["n0"] << lb) + beta * partial, lb)
        alu.flags.multiplies += 5 * a.size
        alu.flags.adds += 8 * a.size
        if np.any(a <= 0) or np.any(q <= 0):
            return None
        d = alu.extract(a * q, lb)
        if np.any(d <= 0):
            return None
        alu.flags.multiplies += a.size
        weight, exponent = alu.reciprocal(d)
        return self._slope_terms(line, a, q, dq, n, dn, d, weight, exponent)

    def step(self, forces: np.ndarray, carry: np.ndarray | None = None) -> FixedStep:
        """One step of (17) from strictly feasible, balanced forces (N, 3) raw
        words and their carry (default zero)."""
        alu, flags = self.alu, self.alu.flags
        carry = np.zeros_like(forces) if carry is None else carry
        overflows = flags.overflows
        point = self.gradient(forces)
        if point is None:
            return FixedStep(forces, "overflow", carry)
        direction = self.direction(point["gradient"])
        if flags.overflows != overflows:
            return FixedStep(forces, "overflow", carry)
        if direction is None:
            return FixedStep(forces, "converged", carry)
        direction, exponent = direction
        slope = self._slope(direction, exponent)
        if slope[0] >= 0:
            return FixedStep(forces, "converged", carry)
        line = self._line(point, direction, exponent, slope)
        if flags.overflows != overflows:
            return FixedStep(forces, "overflow", carry)
        first0, second0 = self._terms(line, line["a0"], line["q0"], line["q1"], line["n0"], line["n1"],
                                      point["d0"], point["weight"], point["exponent"])
        if alu.probe_failed(overflows):  # terms 2**26 past the slope at 0: Newton's step is below beta's word
            return FixedStep(forces, "converged", carry)
        beta = BETA_CAP if second0 <= 0 else min(BETA_CAP, -alu.newton_quotient(line["slope"], second0, LINE_BITS))
        if beta > 0:  # one probe: Newton's point kept short of the minimum, else one Newton step back
            before = flags.overflows
            there = self._probe(line, beta)
            if alu.probe_failed(before) or there is None:
                beta >>= 1
            elif line["slope"] + there[0] - first0 > 0:
                second = self._curvature_terms(line, *there[1])
                if alu.probe_failed(before):
                    beta >>= 1
                elif second > 0:
                    change = alu.newton_quotient(line["slope"] + there[0] - first0, second, LINE_BITS)
                    beta = max(beta >> 2, beta - change)
        for _ in range(MAX_HALVINGS):  # the exact cone test
            if beta <= 0:
                break
            before = flags.overflows
            whole, kept = self._advance(beta, direction, line["exponent"], carry)
            if not np.any(whole) and np.array_equal(kept, carry):
                break  # the step vanishes even below the word
            moved = alu.add_words(forces, whole, self.q.min_raw, self.q.max_raw)
            if alu.probe_failed(before):  # the trial point leaves the format: too far out
                beta >>= 1
                continue
            if self.inside(moved, self.step_margin):
                return FixedStep(moved, "step", kept)
            beta >>= 1
        if flags.overflows != overflows:
            return FixedStep(forces, "overflow", carry)
        return FixedStep(forces, "converged", carry)

    def _advance(self, beta: int, direction: np.ndarray, exponent: int, carry: np.ndarray):
        """``alpha d`` added to the carry at CARRY_BITS below the word: the
        whole words to add to the iterate and the new carry."""
        fine = self.alu.extract_wide(beta * direction, 29 + exponent - CARRY_BITS)
        self.alu.flags.multiplies += direction.size
        self.alu.flags.adds += direction.size
        total = carry + fine
        return total >> CARRY_BITS, total & ((1 << CARRY_BITS) - 1)
