# A retarget's least squeeze in closed form: per contact the cone's quadratic's root, then exact cone tests.
"""The squeeze a retarget needs, without a search over the whole grasp.

A retarget's least shift ``m`` (N, 3 raw words) that leaves the margin is
squeezed by ``j`` grid steps of the internal force ``e`` (words): the trial
``m + mul(j, e)`` (FixedALU.mul: ``j e / 2**F`` rounded, so ``2**F`` steps are
1 N of squeeze along e), and the exact integer cone test
(:meth:`FixedPointRecursion.inside`) decides. The search
(``controller.arithmetic.smallest_passing``: doubling, then bisection, one
test of every contact per probe) costs 12 to 35 whole tests on the paper
example. Here, per
contact i:

1. the root of the contact's quadratic (below), an estimate ``j_i``;
2. exact tests of that contact alone (:meth:`FixedPointRecursion.contact_inside`)
   from ``j_i``: galloping down while it passes (gaps 1, 2, 4, ...) or up
   while it fails, then bisection between the last failing and the first
   passing step: ``s_i`` passes and ``s_i - 1`` fails (2 tests when the
   estimate is exact);

then ``s = max_i s_i``, checked by the whole test at s; a failed check hands
the retarget back to the search, so the result always passes. The search's
refusals stay: its doubling reaches the power of two at or above s, and a
trial there that saturates (words or a) refuses the squeeze as it did.

The quadratic of step 1, with the contact's a = mu c1 and tangential force t: along
the squeeze by y grid steps, in real numbers, ``u(y) = u + B y / 2**F`` (u =
a - margin, B = mu e1) and ``t(y) = t + e_t y / 2**F``, and the cone test
``u(y) > |t(y)|`` squared is ``c + 2 b w + a2 w^2 > 0`` with
``w = y 2**(shift - F)`` (e's words shifted to DIRECTION_BITS bits), ::

    a2 = B^2 - |e_t|^2,  b = u B - t . e_t,  c = u^2 - |t|^2     (in e's shifted words)

Its larger root, in the stable form (no difference of nearly equal terms),
is ``w* = -c / (b + sqrt(D))`` for b > 0 and ``(sqrt(D) - b) / a2`` else,
``D = b^2 - a2 c``; the least integer y past it is ``floor(y*) + 1``. c is
exact in 64 bits, b too (e's words at 29 bits), D is formed from b, a2 and
c each cut to 30 bits (a common power of two), its integer square root
exact; the quotient is one 64/32 division (the divisor cut to 31 bits).

Monotonicity. In real numbers the test is monotone along the squeeze:
``h(y) = u(y) - |t(y)|`` has slope ``(B - e_t . t / |t|) / 2**F >=
(B - |e_t|) / 2**F > 0`` per step (e strictly inside the cone: B > |e_t|,
checked at set-up, else no closed form), so the points that pass are a
half-line past the root, which the quadratic's larger root is (h's root;
``u + |t|``, also increasing, has the smaller one). The integer test differs
from h by its roundings: a is rounded down (below mu c1 by less than 1 and
by mu / 2 for c1's rounding), each tangential word by at most 1/2, so it
fails wherever ``h <= -(mu / 2 + 1 + 1/sqrt 2)`` and passes wherever h is
more than that above 0: outside that band around the root it is monotone,
inside (a few steps wide) it can flip more than once. The galloping and
bisection of step 2 then find a crossover of the test (passes at s_i, fails at
s_i - 1), the least passing step where the test is monotone, as the search's
doubling and bisection find one of the whole test: the two agree wherever
the band holds one crossover, and each result passes the exact test.
"""

from __future__ import annotations

from math import isqrt
from typing import Callable

import numpy as np

from .recursion import FixedPointRecursion


def bisected(passes: Callable[[int], bool], low: int, high: int) -> int:
    """The least integer in (low, high] with ``passes`` (monotone there), by
    bisection, given that ``high`` passes and ``low`` fails (or is below the
    range: 0)."""
    while high - low > 1:
        middle = (low + high) // 2
        if passes(middle):
            high = middle
        else:
            low = middle
    return high

