# Wire integers to Q words and back, in integer arithmetic (the DBC's exact decimal scales).
"""A CAN signal carries an integer k meaning ``k * scale`` (scale an exact
decimal such as 1/1000 N, :func:`hand_protocol.wire_scales`). A Q word with
n fraction bits holds ``value * 2**n``. Both directions are one integer
multiply and one rounded integer division, so the fixed-point tick takes the
decoded integers as they are and hands back integers for the wire."""

from __future__ import annotations

from fractions import Fraction
from typing import Sequence

import numpy as np

from .qformat import QFormat


def _rounded_quotient(numerator: np.ndarray, denominator: int) -> np.ndarray:
    """``numerator / denominator`` to nearest, halves away from zero (denominator > 0)."""
    magnitude = (2 * np.abs(numerator) + denominator) // (2 * denominator)
    return np.where(numerator < 0, -magnitude, magnitude)


class WireWords:
    """Conversion between wire integers with ``scales`` and words of ``q``."""

    def __init__(self, q: QFormat, scales: Sequence[Fraction]):
        self.q = q
        self.numerators = np.array([scale.numerator for scale in scales], np.int64)
        self.denominators = np.array([scale.denominator for scale in scales], np.int64)

    def to_words(self, wire) -> np.ndarray:
        """Words of the values that the wire integers (..., len(scales)) mean."""
        integers = np.asarray(wire, np.int64)
        numerator = integers * self.numerators * self.q.one
        return np.array([_rounded_quotient(numerator[..., i], int(d)) for i, d in enumerate(self.denominators)]
                        ).T.reshape(integers.shape)

    def to_wire(self, words) -> np.ndarray:
        """The nearest wire integers (..., len(scales)) of words."""
        values = np.asarray(words, np.int64)
        numerator = values * self.denominators
        return np.stack([_rounded_quotient(numerator[..., i], int(n) * self.q.one)
                         for i, n in enumerate(self.numerators)], axis=-1)
