# Q formats: signed two's-complement words with a fixed number of fraction bits (Q16.16 by default).
"""``Qm.n``: a signed word of m + n bits (m integer bits including the
sign, n fraction bits) holding ``value * 2**n`` as an integer. Q16.16 spans
-32768 to 32767.99998 in steps of 2**-16 = 1.5e-5.

Conversions from and to float (:meth:`QFormat.from_float`,
:meth:`QFormat.to_float`) exist for set-up (the projector and weights, built
once per grasp) and for reports; the tick path never calls them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

DEFAULT_Q_FORMAT = "Q16.16"


@dataclass(frozen=True)
class QFormat:
    """integer_bits (sign included) + fraction_bits = word_bits, at most 32
    (products are formed in 64 bits)."""

    integer_bits: int
    fraction_bits: int

    def __post_init__(self):
        if self.integer_bits < 2 or self.fraction_bits < 1 or self.word_bits > 32:
            raise ValueError(f"Q{self.integer_bits}.{self.fraction_bits}: need integer bits >= 2, "
                             "fraction bits >= 1 and at most 32 bits in all")

    @property
    def word_bits(self) -> int:
        return self.integer_bits + self.fraction_bits

    @property
    def one(self) -> int:
        """The raw word of 1.0."""
        return 1 << self.fraction_bits

    @property
    def max_raw(self) -> int:
        return (1 << (self.word_bits - 1)) - 1

    @property
    def min_raw(self) -> int:
        return -(1 << (self.word_bits - 1))

    @property
    def resolution(self) -> Fraction:
        """The value of one least significant bit."""
        return Fraction(1, self.one)

    @property
    def largest(self) -> Fraction:
        """The largest representable value."""
        return Fraction(self.max_raw, self.one)

    def from_float(self, values) -> np.ndarray:
        """Set-up only: the nearest raw words (int64) of float values; raises
        OverflowError when a value is out of range or not finite."""
        array = np.asarray(values, float)
        if not np.all(np.isfinite(array)):
            raise OverflowError(f"{self}: not finite")
        raw = np.rint(array * self.one)
        if np.any(raw > self.max_raw) or np.any(raw < self.min_raw):
            raise OverflowError(f"{self}: {np.max(np.abs(array)):g} is outside +-{float(self.largest):g}")
        return raw.astype(np.int64)

    def to_float(self, raw) -> np.ndarray:
        """Reports only: the float values of raw words."""
        return np.asarray(raw, np.int64) / float(self.one)

    def __str__(self) -> str:
        return f"Q{self.integer_bits}.{self.fraction_bits}"


def parse_q_format(text: str) -> QFormat:
    """``"Q16.16"`` -> QFormat(16, 16); raises ValueError."""
    match = re.fullmatch(r"Q(\d+)\.(\d+)", text.strip())
    if not match:
        raise ValueError(f"Q format: expected Qm.n such as {DEFAULT_Q_FORMAT}, got {text!r}")
    return QFormat(int(match.group(1)), int(match.group(2)))


def q_format_for(max_force_n: float, max_mu: float, wi: float, margin_n: float, word_bits: int = 32,
                 headroom: float = 2.0) -> QFormat:
    """The finest format whose words hold, with ``headroom``, the largest
    intermediate values of the tick recursion (docs/fixed_point.md):
    ``a^2 = (mu F)^2`` (the determinant factors and the adjugate),
    ``3 |Wi| a^2`` (the line's n), and ``|Wi| / m^2`` (the gradient
    ``P^-1 Wi P^-1`` at the cone margin m, where ``|P^-1| = 1 / m``).

    max_force_n: largest force component, N; max_mu: largest friction
    coefficient; wi: largest entry of Wi; margin_n: the setpoints' cone margin, N.
    """
    a = max_mu * max_force_n
    largest = headroom * max(a * a, 3.0 * wi * a * a, wi / (margin_n * margin_n), 1.0)
    integer_bits = 1
    while float(1 << (integer_bits - 1)) <= largest:
        integer_bits += 1
    if integer_bits >= word_bits:
        raise ValueError(f"no {word_bits}-bit Q format holds {largest:g}")
    return QFormat(integer_bits, word_bits - integer_bits)
