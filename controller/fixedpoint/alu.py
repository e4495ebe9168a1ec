# A counting integer ALU for Q-format words: 64-bit products, rounding, saturation and flags.
"""Every arithmetic operation of the fixed-point tick goes through
:class:`FixedALU`. Words are int64 numpy arrays holding raw values of at
most 32 bits; a product of two words is exact in 64 bits (below 2**62), a
sum of a few products is exact in 64 bits (the tick's constants carry guard
bits for it), and :meth:`FixedALU.extract` rounds such an exact value once
(to nearest, halves up) into a word of its own format. Results outside the
word are saturated and counted as overflows; a reciprocal of zero or less
saturates and counts as an overflow and a zero divide. :meth:`FixedALU.mul`
(the retarget's and the squeeze's products in the forces' format) also
counts a nonzero product that rounds to zero as an underflow; the step's
own arithmetic does not (its normalised words keep their relative
precision). Nothing is silent: the counters are read after every step. A line-search probe that saturates (a trial point too far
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
        length = length + np.where(big, step, 0)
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
