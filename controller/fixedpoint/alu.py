# A counting integer ALU for Q-format words: 64-bit products, rounding, saturation and flags.
"""Every arithmetic operation of the fixed-point tick goes through
:class:`FixedALU`. Words are int64 numpy arrays holding raw Q values of at
most 32 bits; a product of two words is exact in 64 bits (below 2**62) and
is rounded back to the format (to nearest, halves up); a sum of
products accumulates in 64 bits when that provably cannot wrap, else in
exact Python integers, and is rounded once. Results outside the word are
saturated and counted as overflows; a nonzero exact result that rounds to
zero is counted as an underflow; a division by zero saturates and counts as
an overflow and a zero divide. Nothing is silent: the counters are read
after every step. A line-search probe that saturates (a trial point too far
out) is not a result: :meth:`FixedALU.probe_failed` moves its overflows to
``probe_overflows`` and the probe counts as outside the domain.

Operation counts (elementwise): ``multiplies`` (32x32->64 products),
``divides`` (64/32 quotients), ``adds`` (adds, subtracts, compares of
words). Rounding shifts and saturation are not counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .qformat import QFormat

INT64_LIMIT = 1 << 63
WORD_MIN, WORD_MAX = -(1 << 31), (1 << 31) - 1
#: The largest magnitude of the line search's wide terms: the difference of two sums of sixteen still fits 64 bits.
WIDE_LIMIT = 1 << 57


@dataclass
class ArithmeticFlags:
    """Running counters of one ALU."""

    multiplies: int = 0
    divides: int = 0
    adds: int = 0
    overflows: int = 0
    underflows: int = 0
    zero_divides: int = 0
    probe_overflows: int = 0

    def snapshot(self) -> "ArithmeticFlags":
        return ArithmeticFlags(**vars(self))

    def since(self, earlier: "ArithmeticFlags") -> "ArithmeticFlags":
        """The counts accumulated after ``earlier`` was taken."""
        return ArithmeticFlags(**{key: value - getattr(earlier, key) for key, value in vars(self).items()})


def _words(value) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.int64:
        return value
    array = np.asanyarray(value)
    if array.dtype.kind not in "iu":
        raise TypeError(f"fixed-point ALU: integer words only, got {array.dtype}")
    return array.astype(np.int64, copy=False)


@dataclass
class FixedALU:
    """Arithmetic on raw words of ``q``; ``flags`` counts operations and events."""

    q: QFormat
    flags: ArithmeticFlags = field(default_factory=ArithmeticFlags)

    def __post_init__(self):
        self._low, self._high = self.q.min_raw, self.q.max_raw

    def probe_failed(self, overflows_before: int) -> bool:
        """True when a probe begun at ``overflows_before`` saturated; its
        overflows are then counted as probe overflows."""
        extra = self.flags.overflows - overflows_before
        if extra:
            self.flags.overflows = overflows_before
            self.flags.probe_overflows += extra
        return extra > 0

    def saturate(self, value) -> np.ndarray:
        """Clip to the word, counting every clipped element as an overflow."""
        array = _words(value)
        if array.size == 0 or (array.max() <= self._high and array.min() >= self._low):
            return array
        clipped = np.clip(array, self._low, self._high)
        self.flags.overflows += int(np.count_nonzero(clipped != array))
        return clipped

    def _round_shift(self, exact: np.ndarray, shift: int) -> np.ndarray:
        """``exact / 2**shift`` to nearest (halves up), underflow counted; a
        shift <= 0 (a negative block exponent) is an exact left shift, of
        ``exact`` clipped to one past what the word holds so that it cannot wrap."""
        if shift <= 0:
            return np.clip(exact, (self._low >> -shift) - 1, (self._high >> -shift) + 1) << -shift
        rounded = (exact + (1 << (shift - 1))) >> shift
        zero = rounded == 0
        if zero.any():
            self.flags.underflows += int(np.count_nonzero(exact[zero]))
        return rounded

    def add(self, a, b) -> np.ndarray:
        a, b = _words(a), _words(b)
        result = a + b
        self.flags.adds += int(result.size)
        return self.saturate(result)

    def sub(self, a, b) -> np.ndarray:
        a, b = _words(a), _words(b)
        result = a - b
        self.flags.adds += int(result.size)
        return self.saturate(result)

    def mul(self, a, b, extra_shift: int = 0) -> np.ndarray:
        """Rounded product of words (elementwise, broadcasting), divided by
        ``2**extra_shift`` before rounding (a block exponent on one factor)."""
        exact = _words(a) * _words(b)
        self.flags.multiplies += int(exact.size)
        return self.saturate(self._round_shift(exact, self.q.fraction_bits + extra_shift))

    def mul_floor(self, a, b) -> np.ndarray:
        """Product rounded toward minus infinity: never above the exact value."""
        exact = _words(a) * _words(b)
        self.flags.multiplies += int(exact.size)
        return self.saturate(exact >> self.q.fraction_bits)

    def div(self, a, b, extra_shift: int = 0) -> np.ndarray:
        """Rounded quotient ``a / b`` of words, times ``2**extra_shift``; b = 0
        saturates by the sign of a."""
        numerator = _words(a) << (self.q.fraction_bits + extra_shift)
        denominator = _words(b)
        numerator, denominator = np.broadcast_arrays(numerator, denominator)
        self.flags.divides += int(numerator.size)
        zero = denominator == 0
        self.flags.zero_divides += int(np.count_nonzero(zero))
        self.flags.overflows += int(np.count_nonzero(zero))
        safe = np.where(zero, 1, np.abs(denominator))
        magnitude = (2 * np.abs(numerator) + safe) // (2 * safe)
        negative = (numerator < 0) != (denominator < 0)
        quotient = np.where(negative, -magnitude, magnitude)
        self.flags.underflows += int(np.count_nonzero((quotient == 0) & (numerator != 0) & ~zero))
        quotient = np.where(zero, np.where(numerator < 0, self.q.min_raw, self.q.max_raw), quotient)
        return self.saturate(quotient)

    def _exact_sum_of_products(self, a: np.ndarray, b: np.ndarray, terms: int, products) -> np.ndarray:
        """``products(a, b)`` in int64 when ``terms`` products of the largest
        magnitudes cannot wrap, else in Python integers (object arrays)."""
        bound = terms * int(np.max(np.abs(a), initial=0)) * int(np.max(np.abs(b), initial=0))
        if bound < INT64_LIMIT:
            return products(a, b)
        return products(a.astype(object), b.astype(object))

    def matmul(self, a, b, extra_shift: int = 0) -> np.ndarray:
        """Rounded ``a @ b`` (stacks broadcast) with one rounding per entry;
        ``extra_shift``: the fraction bits of ``a`` beyond the format's (a
        constant matrix held more finely, :func:`constant_words`)."""
        a, b = _words(a), _words(b)
        terms = a.shape[-1]
        exact = self._exact_sum_of_products(a, b, terms, np.matmul)
        entries = int(np.prod(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]), dtype=np.int64)) * a.shape[-2] * (
            b.shape[-1] if b.ndim > 1 else 1)
        self.flags.multiplies += entries * terms
        self.flags.adds += entries * (terms - 1)
        shift = self.q.fraction_bits + extra_shift
        if exact.dtype == object:
            return self.saturate(self._object_round(exact, shift))
        return self.saturate(self._round_shift(exact, shift))

    def _object_round(self, exact: np.ndarray, shift: int) -> np.ndarray:
        """Round exact Python integers down by ``shift`` bits, underflow
        counted, clipping to int64 first (the saturation that follows counts
        the overflow)."""
        if shift > 0:
            rounded = [(value + (1 << (shift - 1))) >> shift for value in exact.ravel()]
        else:  # a negative block exponent: exact
            rounded = [value << -shift for value in exact.ravel()]
        self.flags.underflows += sum(1 for value, result in zip(exact.ravel(), rounded) if result == 0 and value != 0)
        limit = INT64_LIMIT - 1
        return np.array([max(-limit, min(limit, value)) for value in rounded], np.int64).reshape(exact.shape)

    def wide_dot(self, a, b) -> int:
        """Exact ``sum(a * b)`` with 2n fraction bits (a Python int): for
        sign tests and squared norms, never rounded."""
        a, b = _words(a).ravel(), _words(b).ravel()
        self.flags.multiplies += int(a.size)
        self.flags.adds += max(0, int(a.size) - 1)
        return int(self._exact_sum_of_products(a, b, int(a.size), lambda x, y: np.sum(x * y)))

    # --- the 68040's word arithmetic (docs/fixed_point.md): 32-bit words, exact 64-bit products and sums

    def extract(self, exact, shift, low: int = WORD_MIN, high: int = WORD_MAX) -> np.ndarray:
        """Exact int64 values (products or exact sums of products) as words
        of ``shift`` fewer fraction bits (elementwise, ``shift`` an int or an
        array): to nearest, halves up, for shift > 0 (0 beyond 62 bits); an
        exact left shift for shift <= 0. A result outside [low, high]
        saturates and counts as an overflow (a left shift of 31 bits or more
        of a nonzero value is one)."""
        exact, shift = np.broadcast_arrays(_words(exact), _words(shift))
        result = np.zeros(exact.shape, np.int64)
        right = (shift > 0) & (shift <= 62)
        if right.any():
            s = shift[right]
            result[right] = (exact[right] + (np.int64(1) << (s - 1))) >> s
        left = (shift <= 0) & (exact != 0)
        if left.any():
            k, value = -shift[left], exact[left]
            fits = (k < 31) & (value <= (high >> np.minimum(k, 62))) & (value >= (low >> np.minimum(k, 62)))
            shifted = np.where(fits, value << np.where(fits, k, 0), np.where(value > 0, high, low))
            self.flags.overflows += int(np.count_nonzero(~fits))
            result[left] = shifted
        return self._clip(result, low, high)

    def extract_wide(self, exact, shift) -> np.ndarray:
        """:meth:`extract` into int64 values of at most WIDE_LIMIT in magnitude."""
        return self.extract(exact, shift, -WIDE_LIMIT, WIDE_LIMIT)

    def _clip(self, values: np.ndarray, low: int, high: int) -> np.ndarray:
        if values.size == 0 or (values.max() <= high and values.min() >= low):
            return values
        self.flags.overflows += int(np.count_nonzero((values > high) | (values < low)))
        return np.clip(values, low, high)

    def add_words(self, a, b, low: int = WORD_MIN, high: int = WORD_MAX) -> np.ndarray:
        """a + b of words, saturated to [low, high] (an overflow counted)."""
        result = _words(a) + _words(b)
        self.flags.adds += int(result.size)
        return self._clip(result, low, high)

    def reciprocal(self, denominator) -> tuple[np.ndarray, np.ndarray]:
        """``(w, e)`` with ``1 / denominator ~ w * 2**e`` for positive words:
        the denominator shifted to [2**29, 2**30) (exactly, or rounded right
        by one bit from 31), w = 2**59 over it rounded (in (2**29, 2**30]):
        one 64/32 division. A denominator <= 0 counts a zero divide and an
        overflow (w = 2**30, e = -30)."""
        denominator = _words(denominator)
        self.flags.divides += int(denominator.size)
        bad = denominator <= 0
        if bad.any():
            self.flags.zero_divides += int(np.count_nonzero(bad))
            self.flags.overflows += int(np.count_nonzero(bad))
            denominator = np.where(bad, 1 << 29, denominator)
        length = bit_length(denominator)
        normal = np.where(length == 31, (denominator + 1) >> 1, denominator << np.maximum(30 - length, 0))
        weight = ((np.int64(1) << 60) + normal) // (2 * normal)
        return weight, -29 - length

    @staticmethod
    def newton_quotient(numerator: int, denominator: int, fraction_bits: int) -> int:
        """``numerator / denominator * 2**fraction_bits`` rounded (halves away
        from zero) and clamped to a word, for int64 values, denominator > 0:
        both first shifted right until the denominator has at most 30 bits
        (one 64/32 division). Not counted as an overflow when clamped: a step
        beyond the word is clamped by the caller anyway."""
        drop = max(0, int(denominator).bit_length() - 30)
        denominator, numerator = int(denominator) >> drop, int(numerator) >> drop
        magnitude = abs(numerator)
        if magnitude >= 1 << (62 - fraction_bits):
            quotient = WORD_MAX
        else:
            quotient = min(WORD_MAX, ((magnitude << (fraction_bits + 1)) + denominator) // (2 * denominator))
        return -quotient if numerator < 0 else quotient


def bit_length(values) -> np.ndarray:
    """Bits of each nonnegative int64 value (0 for 0), in integer steps only."""
    values = _words(values).copy()
    length = np.zeros(values.shape, np.int64)
    for step in (32, 16, 8, 4, 2, 1):
        big = values >= (np.int64(1) << step)
        length += np.where(big, step, 0)
        values = np.where(big, values >> step, values)
    return length + (values > 0)


def constant_words(matrix, word_bits: int = 32) -> tuple[np.ndarray, int]:
    """Set-up only: a constant float matrix as words of its own Q format
    (as many fraction bits as its largest entry leaves in ``word_bits``) and
    that number of fraction bits."""
    array = np.asarray(matrix, float)
    largest = float(np.max(np.abs(array), initial=0.0))
    integer_bits = 1 + max(1, math.frexp(largest)[1])  # sign + bits below which |entries| < 2**e
    bits = word_bits - integer_bits
    return np.rint(array * (1 << bits)).astype(np.int64), bits