#: Bits of e's shifted words (B, e_t): b = u B - t . e_t, three products of a word and 29 bits, fits 64 bits.
DIRECTION_BITS = 29
#: Bits to which b, a2 and c are cut to form D: D's two terms below 2**60.
DISCRIMINANT_BITS = 30
#: Bits to which the quotient's divisor is cut (one 64/32 division).
DIVISOR_BITS = 31
#: A root's operations: u and c (the centre inside the relaxed cone: 1 at once), then b, D and the quotient
#: (the two terms of D, their sums; the quotient and the square root, each counted as a divide).
CENTRE_MULTIPLIES, CENTRE_ADDS = 4, 3
ROOT_MULTIPLIES, ROOT_ADDS, ROOT_DIVIDES = 5, 4, 2
#: The largest squeeze, in grid steps: the search's last doubling below a 32-bit word.
SQUEEZE_LIMIT = 1 << 30


def shifted(value: int, shift: int) -> int:
    """``value / 2**shift`` rounded down (a left shift for shift < 0)."""
    return value >> shift if shift >= 0 else value << -shift


def floor_quotient(numerator: int, denominator: int, shift: int) -> int:
    """``floor(numerator 2**shift / denominator)`` for denominator > 0, the
    divisor cut to DIVISOR_BITS bits; SQUEEZE_LIMIT + 1 beyond it, 0 at or below 0."""
    cut = max(0, denominator.bit_length() - DIVISOR_BITS)
    denominator, shift = denominator >> cut, shift - cut
    if numerator <= 0:
        return 0
    if shift >= 0 and numerator.bit_length() + shift > 62:
        return SQUEEZE_LIMIT + 1
    numerator = shifted(numerator, -shift)
    if numerator >> 32 >= denominator:  # the quotient leaves 32 bits
        return SQUEEZE_LIMIT + 1
    return min(numerator // denominator, SQUEEZE_LIMIT + 1)


class SqueezeRoots:
    """The closed-form least squeeze of one grasp: set-up of e's shifted
    words per contact (``available`` False when some contact's e is not
    strictly inside its cone in words: the search then)."""

    def __init__(self, recursion: FixedPointRecursion, internal: np.ndarray, margin: int):
        self.recursion, self.internal, self.margin = recursion, internal, margin
        self.limit = min(SQUEEZE_LIMIT, 1 << (recursion.q.max_raw.bit_length() - 1))
        self.directions = []  # per contact (B, e_t1, e_t2, a2, shift)
        for contact, (e0, e1, e2) in enumerate(internal.tolist()):
            mu, bits = int(recursion.mu[contact]), recursion.mu_bits
            rate = mu * e0  # B with mu_bits more fraction bits
            shift = max(rate >> bits, abs(e1), abs(e2)).bit_length() - DIRECTION_BITS
            b, t1, t2 = shifted(rate, bits + shift), shifted(e1, shift), shifted(e2, shift)
            self.directions.append((b, t1, t2, b * b - t1 * t1 - t2 * t2, shift))
        self.available = all(b > 0 and a2 > 0 for b, _, _, a2, _ in self.directions)

    def root(self, moved: np.ndarray, contact: int) -> int:
        """The estimate j_i (1 .. limit) for ``contact`` of the least shift
        ``moved`` (N, 3) raw words: 1 past the quadratic's larger root."""
        recursion, flags = self.recursion, self.recursion.alu.flags
        flags.multiplies += CENTRE_MULTIPLIES
        flags.adds += CENTRE_ADDS
        m0, t1, t2 = (int(value) for value in moved[contact])
        b_rate, e1, e2, a2, shift = self.directions[contact]
        q = recursion.q
        a = min(max((int(recursion.mu[contact]) * m0) >> recursion.mu_bits, q.min_raw), q.max_raw)
        u = max(a - self.margin, -(1 << 31))
        c = u * u - t1 * t1 - t2 * t2  # exact: |u|, |t| at most 2**31
        if u > 0 and c >= 0:  # inside the relaxed cone: b > 0 (B > |e_t|), w* = -c / (b + sqrt D) <= 0
            return 1
        flags.multiplies += ROOT_MULTIPLIES
        flags.adds += ROOT_ADDS
        flags.divides += ROOT_DIVIDES
        b = u * b_rate - t1 * e1 - t2 * e2  # exact: below 2**62
        cut_a, cut_c = max(0, a2.bit_length() - DISCRIMINANT_BITS), max(0, abs(c).bit_length() - DISCRIMINANT_BITS)
        cut = max(0, abs(b).bit_length() - DISCRIMINANT_BITS, (cut_a + cut_c + 1) >> 1)
        b_cut = b >> cut
        discriminant = b_cut * b_cut - (((a2 >> cut_a) * (c >> cut_c)) >> (2 * cut - cut_a - cut_c))
        root = isqrt(max(0, discriminant))  # sqrt(D) / 2**cut
        if b > 0:  # w* = -c / (b + sqrt D)
            if b_cut + root <= 0:
                return 1
            steps = floor_quotient(-c, b_cut + root, recursion.q.fraction_bits - shift - cut)
        else:  # w* = (sqrt D - b) / a2
            steps = floor_quotient(root - b_cut, a2, recursion.q.fraction_bits - shift + cut)
        return min(max(steps + 1, 1), self.limit)

    def contact_passes(self, moved: np.ndarray, contact: int, steps: int,
                       refuse_if_saturated: Callable[[], None]) -> bool:
        """The exact test of one contact squeezed by ``steps``: the trial's
        words as the whole test's (``refuse_if_saturated`` after them), then
        :meth:`FixedPointRecursion.contact_inside`."""
        alu = self.recursion.alu
        trial = alu.add(moved[contact], alu.mul(steps, self.internal[contact]))
        refuse_if_saturated()
        return self.recursion.contact_inside(trial, contact, self.margin)

    def contact_least(self, moved: np.ndarray, contact: int, refuse_if_saturated: Callable[[], None]) -> int | None:
        """s_i: from the estimate, galloping then bisection on the contact's
        exact test: passes at s_i, fails at s_i - 1 (or s_i = 1); None when
        it fails at the limit."""
        def passes(steps: int) -> bool:
            return self.contact_passes(moved, contact, steps, refuse_if_saturated)

        start = self.root(moved, contact)
        gap = 1
        if passes(start):
            low, high = start - 1, start
            while low >= 1 and passes(low):
                high, gap = low, 2 * gap
                low = high - gap
            low = max(low, 0)  # 0: nothing below 1 is tried
        else:
            low, high = start, start + 1
            while high <= self.limit and not passes(high):
                low, gap = high, 2 * gap
                high = low + gap
            if high > self.limit:
                if low == self.limit or not passes(self.limit):
                    return None
                high = self.limit
        return bisected(passes, low, high)

    def refuse_if_the_search_saturated(self, moved: np.ndarray, steps: int,
                                       refuse_if_saturated: Callable[[], None]) -> None:
        """The search's doubling reached the power of two at or above ``steps``:
        its trial's words there and their a (all the search's trials are
        between ``moved`` and that one, each word monotone along the squeeze)
        refuse what the search refused."""
        alu = self.recursion.alu
        trial = alu.add(moved, alu.mul(1 << (steps - 1).bit_length(), self.internal))
        refuse_if_saturated()
        self.recursion._a(trial)
        refuse_if_saturated()

    def least(self, moved: np.ndarray, passes: Callable[[int], bool],
              refuse_if_saturated: Callable[[], None]) -> int | None:
        """The least squeeze of ``moved``: s = max_i s_i checked by the whole
        test ``passes`` (which refuses a saturated trial) at s, and refused
        where the search was (:meth:`refuse_if_the_search_saturated`); None
        when some contact fails at the limit; 0 when the check fails (the
        search decides)."""
        steps = 0
        for contact in range(moved.shape[0]):
            least = self.contact_least(moved, contact, refuse_if_saturated)
            if least is None:
                passes(self.limit)  # the search's last doubling: refused if it saturates
                return None
            steps = max(steps, least)
        if not passes(steps):
            return 0
        if steps & (steps - 1):  # not a power of two: the search's last doubling went further
            self.refuse_if_the_search_saturated(moved, steps, refuse_if_saturated)
        return steps
